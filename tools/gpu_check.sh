#!/usr/bin/env bash
# Tests and times this checkout's kernels on a machine with a GPU: what a kernel change
# needs before it lands, and how bench/results/<device>/ is refreshed.  Run it from
# anywhere; it builds the extension in place, for the visible GPU (setup.py).
#
#   bash tools/gpu_check.sh              build; every test (tests_gpu.log); the fused
#                                        ops at every GPU shape under --l2 paid (ops.*)
#   BASE=DIR bash tools/gpu_check.sh     the same, and the checkout in DIR (an earlier commit,
#                                        e.g. from `git worktree add DIR main`) built in place
#                                        too, its fused ops timed by the same bench_ops.py
#                                        after this tree's, the two side by side
#                                        (tools/compare_results.py)
#
# More, by environment variable: TESTS=0 leaves the tests out, TESTS_K=EXPR runs those pytest's
# -k selects (e.g. "cuda or gpu", the CUDA cases alone, in about 3 minutes); OPS limits bench_ops.py to a
# comma list of ops; COMPILE=1 adds the reference loop and torch.compile(reference) of the
# three core ops, one process per shape (ops_compile.*); MODEL=1 adds bench/bench_model.py
# (model.*).  This tree's results go to
# bench/results/<device-slug>/ (RESULTS=DIR: elsewhere), the base's to a temporary folder.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-python}
export PYTHONUNBUFFERED=1
WORK=$(mktemp -d)
RESULTS=${RESULTS:-$(cd "$ROOT/bench" && "$PY" -c \
  'import result_files as r; print(r.device_dir(r.device_name("cuda")))')}
mkdir -p "$RESULTS"
echo "results: $RESULTS; scratch: $WORK"

build() {  # DIR: the extension built in place (objects under DIR/build)
  echo "=== build $1 $(date +%T)"
  (cd "$1" && "$PY" setup.py -q build_ext --inplace > "$WORK/build.log" 2>&1) \
    || { grep -E "error" "$WORK/build.log" | head -20; return 1; }
}
run_in() {  # DIR COMMAND...: COMMAND with DIR's gwc_ops first on the path
  local dir=$1; shift
  (cd "$dir" && PYTHONPATH=$dir "$@")
}
bench() {  # DIR OUT: this tree's bench_ops.py on DIR's build
  run_in "$1" "$PY" "$ROOT/bench/bench_ops.py" --device cuda --no-compile --no-reference --reps 30 \
    --l2 paid ${OPS:+--ops "$OPS"} --out "$2" | grep "^|"
}

nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv,noheader
build "$ROOT"
[ -n "${BASE:-}" ] && build "$BASE"

if [ "${TESTS:-1}" != 0 ]; then
  echo "=== tests $(date +%T)"
  # The whole suite, in one process (workers would contend for the GPU's memory): the CUDA
  # cases, and the CPU ones on this machine's build and libraries.
  run_in "$ROOT" "$PY" -m pytest -q tests ${TESTS_K:+-k "$TESTS_K"} -p no:cacheprovider 2>&1 \
    | tee "$RESULTS/tests_gpu.log" | tail -3
fi

echo "=== bench $(date +%T)"
bench "$ROOT" "$RESULTS"
if [ -n "${BASE:-}" ]; then
  bench "$BASE" "$WORK/base" > /dev/null
  "$PY" "$ROOT/tools/compare_results.py" "$RESULTS/ops.json" --base "$WORK/base/ops.json"
fi

if [ "${COMPILE:-0}" = 1 ]; then
  echo "=== reference and torch.compile $(date +%T)"
  for shape in sceneflow train kitti; do
    run_in "$ROOT" "$PY" "$ROOT/bench/bench_ops.py" --device cuda --reps 20 --l2 paid --shapes "$shape" \
      --ops gwc_volume,concat_volume,soft_argmin --out "$WORK/compile_$shape" | grep "^|"
  done
  "$PY" "$ROOT/tools/merge_results.py" "$WORK/compile" "$WORK"/compile_{sceneflow,train,kitti}/ops.json
  mv "$WORK/compile/ops.json" "$RESULTS/ops_compile.json"
  "$PY" "$ROOT/tools/compare_results.py" "$RESULTS/ops_compile.json" --csv "$RESULTS/ops_compile.csv" > /dev/null
fi

if [ "${MODEL:-0}" = 1 ]; then
  echo "=== model $(date +%T)"
  run_in "$ROOT" "$PY" "$ROOT/bench/bench_model.py" --out-dir "$RESULTS" | tail -25
fi

echo "=== done $(date +%T)"
