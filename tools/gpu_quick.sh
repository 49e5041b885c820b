#!/usr/bin/env bash
# The smallest device call that checks a kernel change, for a device budget too short for
# gpu_session.sh (about 150 s of run time): builds this tree and, where baseline.tar lies in
# the root, that commit; the CUDA tests of TEST_K's ops (default: gwc_volume, concat_volume
# and cost_volume, TEST_CAP seconds, default 35); the fused rows of OPS (default
# gwc_volume,concat_volume,soft_argmin) at every GPU shape for this tree, then BASE_OPS
# (default gwc_volume,concat_volume) for the baseline, both timed by this tree's
# bench_ops.py.  Results: logs and the two bench JSONs under $OUT.
source "$(dirname "$0")/gpu_common.sh"
OPS=${OPS:-gwc_volume,concat_volume,soft_argmin} BASE_OPS=${BASE_OPS:-gwc_volume,concat_volume}
echo "=== build $(date +%T)"
unpack_baseline && build /tmp/base 4 base &
build "$ROOT" 12 main || exit 1
echo "=== test $(date +%T)"
PYTHONPATH=$ROOT timeout ${TEST_CAP:-35} python -m pytest -q tests/test_ops.py tests/test_cost_volume.py \
  -p no:cacheprovider --maxfail=30 -k "${TEST_K:-cuda and (gwc_volume or concat_volume or cost_volume)}" 2>&1 \
  | tee "$OUT/pytest_ops_cuda.log" | tail -3
echo "=== bench $(date +%T)"
PYTHONPATH=$ROOT timeout $(left 40) python bench/bench_ops.py --device cuda --no-compile --no-reference --reps 15 \
  --ops $OPS --out "$OUT/main" > "$OUT/bench_main.log" 2>&1
fused_rows "$OUT/bench_main.log"
wait  # the baseline's build
if ls /tmp/base/gwc_ops/_C*.so > /dev/null 2>&1; then
  echo "=== baseline $(date +%T)"
  (cd /tmp/base && PYTHONPATH=/tmp/base timeout $(left 5) python "$ROOT/bench/bench_ops.py" --device cuda --no-compile \
     --no-reference --reps 15 --ops $BASE_OPS --out "$OUT/base" > "$OUT/bench_base.log" 2>&1)
  fused_rows "$OUT/bench_base.log"
fi
echo "=== done $(date +%T)"
