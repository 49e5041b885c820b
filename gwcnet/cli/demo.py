"""``gwcnet demo``: the network on scikit-image's Motorcycle pair, scored beside OpenCV SGBM
(:mod:`gwcnet.inference.demo`)."""

from __future__ import annotations

import argparse

from ..data.skimage_data import load_motorcycle
from ..errors import CommandError
from ..files import prepare_output_dir
from ..data.io import write_image
from ..inference.confidence import entropy_mask
from ..inference.demo import (CLOUD_KEEP, MOTORCYCLE_CALIBRATION, cloud_picture, comparison,
                              predict_motorcycle_confidence, resize, scaled_width)
from ..inference.metrics import disparity_metrics, format_metrics, valid_mask
from ..inference.predict import write_prediction
from ..inference.visualize import write_disparity_image
from .args import check_maxdisp_fits
from .options import add_model_arguments, model_from_args

__all__ = ["add_parser", "main"]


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
                    "motorcycle_color.png, motorcycle_error.png, motorcycle_gt_color.png and "
                    "motorcycle_cloud.png (the point cloud of the surest pixels).")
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
    check_maxdisp_fits(args.maxdisp, scaled_width(left.shape[1], args.scale),
                       f"the Motorcycle pair at --scale {args.scale:g}")
    loaded = model_from_args(args)
    out_dir = prepare_output_dir(args.out)
    _print_build_info()
    print(f"model {loaded.model.name}, maxdisp {loaded.model.maxdisp} at scale {args.scale:g}, "
          f"impl {args.impl}, device {loaded.device}, amp {args.amp}")
    print(f"weights: {loaded.weights}")
    disp, entropy, elapsed = predict_motorcycle_confidence(loaded.model, args.scale, args.amp,
                                                           (left, right))
    valid = valid_mask(gt, loaded.model.maxdisp / args.scale)
    # One colour range for prediction and ground truth, so that the two pictures compare.
    vmax = float(gt[valid].max())
    written = write_prediction(out_dir, "motorcycle", disp, gt, valid, vmax=vmax)
    gt_picture = out_dir / "motorcycle_gt_color.png"
    write_disparity_image(gt_picture, gt, valid, vmax=vmax)
    metrics = disparity_metrics(disp, gt, valid)
    h, w = resize(left, args.scale).shape[:2]
    print(f"inference at {w}x{h}: {elapsed:.2f} s")
    print(f"vs ground truth at {gt.shape[1]}x{gt.shape[0]} ({int(valid.sum())} valid pixels): "
          f"{format_metrics(metrics)}")
    print(f"Middlebury bad-2.0: {100 * metrics['thres2']:.2f}%")
    label = (f"GwcNet ({loaded.weights})" if loaded.trained
             else "GwcNet (UNTRAINED random weights)")
    print("\n".join(comparison(disp, gt, left, right, label)))
    sure = entropy_mask(entropy, keep=CLOUD_KEEP) & valid
    print(f"over the {100 * CLOUD_KEEP:.0f}% of pixels of lowest entropy: EPE "
          f"{float(abs(disp - gt)[sure].mean()):.3f} px ({int(sure.sum())} with ground truth)")
    cloud_path = out_dir / "motorcycle_cloud.png"
    picture, count = cloud_picture(disp, entropy, left)
    write_image(cloud_path, picture)
    c = MOTORCYCLE_CALIBRATION
    print(f"point cloud of those pixels: {count} points, seen from the upper left in "
          f"{cloud_path}; calibration: {c.source}, focal {c.focal:g} px, baseline "
          f"{c.baseline:g} mm, doffs {c.doffs:g} px")
    print("wrote " + ", ".join(str(p) for p in written + [gt_picture, cloud_path]))
    if loaded.trained:
        shipped = loaded.weights.startswith("pretrained ")
        print(f"weights used: {loaded.weights} (shipped with gwcnet)" if shipped
              else f"weights used: trained checkpoint {loaded.weights}")
    else:
        print("weights used: UNTRAINED (random initialisation) -- no --loadckpt, no "
              "$GWCNET_WEIGHTS and no pretrained weights (or --untrained); the disparity map "
              "and the numbers above are MEANINGLESS.")
    return 0
