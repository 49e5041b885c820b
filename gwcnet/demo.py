"""``gwcnet demo``: GwcNet on the Middlebury 2014 Motorcycle pair shipped with scikit-image.

``skimage.data.stereo_motorcycle()`` gives the left and right views (uint8, 500x741, the
benchmark's images downsampled 4x) and the ground-truth disparity at that resolution (float32,
at most 60 px; unknown pixels are ``inf`` in recent scikit-image, NaN in its docstring: both
count as unknown); :func:`load_motorcycle` reads the same files (:mod:`gwcnet.skimage_data`).

Without ``--loadckpt`` the demo runs the pretrained weights that ship with gwcnet
(:func:`gwcnet.load_pretrained`), or random ones, loudly flagged, where none ship.  The default
is the authors' test setting: full resolution (padded to 752x512) and maxdisp 192; the
full-size GwcNet-gc takes 12-35 s for it on a 2-core CPU (2 GB of memory).  ``--scale`` runs
the network on a downscaled pair (area averaging) for speed; its disparity map is then
upsampled back (bilinear, values divided by the scale), so that the scores are always taken at
the ground truth's resolution: EPE and Middlebury's bad-2.0 over every pixel with finite ground
truth, beside those of OpenCV's SGBM on the same pair where OpenCV is installed
(:mod:`gwcnet.baselines`).  ``--maxdisp`` is the range at the *network's* resolution.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from . import baselines
from .cli import CommandError, check_maxdisp_fits, prepare_output_dir
from .metrics import disparity_metrics, valid_mask
from .predict import add_model_arguments, format_metrics, model_from_args, predict, \
    write_prediction
from .skimage_data import load_motorcycle
from .visualize import write_disparity_image

__all__ = ["load_motorcycle", "predict_motorcycle", "add_parser", "main"]


def _scaled_width(width: int, scale: float) -> int:
    return max(1, round(width * scale))


def _resize(image: np.ndarray, scale: float) -> np.ndarray:
    """Area-average downscale of a uint8 ``[H, W, 3]`` image by ``scale`` <= 1."""
    if scale == 1.0:
        return image
    h, w = image.shape[:2]
    size = (_scaled_width(w, scale), _scaled_width(h, scale))
    return np.asarray(Image.fromarray(image).resize(size, Image.BOX))


def _upsample_disparity(disp: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """``[h, w]`` disparity at ``scale`` -> ``[H, W]`` at full resolution, in full-res pixels."""
    if scale == 1.0:
        return disp
    t = torch.from_numpy(disp)[None, None]
    up = F.interpolate(t, size=size, mode="bilinear", align_corners=False)[0, 0]
    return (up / scale).numpy()


def predict_motorcycle(model: torch.nn.Module, scale: float = 1.0, amp: str | None = None,
                       pair: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[np.ndarray, float]:
    """The network's disparity of the Motorcycle pair at full size, and the seconds inference
    took (synchronised, on the model's device).

    The network sees the pair downscaled by ``scale`` in (0, 1]; its output is brought back to
    500x741 full-size pixels.  ``pair``: the (left, right) images, if already loaded.
    """
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"--scale must be in (0, 1], got {scale}")
    left, right = pair if pair is not None else load_motorcycle()[:2]
    small_left, small_right = _resize(left, scale), _resize(right, scale)
    start = time.perf_counter()
    disp = predict(model, small_left, small_right, amp=amp)
    elapsed = time.perf_counter() - start  # predict returns numpy: the device is done
    return _upsample_disparity(disp, left.shape[:2], scale), elapsed


def _comparison(disp: np.ndarray, gt: np.ndarray, left: np.ndarray, right: np.ndarray,
                label: str) -> list[str]:
    """Lines of the table of EPE and bad-2.0 of the network and of SGBM over the pixels with
    finite ground truth."""
    rows = [(label, baselines.scores(disp, gt))]
    note = None
    if baselines.opencv_available():
        rows.append(("OpenCV SGBM (HH, 64 disparities, block 5)",
                     baselines.scores(baselines.sgbm(left, right), gt)))
    else:
        note = "OpenCV SGBM: not installed (pip install 'gwcnet[sgbm]' to compare)"
    width = max(len(name) for name, _ in rows)
    lines = [f"scores over the {rows[0][1]['pixels']} pixels with ground truth:",
             f"  {'method':<{width}}  {'EPE px':>7}  {'bad-2.0':>7}"]
    lines += [f"  {name:<{width}}  {m['epe']:>7.3f}  {100 * m['bad2']:>6.2f}%" for name, m in rows]
    return lines + ([note] if note else [])


def _print_build_info() -> None:
    try:
        import gwc_ops
    except ImportError as err:
        print(f"gwc_ops: not importable ({err})")
        return
    info = gwc_ops.build_info()
    print("gwc_ops build: " + ", ".join(f"{k}={v}" for k, v in info.items()))


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``demo`` on an argparse subparsers object."""
    parser = subparsers.add_parser(
        "demo", help="run on scikit-image's Middlebury Motorcycle pair",
        description="Run GwcNet on the Middlebury 2014 Motorcycle pair that ships with "
                    "scikit-image (741x500) and score it against its ground truth.  Writes "
                    "motorcycle_disp.pfm, motorcycle_disp.png (KITTI 16-bit), "
                    "motorcycle_color.png, motorcycle_error.png and motorcycle_gt_color.png.")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="resolution the network runs at, relative to 741x500, in (0, 1]; "
                             "--maxdisp counts pixels at that resolution (default: %(default)s)")
    add_model_arguments(parser)
    parser.add_argument("--out", default="demo_out", help="output folder (default: %(default)s)")
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    """Run the demo; returns the exit status."""
    if not 0.0 < args.scale <= 1.0:
        raise CommandError(f"--scale must be in (0, 1], got {args.scale}")
    left, right, gt = load_motorcycle()
    check_maxdisp_fits(args.maxdisp, _scaled_width(left.shape[1], args.scale),
                       f"the Motorcycle pair at --scale {args.scale:g}")
    loaded = model_from_args(args)
    out_dir = prepare_output_dir(args.out)
    _print_build_info()
    print(f"model {loaded.model.name}, maxdisp {loaded.model.maxdisp} at scale {args.scale:g}, "
          f"impl {args.impl}, device {loaded.device}, amp {args.amp}")
    print(f"weights: {loaded.weights}")
    disp, elapsed = predict_motorcycle(loaded.model, args.scale, args.amp, (left, right))
    valid = valid_mask(gt, loaded.model.maxdisp / args.scale)
    # One colour range for prediction and ground truth, so that the two pictures compare.
    vmax = float(gt[valid].max())
    written = write_prediction(out_dir, "motorcycle", disp, gt, valid, vmax=vmax)
    gt_picture = out_dir / "motorcycle_gt_color.png"
    write_disparity_image(gt_picture, gt, valid, vmax=vmax)
    metrics = disparity_metrics(disp, gt, valid)
    h, w = _resize(left, args.scale).shape[:2]
    print(f"inference at {w}x{h}: {elapsed:.2f} s")
    print(f"vs ground truth at {gt.shape[1]}x{gt.shape[0]} ({int(valid.sum())} valid pixels): "
          f"{format_metrics(metrics)}")
    print(f"Middlebury bad-2.0: {100 * metrics['thres2']:.2f}%")
    label = (f"GwcNet ({loaded.weights})" if loaded.trained
             else "GwcNet (UNTRAINED random weights)")
    print("\n".join(_comparison(disp, gt, left, right, label)))
    print("wrote " + ", ".join(str(p) for p in written + [gt_picture]))
    if loaded.trained:
        shipped = loaded.weights.startswith("pretrained ")
        print(f"weights used: {loaded.weights} (shipped with gwcnet)" if shipped
              else f"weights used: trained checkpoint {loaded.weights}")
    else:
        print("weights used: UNTRAINED (random initialisation) -- no --loadckpt, no "
              "$GWCNET_WEIGHTS and no pretrained weights (or --untrained); the disparity map "
              "and the numbers above are MEANINGLESS.")
    return 0
