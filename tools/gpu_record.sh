#!/usr/bin/env bash
# The device session of record, for the numbers that go into the README: build, the CUDA
# tests (ops, then the model's), bench_ops.py's three core ops with the reference loop and
# torch.compile(reference) at every GPU shape (COMPILE_FIRST_ONLY=all: at the first shape
# only), then cost_volume and the fused head (with compile if HEAD_COMPILE=1), then
# bench_model.py (MODEL=1).  SKIP_TESTS=1 leaves the tests out (a run that only times).
# bench_ops writes its rows as they are measured, so a run cut short at its budget
# (BUDGET_S) returns what it measured.
source "$(dirname "$0")/gpu_common.sh"
echo "=== build $(date +%T)"
build "$ROOT" 16 main || exit 1
python -c "import gwc_ops, json; print(json.dumps(gwc_ops.build_info()))"
if [ "${SKIP_TESTS:-0}" != 1 ]; then
  echo "=== test $(date +%T)"
  PYTHONPATH=$ROOT timeout $(left 300) python -m pytest -q tests/test_gwc_volume.py tests/test_concat_volume.py tests/test_soft_argmin.py tests/test_registration.py tests/test_determinism.py tests/test_cost_volume.py tests/test_upsample_soft_argmin.py \
    -p no:cacheprovider 2>&1 | tee "$OUT/pytest_ops_cuda.log" | tail -3
  PYTHONPATH=$ROOT timeout $(left 280) python -m pytest -q tests/test_model.py -k cuda -p no:cacheprovider 2>&1 | tail -2
fi
echo "=== bench $(date +%T)"
model=$([ "${MODEL:-0}" = 1 ] && echo 150 || echo 0)
first=(); [ -n "${COMPILE_FIRST_ONLY:-}" ] && first=(--compile-first-shape-only "$COMPILE_FIRST_ONLY")
PYTHONPATH=$ROOT timeout $(left $(( 60 + model ))) python bench/bench_ops.py --device cuda --reps 20 \
  --ops gwc_volume,concat_volume,soft_argmin "${first[@]}" --out "$OUT/core" > "$OUT/bench_core.log" 2>&1
grep "^|" "$OUT/bench_core.log" || fused_rows "$OUT/bench_core.log" | tail -40
head=(--no-compile); [ "${HEAD_COMPILE:-0}" = 1 ] && head=(--compile-first-shape-only)
PYTHONPATH=$ROOT timeout $(left $(( 5 + model ))) python bench/bench_ops.py --device cuda --reps 20 \
  --ops cost_volume,upsample_soft_argmin "${head[@]}" --out "$OUT/head" > "$OUT/bench_head.log" 2>&1
grep "^|" "$OUT/bench_head.log" || fused_rows "$OUT/bench_head.log" | tail -20
if [ "$model" != 0 ]; then
  echo "=== model $(date +%T)"
  PYTHONPATH=$ROOT timeout $(left 3) python bench/bench_model.py --reps 10 --warmup 3 --out-dir "$OUT/model" \
    > "$OUT/bench_model.log" 2>&1
  tail -25 "$OUT/bench_model.log"
fi
rm -f "$OUT"/*/*.csv  # the JSONs have the same rows (8 files come back)
echo "=== done $(date +%T)"
