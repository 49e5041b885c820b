"""``gwcnet predict`` on a sequence of frames against the network alone: the share of the
network's inference rate that the whole command keeps (decoding, writing the default outputs,
the pipeline around them).

Generates ``--frames`` stereo pairs of ``--size`` (default 1242x375, KITTI's) as PNG files (a
smooth texture seen by a camera moving along it, so that PNG decoding costs what photographs
cost), then

1. times the network alone as ``bench/bench_model.py`` does (the shipped GwcNet-gc, batch 1 at
   the padded size, ``torch.inference_mode``, cuDNN autotuning on, medians after a warm-up),
   with the same ``--amp`` and ``--cuda-graphs``;
2. runs ``python -m gwcnet predict --left DIR/left --right DIR/right`` with the default outputs
   (and ``--amp``, ``--cuda-graphs``, ``--io-threads`` as given) and reads the rate it prints
   from the first pair done on (so without the model's load and the first capture).

Writes ``sequence.json`` (``--quick``: ``sequence-quick.json``) into the device's folder of
bench/results/ (or ``--out-dir``) with both rates and their ratio; the target on an H100 is a
ratio of at least 0.8.

Examples::

    python bench/bench_sequence.py --device cuda --cuda-graphs --amp bf16
    python bench/bench_sequence.py --device cuda --frames 300
    python bench/bench_sequence.py --quick                  # a handful of small frames, CPU
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import torch
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gwcnet  # noqa: E402
from gwcnet.device import resolve_device  # noqa: E402
from gwcnet.model.network import SIZE_MULTIPLE  # noqa: E402
from result_files import result_stem, source_commit  # noqa: E402  (bench/, this folder)

# "N pair(s) in T s (R pairs/s, R2 pairs/s after the first; ...)" of gwcnet predict.
_RATE = re.compile(r"(\d+) pair\(s\) in ([\d.]+) s \(([\d.]+) pairs/s"
                   r"(?:, ([\d.]+) pairs/s after the first)?")


def _parse_size(text: str) -> Tuple[int, int]:
    w, h = (int(v) for v in text.lower().split("x"))
    return h, w


def _parse_args(argv: Optional[List[str]]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--size", type=_parse_size, default=(375, 1242), help="WxH (default 1242x375)")
    p.add_argument("--device", default=None, help="default: cuda if available")
    p.add_argument("--amp", choices=("none", "bf16"), default="none")
    p.add_argument("--cuda-graphs", action="store_true")
    p.add_argument("--io-threads", type=int, default=None, help="gwcnet predict --io-threads")
    p.add_argument("--reps", type=int, default=30, help="timed forwards of the network alone")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--maxdisp", type=int, default=None, help="default: the weights' (192)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 6 frames of 160x96, maxdisp 48, 3 reps")
    p.add_argument("--keep", type=Path, default=None,
                   help="keep the frames and the outputs in this folder")
    p.add_argument("--out-dir", type=Path, default=None)
    args = p.parse_args(argv)
    if args.quick:
        args.frames, args.size, args.reps, args.warmup = 6, (96, 160), 3, 1
        args.maxdisp = args.maxdisp or 48
    return args


def write_frames(folder: Path, count: int, height: int, width: int) -> Tuple[Path, Path]:
    """``count`` pairs of ``folder/left/NNNNNN.png`` and ``folder/right/...``: a smooth random
    texture (low-frequency noise and a little grain) that slides by 3 px a frame, the right
    view 12 px further on."""
    rng = np.random.default_rng(0)
    span = width + 3 * count + 16
    coarse = rng.integers(0, 256, (height // 8 + 2, span // 8 + 2, 3), dtype=np.uint8)
    texture = np.asarray(Image.fromarray(coarse).resize((span, height), Image.BILINEAR))
    grain = rng.integers(-6, 7, texture.shape)
    texture = np.clip(texture.astype(int) + grain, 0, 255).astype(np.uint8)
    left_dir, right_dir = folder / "left", folder / "right"
    left_dir.mkdir(parents=True, exist_ok=True)
    right_dir.mkdir(exist_ok=True)
    for k in range(count):
        x = 3 * k
        Image.fromarray(texture[:, x + 12:x + 12 + width]).save(left_dir / f"{k:06d}.png")
        Image.fromarray(texture[:, x:x + width]).save(right_dir / f"{k:06d}.png")
    return left_dir, right_dir


def network_rate(args: argparse.Namespace, device: torch.device) -> dict:
    """The network alone at the padded frame size: median ms per pair and pairs/s."""
    h, w = (-(-s // SIZE_MULTIPLE) * SIZE_MULTIPLE for s in args.size)
    model = gwcnet.load_pretrained(map_location=device, maxdisp=args.maxdisp).eval()
    model.cuda_graphs = args.cuda_graphs
    gen = torch.Generator().manual_seed(0)
    left = torch.rand(1, 3, h, w, generator=gen).to(device)
    right = torch.roll(left, shifts=-8, dims=3)
    cast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.amp == "bf16")

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    times = []
    for rep in range(args.warmup + args.reps):
        sync()
        start = time.perf_counter()
        with torch.inference_mode(), cast:
            model(left, right)
        sync()
        if rep >= args.warmup:
            times.append(time.perf_counter() - start)
    ms = 1e3 * statistics.median(times)
    return {"padded_size": f"{w}x{h}", "median_ms": ms, "pairs_per_s": 1e3 / ms,
            "reps": args.reps}


def predict_rate(args: argparse.Namespace, device: torch.device, left: Path, right: Path,
                 out: Path) -> dict:
    """``gwcnet predict`` over the frames, as a user runs it; its printed rates."""
    command = [sys.executable, "-m", "gwcnet", "predict", "--left", str(left), "--right",
               str(right), "--device", str(device), "--amp", args.amp, "--out", str(out)]
    if args.cuda_graphs:
        command.append("--cuda-graphs")
    if args.io_threads:
        command += ["--io-threads", str(args.io_threads)]
    if args.maxdisp:
        command += ["--maxdisp", str(args.maxdisp)]
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"gwcnet predict failed ({proc.returncode}): {proc.stderr[-2000:]}")
    match = _RATE.search(proc.stdout)
    if match is None:
        raise SystemExit(f"no rate in gwcnet predict's output: {proc.stdout[-2000:]}")
    pairs, seconds, rate, steady = match.groups()
    return {"command": command[1:], "pairs": int(pairs), "seconds": float(seconds),
            "pairs_per_s": float(rate), "pairs_per_s_after_first": float(steady or rate),
            "wall_s_with_start": wall}


def main(argv: Optional[List[str]] = None) -> int:
    args = _parse_args(argv)
    device = resolve_device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # as bench_model.py and gwcnet predict
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        h, w = args.size
        print(f"writing {args.frames} pairs of {w}x{h} into {folder} ...", flush=True)
        left, right = write_frames(folder, args.frames, h, w)
        network = network_rate(args, device)
        print(f"network alone at {network['padded_size']}: {network['median_ms']:.2f} ms, "
              f"{network['pairs_per_s']:.2f} pairs/s", flush=True)
        predict = predict_rate(args, device, left, right, folder / "out")
    ratio = predict["pairs_per_s_after_first"] / network["pairs_per_s"]
    print(f"gwcnet predict: {predict['pairs_per_s_after_first']:.2f} pairs/s after the first "
          f"({predict['pairs_per_s']:.2f} overall): {ratio:.2f} of the network's rate "
          f"(target >= 0.8)")
    name = (torch.cuda.get_device_name(device) if device.type == "cuda"
            else platform.processor() or platform.machine())
    record = {
        "environment": {
            "timestamp": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "commit": source_commit(ROOT), "torch": torch.__version__,
            "cuda": torch.version.cuda, "device": str(device), "device_name": name,
            "cpu_threads": torch.get_num_threads(), "amp": args.amp,
            "cuda_graphs": args.cuda_graphs, "io_threads": args.io_threads,
            "quick": args.quick,
        },
        "frames": args.frames, "size": f"{w}x{h}", "network": network, "predict": predict,
        "ratio": ratio, "target": 0.8,
    }
    path = result_stem("sequence", device.type, args.out_dir, args.quick).with_suffix(".json")
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
