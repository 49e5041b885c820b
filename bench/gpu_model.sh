#!/usr/bin/env bash
# The whole-model measurements of the fast path on one CUDA GPU, in at most BUDGET seconds
# (default 470, under 8 minutes), after the extension is built (pip install -e .).
#
#   bash bench/gpu_model.sh            # writes $OUT (default ./gpu_model_out)
#   COMPILE=1 bash bench/gpu_model.sh  # also torch.compile inference rows, if time is left
#   STEPS=model,profile bash bench/gpu_model.sh  # only those steps (of model, profile,
#                                                # train, demo, compile, pytest)
#   QUICK=1 bash bench/gpu_model.sh    # the same steps on the CPU at toy sizes (a dry run)
#
# Steps, each with its own time limit (a step that runs out is cut and the next one runs):
#   1. bench_model.py: GwcNet-gc, reference impl vs the fused default path and its variants
#      (modules = fast=False, checkpoint, cudagraph), fp32 and bf16, inference B1 960x512 and
#      1248x384, training step B8 256x512                                   -> model.json
#   2. profile_model.py: per-kernel-family device time, modules vs fast path, bf16 training
#      step and fp32/bf16 inference at 960x512                              -> profile.json
#   3. bench_train.py: `gwcnet train` at B8 bf16 on the synthetic set, the default path
#                                                                           -> train.json
#   4. bench_demo.py: the Motorcycle pair, reference / modules / fast, bf16 vs fp32
#                                                                           -> demo.json
#   5. (COMPILE=1) bench_model.py --variants compile, inference      -> model_compile.json
#   6. pytest: tests/test_fast_path.py (CUDA included) and tests/test_model.py (with the
#      slow fixture tests), the interpreter checks left out
#   7. summary.txt: each target of the issue against the measured ratio
# Everything printed goes to gpu_model.log as well; $OUT holds at most 8 files.
set -u
ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=${OUT:-$PWD/gpu_model_out}
BUDGET=${BUDGET:-470}
WORK=$(mktemp -d /tmp/gpu_model.XXXXXX)
mkdir -p "$OUT"
LOG=$OUT/gpu_model.log
START=$(date +%s)
export PYTHONPATH=$ROOT${PYTHONPATH:+:$PYTHONPATH}
cd "$ROOT" || exit 1

# want NAME: whether STEPS (default: all) names the step.
want() { [[ ",${STEPS:-model,profile,train,demo,compile,pytest}," == *",$1,"* ]]; }
left() { echo $(( BUDGET - ($(date +%s) - START) )); }
# step NAME LIMIT CMD...: run CMD with at most LIMIT seconds (less if the budget is short).
step() {
  local name=$1 limit=$2; shift 2
  local t; t=$(left)
  (( t - 10 < limit )) && limit=$(( t - 10 ))
  if (( limit < 15 )); then
    echo "=== $name: skipped (${t} s of the budget left)" | tee -a "$LOG"
    return
  fi
  echo "=== $name (limit ${limit} s, $(left) s of the budget left): $*" | tee -a "$LOG"
  local s; s=$(date +%s)
  timeout "$limit" "$@" >>"$LOG" 2>&1
  local rc=$?
  echo "=== $name: exit $rc after $(( $(date +%s) - s )) s" | tee -a "$LOG"
}

{
  echo "commit $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null) $(date -u +%FT%TZ)"
  nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv,noheader
  python -c "import torch, triton; print('torch', torch.__version__, 'cuda', torch.version.cuda,
'cudnn', torch.backends.cudnn.version(), 'triton', triton.__version__)"
  python -c "import gwc_ops; print('gwc_ops', gwc_ops.build_info())"
  python -c "import gwcnet.model.layers as l; print('fast-path kernels on CUDA:', l.kernels_available())"
} >"$LOG" 2>&1
cat "$LOG"

if [[ ${QUICK:-0} == 1 ]]; then
  MODEL_ARGS=(--quick --device cpu --models gwcnet-g --precisions fp32 --infer-sizes 64x32
              --train-size 64x32 --maxdisp 16 --reps 1 --warmup 1)
  PROFILE_ARGS=(--quick --device cpu --model gwcnet-g --maxdisp 16 --warmup 1 --steps 1)
  TRAIN_ARGS=(--quick)
  DEMO_ARGS=(--device cpu --scale 0.25 --maxdisp 48 --reps 1 --no-bf16)
  COMPILE_ARGS=(--quick --device cpu --models gwcnet-g --precisions fp32 --infer-sizes 64x32
                --maxdisp 16 --reps 1 --warmup 1)
  TEST_ARGS=(-m "not slow" -k "not interpreter")
else
  MODEL_ARGS=(--models gwcnet-gc --reps 8 --warmup 2)
  PROFILE_ARGS=(--model gwcnet-gc --warmup 3 --steps 3)
  TRAIN_ARGS=(--steps 40 --batch-size 8 --amp bf16 --val-samples 8 --data-seconds 5)
  DEMO_ARGS=(--device cuda --reps 5)
  COMPILE_ARGS=(--models gwcnet-gc --infer-sizes 960x512 --reps 8 --warmup 2)
  TEST_ARGS=(-k "not interpreter")
fi

# The reference rows first: every ratio needs them, and a step cut short keeps what it did.
want model && step bench_model 250 python bench/bench_model.py --impls reference,fused "${MODEL_ARGS[@]}" \
  --out-dir "$WORK" --name model
cp "$WORK"/model.json "$OUT"/ 2>/dev/null
tail -32 "$LOG"

want profile && step profile 90 python bench/profile_model.py "${PROFILE_ARGS[@]}" --out-dir "$WORK/profile"
cp "$WORK"/profile/profile.json "$OUT"/profile.json 2>/dev/null

want train && step bench_train 75 python bench/bench_train.py --impls fused "${TRAIN_ARGS[@]}" \
  --out "$WORK/train" --results-dir "$WORK/train"
cp "$WORK"/train/train.json "$OUT"/train.json 2>/dev/null

want demo && step demo 45 python bench/bench_demo.py "${DEMO_ARGS[@]}" --out-dir "$WORK/demo"
cp "$WORK"/demo/demo.json "$OUT"/demo.json 2>/dev/null

if [[ ${COMPILE:-0} == 1 ]] && want compile; then
  step compile 160 python bench/bench_model.py --impls fused --variants default,compile \
    --modes infer "${COMPILE_ARGS[@]}" --out-dir "$WORK" --name model_compile
  cp "$WORK"/model_compile.json "$OUT"/ 2>/dev/null
fi

want pytest && step pytest 170 python -m pytest -q -p no:cacheprovider tests/test_fast_path.py \
  tests/test_model.py "${TEST_ARGS[@]}"
tail -5 "$LOG"

python bench/gpu_summary.py "$OUT" | tee "$OUT/summary.txt"
echo "total $(( $(date +%s) - START )) s; files in $OUT:"; ls -la "$OUT"
rm -rf "$WORK"
