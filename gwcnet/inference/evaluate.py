"""Evaluation of a network on a data set (``gwcnet evaluate``) and the KITTI submission writer.

Metrics are the authors': on the pixels with valid ground truth and ``gt < maxdisp``, per image
(:mod:`gwcnet.inference.metrics`), averaged over images, skipping images with less than 10%
valid pixels: EPE, D1 (error > 3 px and > 5% of the true disparity), > 1/2/3 px (> 2 px is Middlebury's
bad-2.0).  Each run writes ``report_<dataset>_<split>.json`` and ``.md`` with the means, the
per-image values and the network's time per image (``..._interrupted.json`` and ``.md``, for
the images done, when Ctrl-C or SIGTERM stops it).

:func:`write_kitti_submission` writes KITTI's ``disp_0/<name>.png`` uint16 files at each image's
original size (test-time padding removed, values rounded and clipped to the 16-bit range) and
zips them.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import statistics
import time
import zipfile
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from ..data.datasets import StereoDataset, collate, stop_workers, worker_init
from ..data.io import write_kitti_disparity
from ..data.synthetic import SyntheticConfig
from ..device import autocast
from ..files import atomic_write, atomic_write_files, json_text
from ..signals import StopSignals
from .metrics import METRIC_NAMES, MetricAverager

__all__ = ["DEFAULT_SPLIT", "synthetic_config", "crop_to_original", "evaluate_dataset",
           "write_kitti_submission", "write_report", "default_workers"]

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

    batches = iter(loader)
    try:
        with stop:
            for batch in tqdm(batches, desc="evaluate", disable=not progress,
                              total=len(loader), dynamic_ncols=True):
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
        stop_workers(batches)  # now, however the loop ended (see stop_workers)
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
    """Write ``report_<dataset>_<split>.json`` (NaN as ``null``) and ``.md`` into ``out_dir``,
    both or (on a WriteError) neither; ``report_<dataset>_<split>_interrupted.*`` for an
    interrupted run, which leaves the report of an earlier complete run in place."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"report_{report['dataset']}_{report['split']}"
    if report.get("interrupted"):
        stem += "_interrupted"
    json_path, md_path = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    texts = {json_path: json_text(report), md_path: _markdown(report)}
    # Both or neither: a failed write (a full disk) never pairs a new JSON with an old .md.
    atomic_write_files([(path, lambda f, text=text: f.write(text.encode("utf-8")))
                        for path, text in texts.items()])
    return json_path, md_path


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
