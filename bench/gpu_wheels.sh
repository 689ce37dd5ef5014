#!/usr/bin/env bash
# Wheels for bench/gpu_check.sh on a GPU machine that reaches no package registry but has Python with a CUDA torch,
# numpy, scipy, PyYAML, tqdm and pytest: the project's other dependencies that the check imports, fetched here
# into .whl/ (ignored through .git/info/exclude) for that machine's Python (default 3.12, x86-64), at the versions
# of this checkout's .venv where it has them. gpu_check.sh installs them from .whl/ with pip --no-index.
#   Usage: bench/gpu_wheels.sh [python-version]        e.g. bench/gpu_wheels.sh 3.12
# pymeshlab (about 100 MB) is left out: the two contact tests that need it are deselected there.
set -euo pipefail
cd "$(dirname "$0")/.."
pyver=${1:-3.12}
if exclude=$(git rev-parse --git-path info/exclude 2>/dev/null); then
  grep -qx '/.whl/' "$exclude" 2>/dev/null || echo '/.whl/' >>"$exclude"
fi
py=python3
[ -x .venv/bin/python ] && py=.venv/bin/python
mkdir -p .whl
for name in cholespy ipctk libigl trimesh rtree; do
  version=$($py -c "import importlib.metadata as m, sys; print(m.version(sys.argv[1]))" "$name" 2>/dev/null || true)
  $py -m pip download -q --no-deps --only-binary=:all: --python-version "$pyver" --implementation cp \
    --platform manylinux_2_35_x86_64 --platform manylinux_2_34_x86_64 --platform manylinux_2_31_x86_64 \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_24_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform manylinux1_x86_64 \
    -d .whl "$name${version:+==$version}"
done
ls -l .whl
du -sh .whl
