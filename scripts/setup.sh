#!/usr/bin/env bash
# Idempotent set-up: system libraries, a virtual environment in .venv and the pinned
# packages. A second run only checks. Used by `make run`, `make test` and CI.
#   scripts/setup.sh          pipeline packages
#   scripts/setup.sh --dev    also the test oracles (gtsam, evo, pytest) and Chromium
set -euo pipefail
cd "$(dirname "$0")/.."
DEV=0; [ "${1:-}" = "--dev" ] && DEV=1
PY=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.installed

apt_updated=0
apt_install() {  # apt_install PKG...: install Debian packages (we run as root; sudo otherwise)
  local SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  if [ $apt_updated -eq 0 ]; then $SUDO apt-get update -qq; apt_updated=1; fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

# open3d's wheel links against libusb-1.0.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "setup: installing libusb-1.0 (needed by open3d)"; apt_install libusb-1.0-0
fi
if [ $DEV -eq 1 ] && ! command -v chromium >/dev/null 2>&1; then
  echo "setup: installing chromium (report test)"; apt_install chromium
fi

if [ ! -x $VENV/bin/python ]; then
  echo "setup: creating $VENV"; $PY -m venv $VENV
fi
want="$(cat requirements.txt pyproject.toml; if [ $DEV -eq 1 ]; then cat requirements-dev.txt; fi)"
want_hash=$(printf '%s' "$want" | sha256sum | cut -c1-16)
free_gb() {  # free_gb DIR: GiB available on DIR's file system
  df -Pk "$1" 2>/dev/null | awk 'NR == 2 { printf "%.1f", $4 / 1048576 }'
}
need_space() {  # need_space DIR GIB WHAT: fail with a clear message before pip fills the disk
  local have; have=$(free_gb "$1")
  if [ -n "$have" ] && awk -v h="$have" -v n="$2" 'BEGIN { exit !(h < n) }'; then
    echo "setup: only $have GiB free on the file system of $1; $3 needs about $2 GiB." >&2
    echo "setup: free some space (or point TMPDIR at a larger disk) and rerun." >&2
    exit 1
  fi
}
if [ ! -f $STAMP ] || ! grep -qx "$want_hash" $STAMP; then
  # Measured (a fresh --dev install, 2026-12-24): the environment ends at 3.1 GiB; pip's unpacking in
  # TMPDIR peaked at 0.75 GiB, the two together at 3.7 GiB. A full disk otherwise ends in pip's
  # OSError midway. The limits below leave about a third in hand.
  tmp=${TMPDIR:-/tmp}
  if [ "$(df -P "$tmp" 2>/dev/null | awk 'NR == 2 { print $1 }')" = "$(df -P . | awk 'NR == 2 { print $1 }')" ]; then
    need_space . 5 "the environment in $VENV plus pip's unpacking in $tmp"
  else
    need_space . 3.5 "the environment in $VENV"; need_space "$tmp" 1 "pip's unpacking in $tmp"
  fi
  echo "setup: installing packages into $VENV (first run takes a few minutes)"
  reqs=(-r requirements.txt); [ $DEV -eq 1 ] && reqs+=(-r requirements-dev.txt)
  # pip warns about every local index folder it does not use; keep real messages only.
  # --no-compile, then compileall on all cores below: pip byte-compiles on one core (2 min 27 s for
  # the pipeline's packages here, 1 min 49 s this way, 2026-12-24). The .pyc files must exist:
  # with PYTHONDONTWRITEBYTECODE set (this machine sets it) Python would recompile torch's sources
  # in every stage and test process (the test suite took 3 minutes longer without them).
  if ! $VENV/bin/pip install -q --no-compile --disable-pip-version-check "${reqs[@]}" 2>&1 \
      | { grep -v "is ignored: it is neither a file nor a directory" || true; }; then
    echo "setup: pip install failed (see above)" >&2; exit 1
  fi
  $VENV/bin/pip install -q --no-compile --disable-pip-version-check --no-deps -e .
  # A few vendored files use newer syntax and fail to compile, as pip's own step skips them: logged.
  $VENV/bin/python -m compileall -q -j 0 $VENV/lib > $VENV/compileall.log 2>&1 || true
  # A --dev install also satisfies a plain one: record both hashes.
  { echo "$want_hash"; printf '%s' "$(cat requirements.txt pyproject.toml)" | sha256sum | cut -c1-16; } > $STAMP
fi
$VENV/bin/python -c "import open3d, torch, kiss_icp, rosbags, kiss_imu" \
  || { echo "setup: the environment in $VENV does not import; delete it and rerun" >&2; exit 1; }
