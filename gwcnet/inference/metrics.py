"""Disparity error metrics as computed by the GwcNet authors (``utils/metrics.py`` of their code).

On the valid pixels of one image, with ``E = |pred - gt|``:

* ``epe``    mean of ``E`` (end-point error, px);
* ``d1``     fraction with ``E > 3`` and ``E > 0.05 * |gt|`` (KITTI's D1);
* ``thres1``, ``thres2``, ``thres3``  fraction with ``E > 1``, ``> 2``, ``> 3`` px.
  ``thres2`` is Middlebury's "bad 2.0" (as a fraction, not a percentage).

Over a data set the authors compute each metric per image and average the per-image values,
skipping an image whose mask keeps less than 10% of its pixels with positive ground truth
(:class:`MetricAverager`).  Inputs may be numpy arrays or torch tensors (any device).
"""

from __future__ import annotations

import math
from typing import Union

import numpy as np
import torch
from torch import Tensor

__all__ = ["METRIC_NAMES", "valid_mask", "disparity_metrics", "valid_ratio", "MetricAverager"]

METRIC_NAMES = ("epe", "d1", "thres1", "thres2", "thres3")

ArrayLike = Union[np.ndarray, Tensor]


def _tensor(x: ArrayLike, device: torch.device | None = None) -> Tensor:
    return torch.as_tensor(x, device=device)


def valid_mask(gt: ArrayLike, maxdisp: float | None = None) -> ArrayLike:
    """The authors' evaluation mask: ``gt > 0`` (and ``gt < maxdisp`` if given), finite.

    Returns a bool array of ``gt``'s shape and kind (numpy in, numpy out; tensor in, tensor out).
    """
    if isinstance(gt, Tensor):
        mask = torch.isfinite(gt) & (gt > 0)
    else:
        gt = np.asarray(gt)
        mask = np.isfinite(gt) & (gt > 0)
    if maxdisp is not None:
        mask = mask & (gt < maxdisp)
    return mask


def _check_shapes(pred: Tensor, gt: Tensor, valid: Tensor) -> None:
    if pred.shape != gt.shape or valid.shape != gt.shape:
        raise ValueError(f"pred, gt and valid must have the same shape, got {tuple(pred.shape)}, "
                         f"{tuple(gt.shape)} and {tuple(valid.shape)}")
    if valid.dtype != torch.bool:
        raise ValueError(f"valid must be a boolean mask, got dtype {valid.dtype}")


def disparity_metrics(pred: ArrayLike, gt: ArrayLike, valid: ArrayLike) -> dict[str, float]:
    """Metrics of one image over ``valid`` pixels.

    Args:
        pred, gt: disparities of the same shape (e.g. ``[H, W]``), in pixels.
        valid: bool mask of that shape (see :func:`valid_mask`).

    Returns:
        ``{name: float}`` for :data:`METRIC_NAMES`; every value is NaN when no pixel is valid.
    """
    pred_t = _tensor(pred)
    gt_t = _tensor(gt, pred_t.device)
    valid_t = _tensor(valid, pred_t.device)
    _check_shapes(pred_t, gt_t, valid_t)
    if not bool(valid_t.any()):
        return {name: math.nan for name in METRIC_NAMES}
    # float64 so that sums over megapixel images are exact enough to compare against references.
    p = pred_t[valid_t].double()
    g = gt_t[valid_t].double()
    err = (p - g).abs()
    return {
        "epe": float(err.mean()),
        "d1": float(((err > 3) & (err > 0.05 * g.abs())).double().mean()),
        "thres1": float((err > 1).double().mean()),
        "thres2": float((err > 2).double().mean()),
        "thres3": float((err > 3).double().mean()),
    }


def valid_ratio(gt: ArrayLike, valid: ArrayLike) -> float:
    """Fraction of pixels with positive ground truth that ``valid`` keeps (the authors' skip
    criterion: ``mask.mean() / (gt > 0).mean()``).  0.0 when no pixel has positive ground truth."""
    valid_t = _tensor(valid)
    gt_t = _tensor(gt, valid_t.device)
    positive = int(((gt_t > 0) & torch.isfinite(gt_t)).sum())
    if positive == 0:
        return 0.0
    return int(valid_t.sum()) / positive


class MetricAverager:
    """Per-image metrics averaged over images, skipping nearly empty ground truth.

    ``update`` takes one image (``[H, W]``) or a batch (``[B, H, W]``); an image whose
    :func:`valid_ratio` is below ``min_valid_ratio`` is counted in ``skipped`` and left out of
    the means (as the authors do, with 0.1).
    """

    def __init__(self, min_valid_ratio: float = 0.1):
        if not 0.0 <= min_valid_ratio <= 1.0:
            raise ValueError(f"min_valid_ratio must be in [0, 1], got {min_valid_ratio}")
        self.min_valid_ratio = min_valid_ratio
        self.per_image: list[dict[str, float]] = []
        self.skipped = 0

    def update(self, pred: ArrayLike, gt: ArrayLike, valid: ArrayLike) -> list[dict[str, float] | None]:
        """Add images; returns each one's metrics, ``None`` for a skipped image."""
        pred_t = _tensor(pred)
        gt_t = _tensor(gt, pred_t.device)
        valid_t = _tensor(valid, pred_t.device)
        _check_shapes(pred_t, gt_t, valid_t)
        if pred_t.dim() == 2:
            pred_t, gt_t, valid_t = pred_t[None], gt_t[None], valid_t[None]
        elif pred_t.dim() != 3:
            raise ValueError(f"expected [H, W] or [B, H, W] inputs, got shape {tuple(pred_t.shape)}")
        results: list[dict[str, float] | None] = []
        for p, g, v in zip(pred_t, gt_t, valid_t):
            if valid_ratio(g, v) < self.min_valid_ratio:
                self.skipped += 1
                results.append(None)
                continue
            metrics = disparity_metrics(p, g, v)
            self.per_image.append(metrics)
            results.append(metrics)
        return results

    @property
    def count(self) -> int:
        """Number of images that entered the means."""
        return len(self.per_image)

    def summary(self) -> dict[str, float | int]:
        """Mean of each metric over the kept images (NaN if none), plus ``images`` and
        ``skipped`` counts."""
        out: dict[str, float | int] = {}
        for name in METRIC_NAMES:
            values = [m[name] for m in self.per_image]
            out[name] = math.fsum(values) / len(values) if values else math.nan
        out["images"] = self.count
        out["skipped"] = self.skipped
        return out


def format_metrics(m: dict) -> str:
    """One line: EPE in px, the rest in percent."""
    return (f"EPE {m['epe']:.3f} px  D1 {100 * m['d1']:.2f}%  bad-1 {100 * m['thres1']:.2f}%  "
            f"bad-2 {100 * m['thres2']:.2f}%  bad-3 {100 * m['thres3']:.2f}%")
