# The two commands of the README. Both set themselves up (scripts/setup.sh is idempotent).
#   make run    simulate the default data and run the whole pipeline (DVC's plan, JOBS stages at once)
#   make test   run the test suite (unit tests + an end-to-end run on the tiny preset)
SHELL := /bin/bash
VENV := .venv
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
# kiss_icp_* variables silently override KISS-ICP's config: never inherit them.
unexport $(filter kiss_icp_%,$(.VARIABLES))

.PHONY: run test setup setup-dev bench clean-data

# DVC's plan and records, independent stages JOBS at a time (kiss-imu repro, docs/scaling.md: the
# same dvc.lock as a sequential run); the closing `dvc repro` finds nothing left, or runs what is.
JOBS ?= $(shell nproc 2>/dev/null || echo 1)

run: setup
	kiss-imu repro --jobs $(JOBS)
	dvc repro
	@echo "report: reports/index.html (metrics: reports/metrics.csv)"

test: setup-dev
	pytest -q

setup:
	@bash scripts/setup.sh

setup-dev:
	@bash scripts/setup.sh --dev

bench: setup-dev
	@for b in benchmarks/bench_*.py; do echo "== $$b"; python $$b || exit 1; done

clean-data:
	rm -rf data/raw data/extract data/icp data/pgo data/labels data/gmm data/motion data/eval models reports/timings
