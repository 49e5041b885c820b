#!/usr/bin/env bash
# A call of about 240 s (issue 3), written in the fortieth session for the concat kernels
# that landed in csrc/cuda/concat_volume_kernel.cu (run on an H200, then an H100, 238-240 s
# with BUDGET_S=540 and 420; bench/results/*_2026-12-21_s40): this tree and the
# baseline (baseline.tar in the root: a `git archive --prefix=base/` of the commit before)
# built side by side; this tree's CUDA tests (ops, cost volume, fused head, then model and
# checkpoint); the concat_volume and cost_volume fused rows of both trees under --l2 paid
# and dirty, in turn; then every op's fused rows of this tree under --l2 paid.
#   BUDGET_S=540 bash tools/experiments/concat_land.sh      (on the device; SKIP_TESTS=1: no tests)
ROOT=$PWD BUDGET_S=${BUDGET_S:-540}; source tools/gpu_common.sh
echo "=== build $(date +%T)"
build "$ROOT" 10 head &
unpack_baseline && build /tmp/base 6 base &
wait
built "$ROOT" || exit 1
echo "=== test $(date +%T)"; [ "${SKIP_TESTS:-0}" = 1 ] || {
op_tests "$ROOT" $(cap 240 150) pytest_cuda.log cuda
model_tests "$ROOT" $(cap 240 90) pytest_model_cuda.log; }
echo "=== bench $(date +%T)"
for l2 in paid dirty; do
  bench_fused "$ROOT" head_$l2 $(cap 150 45) $l2 concat_volume,cost_volume
  [ -d /tmp/base ] && bench_fused /tmp/base base_$l2 $(cap 120 45) $l2 concat_volume,cost_volume
done
echo "=== bench all $(date +%T)"
bench_fused "$ROOT" head_all $(cap 5 110) paid
tar -cf "$OUT/results.tar" -C /tmp/res $(cd /tmp/res && ls -d head_* base_* 2>/dev/null)
echo "=== done $(date +%T)"
