#!/usr/bin/env bash
# Trains the weights that ship with gwcnet (gwcnet-gc-synthetic; recipe in bench/NOTES.md,
# section 9) on one CUDA GPU, for at most TRAIN_S seconds, then exports them.  Run it again to
# go on: it resumes the run in RUN exactly (model, optimizer, data order) where RUN is still
# there, and with INIT=WEIGHTS (an exported .fp16.ckpt) it starts a new run from those weights
# with a fresh optimizer where it is not (give that run the rest of the schedule through LR,
# LREPOCHS, EPOCHS and STEPS).  bench/eval_motorcycle.py scores every checkpoint on the
# Motorcycle pair beside the training (RUN/motorcycle.jsonl).  At the end the float16 weights
# and their registry entry are written to gwcnet/weights/ by tools/export_weights.py and
# copied, with the run's logs, to OUT (default RUN/export).
#
#   TRAIN_S=540 bash tools/gpu_train.sh                    # train 9 minutes, export
#   INIT=gwcnet/weights/gwcnet-gc-synthetic.fp16.ckpt LR=2.5e-4 LREPOCHS=2:2 EPOCHS=3 \
#     bash tools/gpu_train.sh                              # a warm restart from shipped weights
#
# The shipped weights came from two stages (bench/NOTES.md, section 9), each stopped by time:
#   STEPS=2413 bash tools/gpu_train.sh                     # lr 1e-3 throughout (decays at 3000)
#   RUN=runs/gc-synthetic-2 INIT=gwcnet/weights/gwcnet-gc-synthetic.fp16.ckpt LR=2e-4 \
#     LREPOCHS=1:2 EPOCHS=2 STEPS=641 bash tools/gpu_train.sh
# then `tools/export_weights.py COPY.fp16.ckpt --card CARD.json` (COPY: stage 2's export)
# wrote the card of the whole (both stages, total steps and GPU time, the joined curve).
#
# Expects the extension built (pip install -e .).  Where the machine has no scikit-image,
# GWCNET_SKIMAGE_DATA names a copy of its data files (python -m gwcnet.data.skimage_data DIR).
set -uo pipefail
cd "$(dirname "$0")/.." || exit 1
RUN=${RUN:-runs/gc-synthetic}
OUT=${OUT:-$RUN/export}
TRAIN_S=${TRAIN_S:-540}
STEPS=${STEPS:-5000}
mkdir -p "$RUN" "$OUT"
python -c "import cv2" 2> /dev/null || echo "no OpenCV: the SGBM scores stay empty"
# 1000 steps an epoch at batch 8; the lr halves at epochs 3 and 4 of 5 (steps 3000, 4000).
ARGS=(--logdir "$RUN" --model gwcnet-gc --maxdisp 192 --crop 256x512 --batch-size 8 --amp bf16
      --lr "${LR:-1e-3}" --lrepochs "${LREPOCHS:-3,4:2}" --epochs "${EPOCHS:-5}"
      --synthetic-size "${SYNTHETIC_SIZE:-8000}" --color-jitter --eraser 0.5 --seed 1
      --workers "${WORKERS:-14}" --save-every "${SAVE_EVERY:-250}" --max-steps "$STEPS"
      --val-samples 64 --no-tensorboard --no-progress)
# EXTRA: more options, after these, so that they override them (a dry run on the CPU:
# EXTRA="--device cpu --base-channels 2 --crop 64x128 --maxdisp 32 --workers 1").
read -r -a EXTRA_ARGS <<< "${EXTRA:-}"
ARGS+=("${EXTRA_ARGS[@]}")
if [ -f "$RUN/checkpoint_latest.ckpt" ]; then
  ARGS+=(--resume)
elif [ -n "${INIT:-}" ]; then
  ARGS+=(--loadckpt "$INIT")
fi
echo "=== train $(date +%T), at most ${TRAIN_S} s: gwcnet train ${ARGS[*]}"
python bench/eval_motorcycle.py "$RUN" --watch --interval 15 > "$RUN/eval_motorcycle.log" 2>&1 &
WATCH=$!
# At TRAIN_S, SIGTERM: gwcnet train ends the step in progress, writes its checkpoint, exits 143.
timeout -s TERM -k 60 "$TRAIN_S" python -m gwcnet train "${ARGS[@]}"
echo "gwcnet train exited $? at $(date +%T)"
# Training time of each part of the run, summed for the model card.
python -c "import json; print(json.load(open('$RUN/summary.json'))['wall_time_s'])" \
  >> "$RUN/train_seconds.txt"
GPU_TIME_S=$(awk '{s += $1} END {print s + 0}' "$RUN/train_seconds.txt")
# The watcher scores the last checkpoint, sees the new summary.json and stops.
timeout 120 tail --pid=$WATCH -f /dev/null; kill $WATCH 2> /dev/null
tail -n 3 "$RUN/eval_motorcycle.log"
echo "=== export $(date +%T)"
python tools/export_weights.py "$RUN/checkpoint_latest.ckpt" --device "${EXPORT_DEVICE:-cuda}" \
  --summary "$RUN/summary.json" --motorcycle-log "$RUN/motorcycle.jsonl" --gpu-time-s "$GPU_TIME_S"
cp gwcnet/weights/gwcnet-gc-synthetic.fp16.ckpt gwcnet/weights/registry.json "$OUT/"
cp "$RUN"/{summary.json,motorcycle.jsonl,steps.csv,train.log} "$OUT/"
ls -la "$OUT"
