"""``gwcnet evaluate``: the authors' metrics of a network on a data set, as a JSON and a markdown
report (:mod:`gwcnet.inference.evaluate`), and optionally a KITTI submission."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

from ..data.datasets import DEFAULT_PROTOCOL, StereoDataset, open_dataset
from ..data.transforms import PROTOCOLS, eval_transform, parse_size
from ..errors import Interrupted
from ..files import prepare_output_dir
from ..lock import FolderLock
from ..inference.evaluate import (DEFAULT_SPLIT, default_workers, evaluate_dataset,
                                  synthetic_config, write_kitti_submission, write_report)
from .args import check_maxdisp_fits, fraction, positive_int
from .options import LoadedModel, add_data_arguments, add_model_arguments, model_from_args

__all__ = ["add_parser", "open_eval_dataset", "main"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "evaluate", help="evaluate a checkpoint on a data set",
        description="Evaluate GwcNet with the authors' metrics (EPE, D1, >1/2/3 px per image, "
                    "averaged) and protocols; write a JSON and a markdown report, and "
                    "optionally a KITTI submission.")
    add_data_arguments(p)
    g = p.add_argument_group("evaluation")
    g.add_argument("--testlist", default=None,
                   help="list file of the samples (default: discovered under --datapath)")
    g.add_argument("--split", default=None,
                   help="split to discover (default: val for KITTI, test for Scene Flow, "
                        "train for Middlebury; test = KITTI test set, no ground truth)")
    g.add_argument("--protocol", choices=PROTOCOLS, default=None,
                   help="test-time cropping/padding (default: the data set's: sceneflow crop "
                        "960x512, kitti pad 1248x384, else pad to multiples of 16)")
    g.add_argument("--size", default=None, help="HxW of the crop/pad of the protocol")
    g.add_argument("--batch-size", type=positive_int, default=1)
    g.add_argument("--max-images", type=positive_int, default=None,
                   help="only the first N samples")
    g.add_argument("--min-valid", type=fraction, default=0.1,
                   help="skip images with a smaller fraction of valid pixels (default 0.1)")
    g.add_argument("--out", default="eval_results", help="report folder (default: %(default)s)")
    g.add_argument("--submission", action="store_true",
                   help="also write a KITTI submission (disp_0/*.png at the original sizes, "
                        "zipped) into OUT/submission_<dataset>_<split>/")
    g.add_argument("--synthetic-samples", type=positive_int, default=32,
                   help="number of synthetic validation scenes (default 32)")
    g.add_argument("--synthetic-size", default="256x512", help="HxW of synthetic scenes")
    g.add_argument("--seed", type=int, default=1, help="seed of the synthetic scenes")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_model_arguments(p)
    p.set_defaults(func=main)
    return p


def open_eval_dataset(args: argparse.Namespace, maxdisp: int) -> tuple[StereoDataset, str, str]:
    """The data set, split and protocol that ``args`` describe."""
    split = args.split or DEFAULT_SPLIT[args.dataset]
    protocol = args.protocol or DEFAULT_PROTOCOL[args.dataset]
    size = parse_size(args.size, "--size") if args.size else None
    h, w = parse_size(args.synthetic_size, "--synthetic-size")
    ds = open_dataset(args.dataset, root=args.datapath, list_file=args.testlist, split=split,
                      transform=eval_transform(protocol, size), seed=args.seed,
                      on_error="skip", synthetic_length=args.synthetic_samples,
                      synthetic_config=synthetic_config(h, w, maxdisp), pass_=args.pass_,
                      gt=args.gt, resolution=args.resolution)
    return ds, split, protocol


def _network_width(ds: StereoDataset) -> int | None:
    """Width of the first sample as the network sees it (after the protocol's crop/pad)."""
    sample = ds[0]
    return int(sample["left"].shape[-1]) if "left" in sample else None


def main(args: argparse.Namespace) -> int:
    """Run ``gwcnet evaluate``: the report folder is checked and locked first (status 2 when
    another gwcnet command writes there), the metrics printed before the report is written;
    Ctrl-C or SIGTERM stops early and writes the partial report."""
    loaded = model_from_args(args)
    model = loaded.model
    ds, split, protocol = open_eval_dataset(args, model.maxdisp)
    if args.maxdisp is not None:
        width = _network_width(ds)
        if width is not None:
            check_maxdisp_fits(args.maxdisp, width, f"the {args.dataset} images under the "
                               f"{protocol} protocol")
    out = prepare_output_dir(args.out)
    # One evaluate (or other gwcnet command) at a time: two would write the same reports.
    with FolderLock(out, "evaluate", option="--out"):
        return _evaluate(args, loaded, ds, split, protocol, out)


def _evaluate(args: argparse.Namespace, loaded: LoadedModel, ds: StereoDataset, split: str,
              protocol: str, out: Path) -> int:
    """The evaluation of ``main`` once the report folder ``out`` is this process's."""
    model = loaded.model
    workers = default_workers(args.workers, loaded.device)
    count = min(len(ds), args.max_images or len(ds))
    print(f"evaluating {loaded.weights} ({model.name}, maxdisp {model.maxdisp}) on {count} "
          f"{args.dataset} {split} images, protocol {protocol}, device {loaded.device}",
          flush=True)
    predictions: list[tuple[str, np.ndarray]] = []
    report = evaluate_dataset(
        model, ds, device=loaded.device, amp=args.amp, batch_size=args.batch_size,
        workers=workers, min_valid_ratio=args.min_valid, max_images=args.max_images,
        progress=not args.no_progress, stop_on_interrupt=True,
        on_prediction=(lambda name, d: predictions.append((name, d))) if args.submission
        else None)
    device_name = (torch.cuda.get_device_name(loaded.device) if loaded.device.type == "cuda"
                   else "cpu")
    report = {"dataset": args.dataset, "split": split, "protocol": protocol,
              "weights": loaded.weights, "model": model.name, "maxdisp": model.maxdisp,
              "impl": model.impl, "amp": args.amp, "device": device_name, **report}
    interrupted = report["interrupted"]
    m = report["metrics"]
    if not math.isnan(m["epe"]):
        partial = (f" (partial: {report['images']} of {report['images_total']})"
                   if interrupted else "")
        print(f"{args.dataset} {split}: {report['evaluated']} images{partial}  EPE "
              f"{m['epe']:.4f} px  D1 {100 * m['d1']:.3f}%  >1px {100 * m['thres1']:.3f}%  "
              f">2px {100 * m['thres2']:.3f}%  >3px {100 * m['thres3']:.3f}%  "
              f"{1000 * report['timing']['mean_after_first_s']:.1f} ms/image", flush=True)
    # A submission of part of the test set would be refused by the benchmark: none then.
    if args.submission and not interrupted:
        report["submission"] = str(write_kitti_submission(
            predictions, out / f"submission_{args.dataset}_{split}"))
    json_path, md_path = write_report(report, out)
    if report["unreadable"]:
        print(f"gwcnet evaluate: warning: {len(report['unreadable'])} unreadable samples were "
              f"skipped (listed in {md_path})", file=sys.stderr)
    print(f"report: {json_path} {md_path}")
    if interrupted:
        raise Interrupted(interrupted, f"{report['images']} of {report['images_total']} "
                                       f"images evaluated; partial report in {json_path}")
    if args.submission:
        print(f"submission: {report['submission']}")
    return 0
