"""How well the network's entropy tells good pixels from bad ones: the keep-ratio vs EPE curve
of the shipped weights on the full-size Motorcycle pair (the demo's pair and ground truth).

One forward of the pair and its mirror image (batch 2: the left-right check's right
disparity) gives the disparity, each pixel's entropy and the right view's disparity; then, over
the pixels with ground truth (0 < gt < maxdisp, finite), for each share kept:

``entropy``     the pixels of lowest entropy (``gwcnet predict --keep R``);
``entropy+lr``  the same, the pixels failing the left-right check (1 px) ranked last
                (``--keep R --lr-check`` keeps the intersection; this ranks what it drops);
``oracle``      the pixels of lowest true error: the best any confidence measure could do.

Prints the table, writes ``confidence_motorcycle.json`` into the device's folder of
bench/results/ (or ``--out-dir``) and the plot ``docs/confidence_motorcycle.png``.  The target:
keeping 80% of the pixels by entropy lowers their EPE by at least a third.

    python bench/confidence_motorcycle.py                  # CPU: about a minute on 2 cores
    python bench/confidence_motorcycle.py --device cuda
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch
from PIL import Image, ImageDraw, ImageFont

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gwcnet  # noqa: E402
from gwcnet.data.skimage_data import load_motorcycle  # noqa: E402
from gwcnet.device import resolve_device  # noqa: E402
from gwcnet.inference.confidence import (DEFAULT_LR_THRESHOLD, keep_ratio_curve,  # noqa: E402
                                         left_right_consistency)
from gwcnet.inference.metrics import valid_mask  # noqa: E402
from gwcnet.inference.visualize import nice_ticks  # noqa: E402
from result_files import result_stem, source_commit  # noqa: E402  (bench/, this folder)

RATIOS = [round(1.0 - 0.05 * k, 2) for k in range(19)]  # 1.00, 0.95, ..., 0.10
TABLE_RATIOS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5)
TARGET_KEEP, TARGET_REDUCTION = 0.8, 1 / 3
CURVES = {"entropy": (220, 60, 40), "entropy+lr": (40, 110, 200), "oracle": (150, 150, 150)}


def curves(disp: np.ndarray, entropy: np.ndarray, right: np.ndarray, gt: np.ndarray,
           maxdisp: int) -> Dict[str, object]:
    """The three curves over the pixels with ground truth, and the left-right check's share."""
    valid = valid_mask(gt, maxdisp)
    err = np.abs(disp - np.where(valid, gt, 0.0))[valid]
    lr_ok = left_right_consistency(disp, right, DEFAULT_LR_THRESHOLD)[valid]
    ent = entropy[valid]
    return {
        "pixels": int(valid.sum()),
        "lr_pass": float(lr_ok.mean()),
        "epe_lr_pass": float(err[lr_ok].mean()),
        "curves": {
            "entropy": keep_ratio_curve(err, ent, RATIOS),
            "entropy+lr": keep_ratio_curve(err, ent, RATIOS, rejected=~lr_ok),
            "oracle": keep_ratio_curve(err, err, RATIOS),
        },
    }


def plot(result: dict, path: Path, size=(720, 440)) -> None:
    """The curves as a PNG (Pillow only): EPE of the kept pixels against the share kept."""
    w, h = size
    left, right, top, bottom = 70, 20, 40, 60
    image = Image.new("RGB", size, (255, 255, 255))
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=14)
    epe_max = max(r["epe"] for rows in result["curves"].values() for r in rows)
    y_ticks, y_dec = nice_ticks(0.0, epe_max * 1.05, 6)
    y_hi = max(float(y_ticks[-1]), epe_max * 1.05)

    def xy(keep: float, epe: float):
        return (left + (keep - 0.1) / 0.9 * (w - left - right),
                h - bottom - epe / y_hi * (h - top - bottom))

    draw.rectangle([left, top, w - right, h - bottom], outline=(0, 0, 0))
    for t in y_ticks:
        x0, y = xy(0.1, float(t))
        draw.line([(left, y), (w - right, y)], fill=(230, 230, 230))
        draw.text((left - 6, y), f"{t:.{y_dec}f}", fill=(0, 0, 0), font=font, anchor="rm")
    for k in np.arange(0.1, 1.01, 0.1):
        x, y0 = xy(float(k), 0.0)
        draw.line([(x, top), (x, h - bottom)], fill=(230, 230, 230))
        draw.text((x, h - bottom + 6), f"{100 * k:.0f}%", fill=(0, 0, 0), font=font, anchor="mt")
    for name, colour in CURVES.items():
        rows = result["curves"][name]
        draw.line([xy(r["keep"], r["epe"]) for r in rows], fill=colour, width=3)
    draw.rectangle([left, top, w - right, h - bottom], outline=(0, 0, 0))
    draw.text((w / 2, h - 22), "share of pixels kept (lowest score first)", fill=(0, 0, 0),
              font=font, anchor="mm")
    draw.text((left, 12), "EPE of the kept pixels [px]; Motorcycle, gwcnet-gc-synthetic",
              fill=(0, 0, 0), font=font, anchor="lm")
    for i, (name, colour) in enumerate(CURVES.items()):
        y = top + 14 + 20 * i
        draw.line([(left + 14, y), (left + 44, y)], fill=colour, width=3)
        draw.text((left + 52, y), name, fill=(0, 0, 0), font=font, anchor="lm")
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, optimize=True)


def table(result: dict) -> List[str]:
    rows = {name: {r["keep"]: r for r in result["curves"][name]} for name in CURVES}
    lines = [f"{'kept':>5}  " + "  ".join(f"{n + ' EPE':>15}" for n in CURVES)
             + f"  {'entropy bad-2':>13}"]
    for keep in TABLE_RATIOS:
        lines.append(f"{100 * keep:>4.0f}%  " + "  ".join(
            f"{rows[n][keep]['epe']:>15.3f}" for n in CURVES)
            + f"  {100 * rows['entropy'][keep]['bad2']:>12.2f}%")
    return lines


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--out-dir", type=Path, default=None)
    p.add_argument("--plot", type=Path, default=ROOT / "docs" / "confidence_motorcycle.png")
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    left, right, gt = load_motorcycle()
    predictor = gwcnet.StereoPredictor(device=device, confidence=True, lr_check=True)
    maxdisp = predictor.model.maxdisp
    start = time.perf_counter()
    result = predictor(left, right)
    seconds = time.perf_counter() - start
    out = curves(result.disparity, result.entropy, result.right_disparity, gt, maxdisp)
    entropy_rows = {r["keep"]: r for r in out["curves"]["entropy"]}
    reduction = 1.0 - entropy_rows[TARGET_KEEP]["epe"] / entropy_rows[1.0]["epe"]
    out.update({
        "environment": {
            "timestamp": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "commit": source_commit(ROOT), "torch": torch.__version__, "device": str(device),
            "device_name": (torch.cuda.get_device_name(device) if device.type == "cuda"
                            else platform.processor() or platform.machine()),
            "cpu_threads": torch.get_num_threads(), "seconds": seconds,
        },
        "weights": "pretrained gwcnet-gc-synthetic", "maxdisp": maxdisp,
        "lr_threshold_px": DEFAULT_LR_THRESHOLD,
        "target": {"keep": TARGET_KEEP, "epe_reduction_at_least": TARGET_REDUCTION,
                   "epe_reduction": reduction, "met": reduction >= TARGET_REDUCTION},
    })
    print(f"Motorcycle {left.shape[1]}x{left.shape[0]}, {out['pixels']} pixels with ground "
          f"truth; the pair and its mirror in {seconds:.1f} s on {device}")
    print("\n".join(table(out)))
    print(f"left-right check ({DEFAULT_LR_THRESHOLD:g} px) passes {100 * out['lr_pass']:.1f}% "
          f"of them, EPE {out['epe_lr_pass']:.3f} px")
    print(f"keeping {100 * TARGET_KEEP:.0f}% by entropy lowers the EPE by "
          f"{100 * reduction:.1f}% (target >= {100 * TARGET_REDUCTION:.1f}%): "
          f"{'met' if reduction >= TARGET_REDUCTION else 'NOT met'}")
    path = result_stem("confidence_motorcycle", device.type, args.out_dir).with_suffix(".json")
    path.write_text(json.dumps(out, indent=2, allow_nan=False) + "\n")
    plot(out, args.plot)
    print(f"wrote {path} and {args.plot}")
    return 0 if math.isfinite(reduction) else 1


if __name__ == "__main__":
    sys.exit(main())
