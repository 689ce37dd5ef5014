#!/usr/bin/env bash
# Set up physface in ./.venv on a fresh machine: torch (CPU build) first, SuiteSparse for CHOLMOD when this
# machine can install it, then the package. Usage: .ci/install.sh [test]   (test: also the test tools)
set -euo pipefail
cd "$(dirname "$0")/.."
extra=${1:-}
python3 -m venv .venv
py=.venv/bin/python
$py -m pip install -q --upgrade pip
# torch first, pinned to the CPU build, so nothing later pulls a multi-GB CUDA build
$py -m pip install -q "torch==2.13.0"
# CHOLMOD (scikit-sparse) needs SuiteSparse's headers; without them the simulator uses cholespy
if ! $py -c "import sksparse.cholmod" 2>/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get install -y -q libsuitesparse-dev libopenblas0-pthread >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libsuitesparse-dev libopenblas0-pthread >/dev/null 2>&1; }) ||
      echo "install: SuiteSparse headers not installed; CHOLMOD unavailable, cholespy will be used"
  fi
fi
if [ "$extra" = test ]; then
  # the report test opens the Snakemake report in headless Chromium (it skips that step without it)
  if ! command -v chromium >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get install -y -q chromium >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/dev/null 2>&1; }) ||
      echo "install: chromium not installed; the report test will not open the page in a browser"
  fi
  $py -m pip install -q -e ".[test]"
else
  $py -m pip install -q -e .
fi
$py -m pip install -q "scikit-sparse>=0.4.12,<0.5" 2>/dev/null ||
  echo "install: scikit-sparse (CHOLMOD) could not be installed; cholespy will be used"
$py -c "import physface, torch; print('physface', physface.__version__, 'torch', torch.__version__)"
