"""Validation during a run (:class:`Validation`: rank 0 evaluates, the other processes wait;
results in the log, LOGDIR/validation.jsonl and TensorBoard), the validation set of
``--dataset`` (:func:`validation_set`), and the images of a training step in TensorBoard
(:func:`log_images`)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from torch import nn
from torch.utils.data import Dataset

from ..data.datasets import DEFAULT_PROTOCOL, SyntheticDataset, open_dataset
from ..data.transforms import denormalize, eval_transform, parse_size
from ..files import json_safe, writing
from ..inference.evaluate import DEFAULT_SPLIT, evaluate_dataset, synthetic_config
from .distributed import Runtime, barrier

__all__ = ["Validation", "validation_set", "log_images"]

log = logging.getLogger(__name__)


def validation_set(args: argparse.Namespace, crop: tuple[int, int], maxdisp: int,
                   options: dict) -> Dataset | None:
    """The validation set of ``--dataset``: synthetic scenes of ``--val-size`` (default the
    training ``crop``), or the dataset's validation split (``--testlist`` or its default;
    None, with a warning, where there is none).  ``options``: the dataset options shared
    with the training set (root, pass, ground truth, resolution, seed)."""
    if args.dataset == "synthetic":
        h, w = parse_size(args.val_size, "--val-size") if args.val_size else crop
        return SyntheticDataset(args.val_samples or 32, synthetic_config(h, w, maxdisp),
                                eval_transform("pad16"), args.seed, split="val")
    protocol = DEFAULT_PROTOCOL[args.dataset]
    try:
        return open_dataset(args.dataset, list_file=args.testlist,
                            split=DEFAULT_SPLIT[args.dataset],
                            transform=eval_transform(protocol), on_error="skip", **options)
    except (FileNotFoundError, ValueError) as exc:
        log.warning("no validation set (%s); pass --testlist to validate", exc)
        return None


class Validation:
    """Validation of ``net`` (up to ``maxdisp``) on ``dataset`` (None: no validation, as on
    ranks other than 0) with ``workers`` loader processes; ``--amp``, ``--val-batch-size``
    and (but for the synthetic set, whose size it sets) ``--val-samples`` come from ``args``.
    """

    def __init__(self, net: nn.Module, dataset: Dataset | None, rt: Runtime,
                 args: argparse.Namespace, maxdisp: int, workers: int, logdir: Path):
        self.net, self.dataset, self.rt, self.args = net, dataset, rt, args
        self.maxdisp, self.workers, self.logdir = maxdisp, workers, logdir

    def __call__(self, step: int, epoch: int, tb) -> dict | None:
        """Validate after ``step`` (of ``epoch``) on rank 0, the others waiting at a barrier;
        returns the record written to validation.jsonl (None where not validated)."""
        result = None
        if self.rt.is_main and self.dataset is not None:
            a = self.args
            limit = a.val_samples if a.dataset != "synthetic" else None
            report = evaluate_dataset(self.net, self.dataset, device=self.rt.device, amp=a.amp,
                                      batch_size=a.val_batch_size, workers=self.workers,
                                      maxdisp=self.maxdisp, max_images=limit)
            m = report["metrics"]
            log.info("validation after step %d: %d images, EPE %.4f, D1 %.4f, >1px %.4f, "
                     ">2px %.4f, >3px %.4f", step, report["evaluated"], m["epe"], m["d1"],
                     m["thres1"], m["thres2"], m["thres3"])
            result = {"step": step, "epoch": epoch, "images": report["evaluated"],
                      **m, "time_per_image_s": report["timing"]["mean_after_first_s"]}
            path = self.logdir / "validation.jsonl"
            with writing(path), open(path, "a") as f:
                f.write(json.dumps(json_safe(result)) + "\n")
            if tb is not None:
                for key, value in m.items():
                    tb.add_scalar(f"val/{key}", value, step)
        barrier(self.rt)
        return result


def log_images(tb, step: int, result: dict, maxdisp: int) -> None:
    """The first sample of step ``step``'s last micro-batch in TensorBoard ``tb``: left image,
    estimated and true disparity (coloured up to the largest true one, else ``maxdisp``) and
    the error image."""
    from ..inference.visualize import colorize_disparity, error_image

    pred = result["preds"][-1][0].detach().float().cpu().numpy()
    gt = result["gt"][0].cpu().numpy()
    valid = result["valid"][0].cpu().numpy()
    vmax = float(gt[valid].max()) if valid.any() else float(maxdisp)
    tb.add_image("train/left", denormalize(result["left"][0].float().cpu()), step)
    tb.add_image("train/disp_est", colorize_disparity(pred, vmin=0, vmax=vmax), step,
                 dataformats="HWC")
    tb.add_image("train/disp_gt", colorize_disparity(gt, valid, 0, vmax), step,
                 dataformats="HWC")
    tb.add_image("train/error", error_image(pred, gt, valid, legend=False), step,
                 dataformats="HWC")
