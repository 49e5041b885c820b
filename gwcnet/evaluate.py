"""Evaluation (``gwcnet evaluate``) and the KITTI submission writer.

Metrics are the authors': on the pixels with valid ground truth and ``gt < maxdisp``, per image
(:mod:`gwcnet.metrics`), averaged over images, skipping images with less than 10% valid pixels:
EPE, D1 (error > 3 px and > 5% of the true disparity), > 1/2/3 px (> 2 px is Middlebury's
bad-2.0).  Each run writes ``report_<dataset>_<split>.json`` and ``.md`` with the means, the
per-image values and the network's time per image (``..._interrupted.json`` and ``.md``, for
the images done, when Ctrl-C or SIGTERM stops it).

:func:`write_kitti_submission` writes KITTI's ``disp_0/<name>.png`` uint16 files at each image's
original size (test-time padding removed, values rounded and clipped to the 16-bit range) and
zips them.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import statistics
import sys
import time
import zipfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from .cli import check_maxdisp_fits, fraction, non_negative_int, positive_int, prepare_output_dir
from .datasets import (DATASETS, DEFAULT_PROTOCOL, StereoDataset, collate, open_dataset,
                       worker_init)
from .io import write_kitti_disparity
from .lists import add_discovery_arguments
from .metrics import METRIC_NAMES, MetricAverager
from .predict import add_model_arguments, model_from_args
from .synthetic import SyntheticConfig
from .transforms import PROTOCOLS, parse_size, eval_transform
from .utils import (Interrupted, StopSignals, atomic_write, atomic_write_text, autocast,
                    json_safe, write_json)

__all__ = ["crop_to_original", "evaluate_dataset", "write_kitti_submission", "write_report",
           "write_json", "json_safe", "add_parser", "main"]

# Splits evaluated by default: the authors' validation/test split of each data set.
DEFAULT_SPLIT = {"synthetic": "val", "sceneflow": "test", "kitti2015": "val", "kitti2012": "val",
                 "middlebury": "train"}
# Synthetic disparities span this fraction of the network's range (the rest is headroom).
SYNTHETIC_DISP_FRACTION = 0.75


def synthetic_config(height: int, width: int, maxdisp: int) -> SyntheticConfig:
    """The synthetic scenes used for a network of range ``maxdisp`` at ``height x width``."""
    return SyntheticConfig(height=height, width=width,
                           max_disp=SYNTHETIC_DISP_FRACTION * maxdisp)


def crop_to_original(pred: Tensor, pad: Tensor | None) -> Tensor:
    """Remove test-time padding: pred ``[H', W']``, pad ``(top, bottom, left, right)``."""
    if pad is None:
        return pred
    top, bottom, left, right = (int(v) for v in pad)
    h, w = pred.shape[-2:]
    return pred[..., top:h - bottom, left:w - right]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def evaluate_dataset(model: nn.Module, dataset: StereoDataset, *, device: torch.device,
                     amp: str = "none", batch_size: int = 1, workers: int = 0,
                     maxdisp: int | None = None, min_valid_ratio: float = 0.1,
                     max_images: int | None = None, progress: bool = False,
                     on_prediction: Callable[[str, np.ndarray], None] | None = None,
                     stop_on_interrupt: bool = False) -> dict:
    """Run ``model`` (eval mode, no grad) over ``dataset`` and compute the metrics.

    Args:
        model: forward(left, right) -> list whose last entry is ``[B, H, W]`` disparity.
        dataset: samples already through a test transform.
        maxdisp: only ground truth below it counts (default: ``model.maxdisp``).
        max_images: evaluate only the first N samples.
        on_prediction: called with ``(name, disparity [H, W] at the original size)`` for
            every image (e.g. to write a submission).
        stop_on_interrupt: SIGINT or SIGTERM (in the main thread) ends the run after the
            batch in progress, a KeyboardInterrupt at once, and the report covers the images
            done, with ``"interrupted"`` the signal number; otherwise they propagate.

    Returns:
        ``{"images", "images_total", "interrupted", "skipped_low_valid", "unreadable",
        "metrics": {name: mean}, "timing": {...}, "per_image": [...]}``; metrics are NaN
        without ground truth; ``"interrupted"`` is None for a complete run.
    """
    maxdisp = maxdisp if maxdisp is not None else getattr(model, "maxdisp", None)
    if max_images is not None and max_images < len(dataset):
        dataset = Subset(dataset, range(max_images))
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers,
                        collate_fn=collate, pin_memory=device.type == "cuda",
                        worker_init_fn=worker_init)
    averager = MetricAverager(min_valid_ratio)
    per_image: list[dict] = []
    unreadable: list[str] = []
    times: list[float] = []
    interrupted = None
    was_training = model.training
    model.eval()
    # A stop is a recorded signal, checked after each batch, so that none is lost (one raised
    # as KeyboardInterrupt can land in a finaliser, which drops it); a second Ctrl-C, or one
    # where nothing records it, still ends the loop at once through the except below.
    stop = StopSignals() if stop_on_interrupt else contextlib.nullcontext()

    def stopped() -> bool:
        return stop_on_interrupt and stop.signum is not None

    try:
        with stop:
            for batch in tqdm(loader, desc="evaluate", disable=not progress, dynamic_ncols=True):
                unreadable += batch["bad"]
                if "left" not in batch:
                    if stopped():
                        break
                    continue
                left = batch["left"].to(device, non_blocking=True)
                right = batch["right"].to(device, non_blocking=True)
                _sync(device)
                start = time.perf_counter()
                with torch.no_grad(), autocast(amp, device):
                    pred = model(left, right)[-1].float()
                _sync(device)
                per = (time.perf_counter() - start) / left.shape[0]
                times += [per] * left.shape[0]
                results: list = [None] * left.shape[0]
                if "disp" in batch:
                    gt = batch["disp"].to(device)
                    valid = batch["valid"].to(device)
                    if maxdisp is not None:
                        valid = valid & (gt < maxdisp)
                    results = averager.update(pred, gt, valid)
                for i, name in enumerate(batch["name"]):
                    entry = {"name": name, "time_s": per}
                    if "disp" in batch:
                        entry.update(results[i] or {"skipped": "fewer than "
                                                    f"{min_valid_ratio:.0%} valid pixels"})
                    per_image.append(entry)
                    if on_prediction is not None:
                        pad = batch["pad"][i] if "pad" in batch else None
                        full = crop_to_original(pred[i], pad).cpu().numpy()
                        size = batch["orig_size"][i].tolist() if "orig_size" in batch else None
                        if size is not None and list(full.shape) != size:
                            raise ValueError(f"{name}: the test protocol changed the image "
                                             f"size ({size} -> {list(full.shape)}); use a "
                                             f"padding protocol (kitti, pad16) to get "
                                             f"predictions at the original size")
                        on_prediction(name, full)
                if stopped():
                    break
            if stopped():
                interrupted = stop.signum
    except KeyboardInterrupt as exc:
        if not stop_on_interrupt:
            raise
        interrupted = getattr(exc, "signum", signal.SIGINT)
    finally:
        model.train(was_training)
    summary = averager.summary()
    later = times[1:] or times
    return {
        "images": len(per_image),
        "images_total": len(dataset),
        "interrupted": interrupted,
        "evaluated": summary["images"],
        "skipped_low_valid": summary["skipped"],
        "unreadable": unreadable,
        "metrics": {k: summary[k] for k in METRIC_NAMES},
        "timing": {
            "mean_s": statistics.fmean(times) if times else math.nan,
            "median_s": statistics.median(times) if times else math.nan,
            # The first batch pays for warm-up (cuDNN autotuning, allocator growth).
            "first_s": times[0] if times else math.nan,
            "mean_after_first_s": statistics.fmean(later) if later else math.nan,
        },
        "per_image": per_image,
    }


def write_kitti_submission(predictions: Iterable[tuple[str, np.ndarray]],
                           out_dir: str | os.PathLike) -> Path:
    """Write a KITTI stereo submission: ``out_dir/disp_0/<basename>.png`` for each
    ``(name, disparity [H, W] at the original image size)``, and ``out_dir/submission.zip``
    holding ``disp_0/``.

    Values are clipped to ``[0, 65535 / 256]`` and stored as ``round(d * 256)`` (every pixel
    valid, as the benchmark expects a dense map).  Returns the zip path.
    """
    out_dir = Path(out_dir)
    disp_dir = out_dir / "disp_0"
    disp_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for name, disp in predictions:
        base = Path(name).name
        if not base.endswith(".png"):
            base = Path(base).stem + ".png"
        if base in names:
            raise ValueError(f"two predictions for the same KITTI file name {base!r}")
        d = np.clip(np.nan_to_num(np.asarray(disp, dtype=np.float64), nan=0.0), 0.0,
                    65535.0 / 256.0)
        write_kitti_disparity(disp_dir / base, d, np.ones(d.shape, dtype=bool))
        names.append(base)
    if not names:
        raise ValueError("no predictions to write into the KITTI submission")

    def write_zip(f) -> None:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for base in sorted(names):
                zf.write(disp_dir / base, f"disp_0/{base}")

    return atomic_write(out_dir / "submission.zip", write_zip)


def _markdown(report: dict) -> str:
    m = report["metrics"]
    lines = [f"# GwcNet evaluation: {report['dataset']} ({report['split']})", "",
             f"- weights: `{report['weights']}`",
             f"- protocol: {report['protocol']}, maxdisp {report['maxdisp']}, amp "
             f"{report['amp']}, impl {report['impl']}, device {report['device']}",
             f"- images: {report['images']} ({report['evaluated']} with metrics, "
             f"{report['skipped_low_valid']} skipped with < 10% valid pixels, "
             f"{len(report['unreadable'])} unreadable)",
             f"- time per image: {1000 * report['timing']['mean_after_first_s']:.1f} ms mean "
             f"after the first, {1000 * report['timing']['median_s']:.1f} ms median", ""]
    if report.get("interrupted"):
        lines[-1:-1] = [f"- **interrupted** after {report['images']} of "
                        f"{report['images_total']} images: the numbers cover those only"]
    if not math.isnan(m["epe"]):
        lines += ["| EPE [px] | D1 [%] | >1px [%] | >2px (bad-2.0) [%] | >3px [%] |",
                  "|---:|---:|---:|---:|---:|",
                  f"| {m['epe']:.4f} | {100 * m['d1']:.3f} | {100 * m['thres1']:.3f} | "
                  f"{100 * m['thres2']:.3f} | {100 * m['thres3']:.3f} |", "",
                  "## Per image", "", "| image | EPE | D1 [%] | >2px [%] | ms |",
                  "|---|---:|---:|---:|---:|"]
        for e in report["per_image"]:
            if "epe" in e:
                lines.append(f"| {e['name']} | {e['epe']:.3f} | {100 * e['d1']:.2f} | "
                             f"{100 * e['thres2']:.2f} | {1000 * e['time_s']:.1f} |")
            else:
                lines.append(f"| {e['name']} | skipped | | | {1000 * e['time_s']:.1f} |")
    else:
        lines.append("No ground truth: no metrics.")
    if report["unreadable"]:
        lines += ["", "## Unreadable samples", ""] + [f"- {msg}" for msg in report["unreadable"]]
    return "\n".join(lines) + "\n"


def write_report(report: dict, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``report_<dataset>_<split>.json`` (NaN as ``null``) and ``.md`` into ``out_dir``;
    ``report_<dataset>_<split>_interrupted.*`` for an interrupted run, which leaves the report
    of an earlier complete run in place."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"report_{report['dataset']}_{report['split']}"
    if report.get("interrupted"):
        stem += "_interrupted"
    json_path, md_path = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    write_json(json_path, report)
    atomic_write_text(md_path, _markdown(report))
    return json_path, md_path


# ------------------------------------------------------------------------------------ command

def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """Data set selection options shared by ``train`` and ``evaluate``."""
    g = parser.add_argument_group("data")
    g.add_argument("--dataset", choices=DATASETS, default="synthetic",
                   help="data set (default: synthetic, generated on the fly)")
    g.add_argument("--datapath", default=None, help="root folder of the data set")
    add_discovery_arguments(g)
    g.add_argument("--workers", type=non_negative_int, default=None,
                   help="data loading processes (default: 0 on the CPU, else up to 12)")


def default_workers(requested: int | None, device: torch.device, processes: int = 1) -> int:
    """``requested``, or 0 on the CPU (workers would compete with the network for cores) and
    up to 12 per process on a GPU (the synthetic set renders ~8 samples/s per worker)."""
    if requested is not None:
        if requested < 0:
            raise ValueError(f"--workers must be >= 0, got {requested}")
        return requested
    if device.type == "cpu":
        return 0
    return max(1, min(12, (os.cpu_count() or 2) // processes - 1))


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
    """Run ``gwcnet evaluate``: the report folder is checked first, the metrics printed before
    the report is written; Ctrl-C or SIGTERM stops early and writes the partial report."""
    loaded = model_from_args(args)
    model = loaded.model
    ds, split, protocol = open_eval_dataset(args, model.maxdisp)
    if args.maxdisp is not None:
        width = _network_width(ds)
        if width is not None:
            check_maxdisp_fits(args.maxdisp, width, f"the {args.dataset} images under the "
                               f"{protocol} protocol")
    out = prepare_output_dir(args.out)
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
