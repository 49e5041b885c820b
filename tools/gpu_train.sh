#!/usr/bin/env bash
# One device call of the recipe that trains the shipped weights (bench/NOTES.md, "Shipped
# weights: the training recipe"): build the extension, train the run RUN (default
# runs/gc-synthetic) from scratch or resume it (--resume, exact) for TRAIN_S seconds (default:
# the budget less 100 s for the build and the export), while bench/eval_motorcycle.py scores
# every new checkpoint on the Motorcycle pair; then export the float16 weights and their
# registry entry (tools/export_weights.py) and bring back in $OUT the weights file,
# registry.json, summary.json, motorcycle.jsonl, steps.csv and train.log.
#
# The schedule is fixed by the options below for STEPS steps in all (default 2800: two calls
# of training on an H100 at 3.3 steps/s; 8 epochs of STEPS scenes at batch 8, so keep STEPS
# the same across the calls of one run); a call stops at its time and the next call, on the
# machine while it is still warm, continues.  On a fresh machine (runs/ gone), INIT=FILE (the
# weights file an earlier call brought back, committed or carried) starts a new run from those
# weights with a fresh optimizer: give it the rest of the schedule, e.g. LR=2.5e-4 LREPOCHS=4,6:2
# STEPS=1400.  The training time summed over the calls (or GPU_TIME_S) goes into the card.
# Where the machine has no scikit-image, carry .skdata, made here with
# `python -m gwcnet.skimage_data .skdata` (5 MiB; add /.skdata/ to .git/info/exclude).
source "$(dirname "$0")/gpu_common.sh"
RUN=${RUN:-runs/gc-synthetic}
python -c "import skimage" 2> /dev/null || export GWCNET_SKIMAGE_DATA=$ROOT/.skdata
python -c "import cv2" 2> /dev/null || echo "no OpenCV here: the SGBM columns stay empty"
echo "=== build $(date +%T)"
built "$ROOT" || build "$ROOT" 16 main || exit 1
TRAIN_S=${TRAIN_S:-$(left 100)}
ARGS=(--logdir "$RUN" --model gwcnet-gc --maxdisp 192 --crop 256x512 --batch-size 8 --amp bf16
      --lr "${LR:-1e-3}" --lrepochs "${LREPOCHS:-4,6,7:2}" --epochs "${EPOCHS:-8}"
      --synthetic-size "${STEPS:-2800}" --color-jitter --eraser 0.5 --seed 1 --workers 14
      --save-every 200 --max-steps "${STEPS:-2800}" --no-tensorboard --no-progress)
if [ -f "$RUN/checkpoint_latest.ckpt" ]; then
  ARGS+=(--resume)
elif [ -n "${INIT:-}" ]; then
  ARGS+=(--loadckpt "$INIT")
fi
mkdir -p "$RUN"
echo "=== train $(date +%T) for ${TRAIN_S} s: ${ARGS[*]}"
python bench/eval_motorcycle.py "$RUN" --watch --interval 20 > "$OUT/eval_motorcycle.log" 2>&1 &
WATCH=$!
# SIGTERM at the time limit: gwcnet train finishes its step, writes its checkpoint and exits 143.
timeout -s TERM -k 60 "$TRAIN_S" python -m gwcnet train "${ARGS[@]}"
echo "gwcnet train exited $? at $(date +%T)"
# Each call's training time, summed over the calls of the run for the model card.
python -c "import json; print(json.load(open('$RUN/summary.json'))['wall_time_s'])" \
  >> "$RUN/train_seconds.txt"
GPU_TIME_S=${GPU_TIME_S:-$(awk '{s += $1} END {print s}' "$RUN/train_seconds.txt")}
# The watcher scores the last checkpoint, sees the new summary.json and stops.
timeout "$(cap 60 120)" tail --pid=$WATCH -f /dev/null; kill $WATCH 2> /dev/null
tail -n 3 "$OUT/eval_motorcycle.log"
echo "=== export $(date +%T)"
timeout "$(left 5)" python tools/export_weights.py "$RUN/checkpoint_latest.ckpt" --device cuda \
  --summary "$RUN/summary.json" --motorcycle-log "$RUN/motorcycle.jsonl" \
  --gpu-time-s "$GPU_TIME_S"
cp gwcnet/weights/gwcnet-gc-synthetic.fp16.ckpt gwcnet/weights/registry.json "$OUT/" 2> /dev/null
cp "$RUN"/{summary.json,motorcycle.jsonl,steps.csv,train.log} "$OUT/" 2> /dev/null
ls -la "$OUT"
