#!/usr/bin/env bash
# One device call that does what a kernel change needs, most important first, each step
# bounded so that a call cut short at its budget (BUDGET_S) still returns the earlier ones:
# build this tree, and the baseline too where baseline.tar (a `git archive --prefix=base/`
# of an earlier commit) lies in the root; the CUDA tests; bench_ops.py on this tree's fused
# ops at every GPU shape; the baseline's fused ops; the reference loop and torch.compile of
# it (float32, Scene Flow); tools/profile_steps.py.  Results: logs and the bench JSONs under
# $OUT.  For a short budget: TEST_K (a pytest -k expression), TEST_CAP (seconds for the
# tests, default 220), OPS and SHAPES (bench_ops.py lists).  Where extra.tar (a `git archive
# --prefix=extra/` of a second candidate) lies in the root too, it is built beside them and,
# after the compile rows, its gwc_volume CUDA tests and fused gwc_volume rows go to
# $OUT/extra.log; EXTRA_RUN (a shell command run in the built extra tree, given EXTRA_S
# seconds, default 70, as $1) replaces those two steps.  COMPILE_ROWS=0 skips the reference and
# compile rows; COMPILE_RUNS lists them as SHAPES:DTYPES:OPS words (bench_ops.py lists, one
# process each, default sceneflow:float32:gwc_volume,concat_volume,soft_argmin), merged
# into one JSON.
source "$(dirname "$0")/gpu_common.sh"
CAP=${TEST_CAP:-220}
XR=0; [ -f "$ROOT/extra.tar" ] && XR=${EXTRA_S:-70}  # seconds kept back for the extra tree's steps
OPS=${OPS:-gwc_volume,concat_volume,soft_argmin,cost_volume} SHAPES=${SHAPES:+--shapes $SHAPES}
echo "=== build $(date +%T)"
unpack_baseline && build /tmp/base 4 base &
unpack extra.tar extra && build /tmp/extra 4 extra &
build "$ROOT" 12 main || exit 1
echo "=== test $(date +%T)"
op_tests "$ROOT" $(cap 40 "$CAP") pytest_ops_cuda.log "${TEST_K:-}"
echo "=== bench $(date +%T)"
PYTHONPATH=$ROOT timeout $(left $(( 150 + XR ))) python bench/bench_ops.py --device cuda --no-compile --no-reference --reps 30 \
  --ops $OPS $SHAPES --out "$OUT/main" > "$OUT/bench_main.log" 2>&1
fused_rows "$OUT/bench_main.log"
wait  # the baseline's and the extra tree's builds
if built /tmp/base; then
  echo "=== baseline $(date +%T)"
  (cd /tmp/base && PYTHONPATH=/tmp/base timeout $(left $(( 110 + XR ))) python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
     --no-reference --reps 30 --ops $OPS $SHAPES --out /tmp/res_base > "$OUT/bench_base.log" 2>&1)
  fused_rows "$OUT/bench_base.log"
fi
if [ "${COMPILE_ROWS:-1}" = 1 ]; then
  echo "=== reference and compile $(date +%T)"
  compile_words $(( 30 + XR )) dirty ${COMPILE_RUNS:-sceneflow:float32:gwc_volume,concat_volume,soft_argmin}
fi
if built /tmp/extra; then
  echo "=== extra $(date +%T)"
  if [ -n "${EXTRA_RUN:-}" ]; then
    t=$(left 30)
    (cd /tmp/extra && PYTHONPATH=/tmp/extra timeout $t bash -c "$EXTRA_RUN" _ $(( t - 5 )) 2>&1) > "$OUT/extra.log"
    tail -c 4000 "$OUT/extra.log"
  else
    (cd /tmp/extra && PYTHONPATH=/tmp/extra timeout $(cap 40 35) python -m pytest -q tests/test_gwc_volume.py -p no:cacheprovider \
       --maxfail=10 -k "cuda and gwc_volume and not compile" 2>&1 | tail -15
     PYTHONPATH=/tmp/extra timeout $(left 15) python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
       --no-reference --reps 30 --ops gwc_volume $SHAPES --out /tmp/res_extra 2>&1) > "$OUT/extra.log"
    grep -E "passed|failed|error" "$OUT/extra.log" | tail -3; fused_rows "$OUT/extra.log"
  fi
fi
echo "=== profile $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 3) python tools/profile_steps.py > "$OUT/profile.txt" 2>&1
grep -E "us, fwd|^fill" "$OUT/profile.txt"
rm -f "$OUT"/main/*.csv "$OUT"/compile/*.csv  # the JSON has the same rows (8 files come back)
[ -f "$OUT/extra.log" ] && rm -f "$OUT/gpu.txt"  # its line is in the output above
echo "=== done $(date +%T)"
