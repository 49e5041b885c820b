#!/usr/bin/env bash
# A call of about 200 s (issue 3): this tree built (16 jobs) while concat_ceilings.cu builds
# beside it, then tools/experiments/concat_ceilings.py.  The fortieth session ran an
# earlier form of these three files (concat_variants.*, with the forward and backward that
# then landed as candidates beside the library's; bench/results/nvidia-h200_2026-12-21_s40).
#   BUDGET_S=300 bash tools/experiments/concat_ceilings.sh      (on the device)
ROOT=$PWD BUDGET_S=${BUDGET_S:-300}; source tools/gpu_common.sh
echo "=== build $(date +%T)"
timeout 300 python tools/experiments/concat_ceilings.py build > /tmp/cc_build.log 2>&1 &
build "$ROOT" 16 head || exit 1
wait || true
grep -E "error" /tmp/cc_build.log | head -5
echo "=== ceilings $(date +%T)"
PYTHONPATH=$ROOT timeout "$(left 10)" python tools/experiments/concat_ceilings.py 2>&1 | tee "$OUT/cc.log" | tail -80
echo "=== done $(date +%T)"
