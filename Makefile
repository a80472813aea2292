# The two commands of the README. Both set themselves up (scripts/setup.sh is idempotent).
#   make run    simulate the default data and run the whole pipeline (dvc repro)
#   make test   run the test suite (unit tests + an end-to-end run on the tiny preset)
SHELL := /bin/bash
VENV := .venv
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
# kiss_icp_* variables silently override KISS-ICP's config: never inherit them.
unexport $(filter kiss_icp_%,$(.VARIABLES))

.PHONY: run test setup setup-dev bench clean-data

run: setup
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
