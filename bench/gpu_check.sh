#!/usr/bin/env bash
# The GPU check, in one run of at most 8 minutes on a one-GPU machine (its timeouts add up to 7 min 40 s):
#   1. the simulator, layer and contact tests on CUDA: pytest --device cuda tests/test_sim.py
#      tests/test_contact.py tests/test_inversion.py (tests that run on the CPU only skip with their reason)
#   2. one end-to-end training step timed on the CPU and on the GPU: bench/gpu_step.py
#   3. the 41.5k-hex box's forward solve (to a relative gradient norm of 1e-6) and adjoint on the CPU and on the
#      GPU: bench/bench_sim.py --size 41.5k --device cpu --device cuda
# It prints nvidia-smi and torch's CUDA version first and writes every output under ${OUT:-bench/gpu_out}:
# gpu_check.log (all of it), env.txt, pytest.log, step.json and box.json (with their logs step.log and box.log,
# which hold any traceback). Exit status 0 only when every part passed.
#
# Python: .venv when it exists (nothing is installed); otherwise python3, first with the wheels in .whl/ installed
# (pip --no-index, into a temporary folder) when there are any: a GPU machine without a package registry gets
# them from bench/gpu_wheels.sh run beside one; otherwise, where python3 lacks the dependencies, a fresh machine:
# .ci/install.sh test (its time is not in the 8 minutes). Without pymeshlab (not among those wheels) the two
# contact tests that need it are deselected, and the log says so.
#
# Self-test on a machine without a GPU: GPU_CHECK_DEVICE=cpu bench/gpu_check.sh. The CUDA parts then run on the
# CPU (once: the CPU baselines are not repeated), with 1 torch thread unless GPU_CHECK_THREADS says otherwise: on
# a 2-core VM loaded by another job, 2 threads made a training step 30 times slower. The CUDA path uses as many
# threads as there are cores. GPU_CHECK_BOX (1k, 10.8k or 41.5k) replaces the 41.5k-hex box in either mode, e.g.
# for a slower machine: the 41.5k box took 67 s on the CPU of that VM.
set -euo pipefail
self=$(cd "$(dirname "$0")" && pwd)/$(basename "$0")
cd "$(dirname "$self")/.."
ROOT=$PWD
DEV=${GPU_CHECK_DEVICE:-cuda}
BOX=${GPU_CHECK_BOX:-41.5k}
if [ "$DEV" = cpu ]; then THREADS=${GPU_CHECK_THREADS:-1}; else THREADS=${GPU_CHECK_THREADS:-$(nproc)}; fi
OUT=${OUT:-bench/gpu_out}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
if [ -z "${GPU_CHECK_LOG:-}" ]; then  # once more, with everything it prints also in gpu_check.log
  GPU_CHECK_LOG=$OUT/gpu_check.log OUT=$OUT "$self" 2>&1 | tee "$OUT/gpu_check.log"
  exit "${PIPESTATUS[0]}"
fi
export OPENBLAS_NUM_THREADS=1 PYTHONUNBUFFERED=1
start=$SECONDS
echo "gpu_check: device $DEV, box $BOX, $THREADS torch threads, outputs in $OUT; $(date -u +%FT%TZ)"

# ------------------------------------------------------------------ Python
DEPS="import numpy, scipy, torch, yaml, tqdm, trimesh, igl, ipctk, cholespy"
if [ -x .venv/bin/python ]; then
  PY=$ROOT/.venv/bin/python
else
  PY=python3
  if compgen -G ".whl/*.whl" >/dev/null; then
    site=$(mktemp -d /tmp/gpu_check_site.XXXX)
    timeout 30 python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$site" .whl/*.whl
    export PYTHONPATH=$site${PYTHONPATH:+:$PYTHONPATH}
  fi
  if ! python3 -c "$DEPS" 2>/dev/null; then
    echo "gpu_check: python3 lacks the dependencies; installing with .ci/install.sh test"
    .ci/install.sh test
    PY=$ROOT/.venv/bin/python
  fi
fi
export PYTHONPATH=$ROOT/tools:$ROOT/bench${PYTHONPATH:+:$PYTHONPATH}
$PY -c "$DEPS"

# ------------------------------------------------------------------ the machine
{
  if command -v nvidia-smi >/dev/null; then timeout 10 nvidia-smi || true; else echo "no nvidia-smi"; fi
  echo "nproc $(nproc)"
  $PY -c "import sys, torch; print('python', sys.version.split()[0], '| torch', torch.__version__, '| CUDA',
torch.version.cuda, '| available', torch.cuda.is_available(), '|',
', '.join(torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())))"
  $PY -c "import cholespy, ipctk, numpy; print('numpy', numpy.__version__, '| ipctk', ipctk.__version__)"
} | tee "$OUT/env.txt"
if [ "$DEV" != cpu ] && ! $PY -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
  echo "gpu_check: torch sees no CUDA device (for the CPU self-test: GPU_CHECK_DEVICE=cpu bench/gpu_check.sh)"
  exit 1
fi

# ------------------------------------------------------------------ the parts
status=0
part() {  # part NAME LIMIT_S LOG COMMAND...: the command under its timeout, its output in LOG; notes its status
  local name=$1 limit=$2 log=$3 t0=$SECONDS rc=0
  shift 3
  echo "== $name (limit $limit s): $*"
  timeout --kill-after=10 "$limit" "$@" >"$log" 2>&1 || rc=$?
  [ "$rc" = 0 ] || { status=1; tail -n 30 "$log"; }
  echo "== $name: exit status $rc after $((SECONDS - t0)) s$([ "$rc" = 124 ] && echo ' (timed out)')"
}

deselect=()
if ! $PY -c "import pymeshlab" 2>/dev/null; then
  echo "gpu_check: no pymeshlab here; deselected: the two contact tests that need it"
  deselect=(--deselect tests/test_contact.py::test_the_contact_band_keeps_a_pressed_lip_off_the_skin_outside_the_mask
    --deselect tests/test_contact.py::test_triangles_intersecting_at_rest_are_found_and_left_out_of_the_proxy)
fi
part tests 150 "$OUT/pytest.log" "$PY" -m pytest -v --durations=15 -p no:cacheprovider --device "$DEV" \
  "${deselect[@]}" tests/test_sim.py tests/test_contact.py tests/test_inversion.py
grep -E "^(SKIPPED|FAILED|ERROR)|passed|failed" "$OUT/pytest.log" | tail -n 40 || true

part step 120 "$OUT/step.log" "$PY" bench/gpu_step.py --devices "cpu,$DEV" --threads "$THREADS" --out "$OUT/step.json"
part box 150 "$OUT/box.log" "$PY" bench/bench_sim.py --size "$BOX" --device cpu --device "$DEV" \
  --threads "$THREADS" --out "$OUT/box.json"

# ------------------------------------------------------------------ summary
$PY - "$OUT" <<'EOF' || status=1
import json, sys
from pathlib import Path

out = Path(sys.argv[1])
for name, key in (("step.json", "step_s_median"), ("box.json", None)):
    try:
        res = json.loads((out / name).read_text())
    except (OSError, ValueError) as err:
        print(f"{name}: none ({err})")
        continue
    for d in res["devices"]:
        if key:
            print(f"training step on {d['device']}: {d[key]:.3f} s median (set-up {d['setup_s']:.1f} s, warm-up "
                  f"{d['warmup_step_s']:.2f} s, PD iterations {d['pd_iterations_median']:.1f}, {d['backend']})")
        else:
            f, b = d["forward"], d["backward"]
            print(f"{d['size']} box on {d['device']}: set-up {d['setup_s']:.1f} s ({d['backend']}), forward "
                  f"{f['seconds']:.2f} s ({f['iterations']} its), warm {d['warm']['seconds']:.2f} s, adjoint "
                  f"{b['with_parameter_gradients_s']:.2f} s ({b['cg_iterations']} CG its)")
    for k in ("position_max_rel_diff", "max_diff_to_first_mm"):
        if k in res:
            print(f"{name} {k}: {res[k]}")
EOF
echo "gpu_check: $( [ $status = 0 ] && echo passed || echo FAILED ) in $((SECONDS - start)) s"
exit $status
