#!/usr/bin/env bash
# Kernel-variant session on the device machine: builds this tree, the same tree with
# $VARIANT_FLAGS (default: the forward's register budget for 3 blocks per SM) and, if
# baseline.tar lies in the root, that commit; runs the CUDA tests on this tree; times the
# fused ops of all three builds in the same run (REF=1: this tree's beside the reference
# loop too); then tools/profile_steps.py on this tree and the baseline (PROFILE=1), the
# model benchmark (MODEL=1) or Nsight Compute on this tree's kernels (NCU=1).  Logs under
# $OUT (at most 8 files come back from the device).
source "$(dirname "$0")/gpu_common.sh"
echo "=== builds $(date +%T)"
VARIANT_FLAGS=${VARIANT_FLAGS:--DGWC_FWD_BLOCKS_PER_SM=3}
rm -rf /tmp/variant && mkdir -p /tmp/variant
tar --exclude=./baseline.tar --exclude=./.git -cf - . | tar -xf - -C /tmp/variant
build "$ROOT" 8 main &
build /tmp/variant 4 variant "$VARIANT_FLAGS" &
unpack_baseline && build /tmp/base 4 base &
wait
echo "=== test $(date +%T)"
PYTHONPATH=$ROOT timeout 300 python -m pytest -q tests/test_gwc_volume.py tests/test_concat_volume.py tests/test_soft_argmin.py tests/test_registration.py tests/test_determinism.py tests/test_cost_volume.py tests/test_upsample_soft_argmin.py \
  -p no:cacheprovider --maxfail=30 2>&1 | tee "$OUT/pytest_ops_cuda.log" | tail -4
PYTHONPATH=$ROOT timeout 200 python -m pytest -q tests/test_model.py -k cuda -p no:cacheprovider 2>&1 | tail -2
echo "=== bench $(date +%T)"
for v in main variant base; do
  dir=$ROOT; [ $v = variant ] && dir=/tmp/variant; [ $v = base ] && dir=/tmp/base
  built "$dir" || { echo "no build for $v"; continue; }
  ops=gwc_volume,concat_volume,soft_argmin,cost_volume; [ $v = variant ] && ops=gwc_volume,cost_volume
  ref=--no-reference; [ $v = main ] && [ "${REF:-0}" = 1 ] && ref=
  (cd "$dir" && PYTHONPATH=$dir timeout 200 python "$ROOT/bench/bench_ops.py" --device cuda --no-compile $ref \
     --reps 30 --ops $ops --out "/tmp/res_$v" > "$OUT/bench_$v.log" 2>&1)
  echo "--- $v"; fused_rows "$OUT/bench_$v.log" "fused|separate"
done
cp /tmp/res_main/*.csv "$OUT/" 2>/dev/null
if [ "${PROFILE:-0}" = 1 ]; then
  echo "=== profile $(date +%T)"
  for v in main base; do
    dir=$ROOT; [ $v = base ] && dir=/tmp/base
    built "$dir" || continue
    echo "--- $v" >> "$OUT/profile.txt"
    (cd "$dir" && PYTHONPATH=$dir timeout 90 python "$ROOT/tools/profile_steps.py" >> "$OUT/profile.txt" 2>&1)
  done
  grep -E "^---|us, fwd|^fill" "$OUT/profile.txt"
fi
if [ "${MODEL:-0}" = 1 ]; then
  echo "=== model $(date +%T)"
  PYTHONPATH=$ROOT timeout 300 python bench/bench_model.py --reps 10 --warmup 3 --out-dir /tmp/model > "$OUT/bench_model.log" 2>&1
  tail -25 "$OUT/bench_model.log"; cp /tmp/model/*.json "$OUT/" 2>/dev/null
fi
if [ "${NCU:-0}" = 1 ]; then
  echo "=== ncu $(date +%T)"
  source "$ROOT/tools/experiments/ncu_lib.sh"
  PYTHONPATH=$ROOT timeout 200 "$NCU_BIN" --clock-control none -k regex:"gwc_|concat_|soft_argmin_" \
    --section SpeedOfLight --section Occupancy --section LaunchStats --section WarpStateStats \
    --section MemoryWorkloadAnalysis python tools/ncu_ops.py > "$OUT/ncu.txt" 2>&1
  grep -E "  [a-z_:]*(gwc_|concat_|soft_argmin_)|Duration|DRAM Throughput|Achieved Occupancy|Registers Per|Warp Cycles Per Issued" \
    "$OUT/ncu.txt" | cut -c1-110 | head -70
fi
echo "=== done $(date +%T)"
