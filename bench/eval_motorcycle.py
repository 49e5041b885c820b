"""Score training checkpoints on the Middlebury Motorcycle pair and append the scores to a JSONL
log, so that EPE and bad-2.0 on a real pair can be followed (and plotted) over training.

The pair is the one ``gwcnet demo`` scores (scikit-image's, full size 741x500, ground truth
from the package, every pixel with finite ground truth counts); it is never used for training.
Each checkpoint becomes one line of the log:

    {"step", "epoch", "checkpoint", "epe", "bad1", "bad2", "bad3", "d1", "pixels",
     "scale", "amp", "maxdisp", "device", "seconds", "sgbm_epe", "sgbm_bad2", "time"}

(``sgbm_*``: OpenCV SGBM on the same pair, null without OpenCV.)  A step already in the log is
not scored again, so the script can be rerun, or left running beside the training:

    python bench/eval_motorcycle.py RUN_DIR                # every checkpoint*.ckpt in it
    python bench/eval_motorcycle.py RUN_DIR --watch        # ... until RUN_DIR/summary.json
    python bench/eval_motorcycle.py A.ckpt B.ckpt --log scores.jsonl

The log defaults to ``RUN_DIR/motorcycle.jsonl`` (beside the first checkpoint given).  With
``--watch`` it polls every ``--interval`` seconds and scores each new checkpoint (the
per-epoch files and every new step of ``checkpoint_latest.ckpt``) until the run writes
``summary.json`` (a newer one than the watcher, for a resumed run); on the training GPU one
scoring takes well under a second of GPU time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from gwcnet.inference import baselines  # noqa: E402
from gwcnet.model.checkpoint import CheckpointError, load_model, read_checkpoint  # noqa: E402
from gwcnet.inference.demo import load_motorcycle, predict_motorcycle  # noqa: E402


def logged_steps(log: Path) -> set:
    if not log.is_file():
        return set()
    return {json.loads(line)["step"] for line in log.read_text().splitlines() if line.strip()}


def score(path: Path, ckpt, args: argparse.Namespace, pair, sgbm_scores) -> dict:
    """One log line for checkpoint ``path`` (already read as ``ckpt``)."""
    model = load_model(path, impl=args.impl, map_location=args.device, maxdisp=args.maxdisp)
    left, right, gt = pair
    disp, seconds = predict_motorcycle(model, args.scale, args.amp, (left, right))
    m = baselines.scores(disp, gt)
    return {"step": ckpt.step, "epoch": ckpt.extra.get("epoch"), "checkpoint": str(path),
            **m, "scale": args.scale, "amp": args.amp, "maxdisp": model.maxdisp,
            "device": (torch.cuda.get_device_name(args.device) if args.device.type == "cuda"
                       else "cpu"),
            "seconds": seconds,
            "sgbm_epe": sgbm_scores["epe"] if sgbm_scores else None,
            "sgbm_bad2": sgbm_scores["bad2"] if sgbm_scores else None,
            "time": datetime.now(timezone.utc).isoformat(timespec="seconds")}


def candidates(paths: list) -> list:
    """Checkpoint files: the files given, and the checkpoint*.ckpt of the folders given."""
    found = []
    for p in paths:
        found += sorted(p.glob("checkpoint*.ckpt")) if p.is_dir() else [p]
    return found


def run_once(args: argparse.Namespace, pair, sgbm_scores) -> int:
    """Score every checkpoint whose step is not in the log yet; returns how many."""
    done = logged_steps(args.log)
    count = 0
    for path in candidates(args.paths):
        try:
            ckpt = read_checkpoint(path, map_location="cpu")
            if ckpt.step in done:
                continue
            row = score(path, ckpt, args, pair, sgbm_scores)
        except FileNotFoundError:
            continue  # replaced between the listing and the read (checkpoint_latest)
        except CheckpointError as exc:
            print(f"eval_motorcycle: skipping {path}: {exc}", file=sys.stderr)
            continue
        with open(args.log, "a") as f:
            f.write(json.dumps(row) + "\n")
        done.add(row["step"])
        count += 1
        print(f"step {row['step']:>7}  EPE {row['epe']:7.3f} px  bad-2.0 {100 * row['bad2']:6.2f}%"
              f"  ({path.name}, {row['seconds']:.2f} s)", flush=True)
    return count


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("paths", nargs="+", type=Path, help="checkpoint files or run folders")
    p.add_argument("--log", type=Path, default=None,
                   help="JSONL log (default: motorcycle.jsonl in the first run folder, or "
                        "beside the first checkpoint)")
    p.add_argument("--watch", action="store_true",
                   help="keep scoring new checkpoints until the run folder has summary.json")
    p.add_argument("--interval", type=float, default=30.0, help="seconds between polls")
    p.add_argument("--scale", type=float, default=1.0,
                   help="resolution the network runs at, in (0, 1] (default 1: full size)")
    p.add_argument("--maxdisp", type=int, default=None,
                   help="network range (default: the checkpoint's)")
    p.add_argument("--impl", default="fused", choices=("fused", "reference"))
    p.add_argument("--amp", default="none", choices=("none", "bf16"))
    p.add_argument("--device", default=None, help="default: cuda if available, else cpu")
    args = p.parse_args()
    args.device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    first = args.paths[0]
    args.log = args.log or ((first if first.is_dir() else first.parent) / "motorcycle.jsonl")
    if args.watch and not all(q.is_dir() for q in args.paths):
        p.error("--watch needs run folders, not checkpoint files")
    for q in args.paths:
        if not q.exists():
            p.error(f"no such file or folder: {q}")
    pair = load_motorcycle()
    sgbm_scores = (baselines.scores(baselines.sgbm(pair[0], pair[1]), pair[2])
                   if baselines.opencv_available() else None)
    if sgbm_scores:
        print(f"OpenCV SGBM on the same pair: EPE {sgbm_scores['epe']:.3f} px  bad-2.0 "
              f"{100 * sgbm_scores['bad2']:.2f}%")
    started = time.time()
    while True:
        # A run is over when it writes summary.json; one left by an earlier, resumed part of
        # the same run is older than this watcher.
        finished = args.watch and all((q / "summary.json").is_file()
                                      and (q / "summary.json").stat().st_mtime > started
                                      for q in args.paths)
        run_once(args, pair, sgbm_scores)
        if not args.watch or finished:
            break
        time.sleep(args.interval)
    print(f"log: {args.log}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
