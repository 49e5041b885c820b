"""How sure the network is of each pixel, and masks that keep the sure ones.

* The entropy of the final head's softmax over the disparity planes
  (:meth:`gwcnet.GwcNet.disparity_and_entropy`): 0 where all the probability sits on one
  plane, ``log(maxdisp)`` where it is spread evenly.  :func:`entropy_mask` keeps the pixels
  below a threshold (``max_entropy``) or the share ``keep`` of the pixels with the lowest
  entropy.
* The left-right check (:func:`left_right_consistency`): the right view's disparity, from the
  network run on the mirrored pair (the right image flipped as the left, the left flipped as
  the right, the output flipped back), must agree with the left one where the left disparity
  sends each pixel: ``|d_L(x) - d_R(x - d_L(x))| <= threshold``.  Occluded pixels and
  mismatches fail it.
* :func:`keep_ratio_curve`: the error over the pixels kept, as the share kept shrinks in the
  order of a confidence score (the curve of ``bench/confidence_motorcycle.py``).

The mask functions take numpy arrays or torch tensors (any device) and return the input's
kind.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from .arrays import Array, as_tensor, like

__all__ = ["entropy_threshold", "entropy_mask", "left_right_consistency", "keep_ratio_curve",
           "DEFAULT_LR_THRESHOLD"]

# Pixels whose left and right disparities differ by more than this fail the left-right check.
DEFAULT_LR_THRESHOLD = 1.0


def entropy_threshold(entropy: Array, keep: float) -> float:
    """The entropy below or at which the share ``keep`` in (0, 1] of the finite pixels of
    ``entropy`` (any shape) lies: the ``keep`` quantile (the largest entropy for 1)."""
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    e = as_tensor(entropy).flatten().double()
    e = e[torch.isfinite(e)]
    if e.numel() == 0:
        return float("nan")
    k = max(1, int(round(keep * e.numel())))
    return float(torch.kthvalue(e.cpu(), k).values)


def entropy_mask(entropy: Array, max_entropy: Optional[float] = None,
                 keep: Optional[float] = None) -> Array:
    """Bool mask of the pixels of ``entropy`` (any shape) at most ``max_entropy``, or of the
    share ``keep`` of them with the lowest entropy (ties at the threshold are kept); neither:
    every finite pixel.  Non-finite entropies are never kept."""
    if max_entropy is not None and keep is not None:
        raise ValueError("give max_entropy or keep, not both")
    e = as_tensor(entropy)
    mask = torch.isfinite(e)
    limit = entropy_threshold(e, keep) if keep is not None else max_entropy
    if limit is not None:
        mask &= e <= limit
    return like(mask, entropy)


def left_right_consistency(disp_left: Array, disp_right: Array,
                           threshold: float = DEFAULT_LR_THRESHOLD) -> Array:
    """The left-right check: ``|d_L(x) - d_R(x - d_L(x))| <= threshold``.

    Args:
        disp_left: ``[..., H, W]`` disparity of the left view (pixels).
        disp_right: the right view's, same shape: for right pixel ``x``, its match lies at
            ``x + d_R(x)`` in the left view.
        threshold: the largest disagreement kept, in pixels.

    Returns:
        bool ``[..., H, W]``: True where the check passes; False where it fails, where the
        match falls outside the right image, or where either disparity is not finite.  The
        right disparity is read between pixels by linear interpolation.
    """
    dl, dr = as_tensor(disp_left), as_tensor(disp_right)
    if dl.shape != dr.shape:
        raise ValueError(f"disp_left and disp_right must have one shape, got "
                         f"{tuple(dl.shape)} and {tuple(dr.shape)}")
    dl, dr = dl.float(), dr.to(dl.device).float()
    w = dl.shape[-1]
    x = torch.arange(w, device=dl.device, dtype=torch.float32)
    xr = x - dl
    inside = torch.isfinite(xr) & (xr >= 0) & (xr <= w - 1)
    xr = torch.where(inside, xr, 0.0)
    x0 = xr.floor().long().clamp(0, w - 1)
    x1 = (x0 + 1).clamp(max=w - 1)
    frac = xr - x0.float()
    dr_at = (1 - frac) * dr.gather(-1, x0) + frac * dr.gather(-1, x1)
    ok = inside & torch.isfinite(dr_at) & ((dl - dr_at).abs() <= threshold)
    return like(ok, disp_left)


def keep_ratio_curve(error: np.ndarray, score: np.ndarray, ratios: Sequence[float],
                     rejected: Optional[np.ndarray] = None) -> List[Dict[str, float]]:
    """The error over the pixels kept when only the most confident share is kept.

    Args:
        error: ``[N]`` absolute disparity error of the pixels with ground truth.
        score: ``[N]`` confidence score, lower = surer (the entropy; the error itself gives
            the oracle curve).
        ratios: shares in (0, 1] to report.
        rejected: optional bool ``[N]``: pixels ranked after every other one whatever their
            score (those failing the left-right check).

    Returns:
        one ``{"keep", "pixels", "epe", "bad2", "threshold"}`` per ratio: the share, the
        number of pixels kept (the ``round(keep * N)`` surest, at least 1), their mean error,
        their share with error > 2 px, and the score of the last one kept.
    """
    error = np.asarray(error, dtype=np.float64).ravel()
    score = np.asarray(score, dtype=np.float64).ravel()
    if error.shape != score.shape or error.size == 0:
        raise ValueError(f"error and score must be two non-empty arrays of one length, got "
                         f"{error.shape} and {score.shape}")
    keys = (score,) if rejected is None else (score, np.asarray(rejected, bool).ravel())
    order = np.lexsort(keys)  # the last key sorts first
    counts = np.arange(1, error.size + 1)
    epe = np.cumsum(error[order]) / counts
    bad2 = np.cumsum(error[order] > 2.0) / counts
    rows = []
    for ratio in ratios:
        if not 0.0 < ratio <= 1.0:
            raise ValueError(f"ratios must be in (0, 1], got {ratio}")
        k = max(1, int(round(ratio * error.size)))
        rows.append({"keep": float(ratio), "pixels": k, "epe": float(epe[k - 1]),
                     "bad2": float(bad2[k - 1]), "threshold": float(score[order[k - 1]])})
    return rows
