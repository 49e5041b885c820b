"""A classical reference beside the network: OpenCV's semi-global block matching, and the scores
the demo reports for both.

:func:`sgbm` runs ``cv2.StereoSGBM`` with :data:`SGBM_SETTINGS` (Hirschmüller's full 8-path
variant, ``MODE_HH``) on the grey images and fills the pixels it leaves invalid (occlusions,
failed uniqueness or left-right checks, speckles) from the nearest valid pixel on their left,
the usual background fill; pixels with no valid one on their left become 0.  OpenCV is an
optional dependency: ``pip install 'gwcnet[sgbm]'`` (opencv-python-headless).

:func:`scores` computes the end-point error and Middlebury's bad-2.0 over the pixels with
finite ground truth (unknown pixels are ``inf`` or NaN), for the network and the baseline alike.
On the Motorcycle pair that ships with scikit-image (full size, 741x500), :func:`sgbm` scores
EPE 3.51 px and bad-2.0 16.1% (:data:`MOTORCYCLE_SGBM`).
"""

from __future__ import annotations

from typing import Dict

import numpy as np

from .metrics import disparity_metrics

__all__ = ["SGBM_SETTINGS", "MOTORCYCLE_SGBM", "opencv_available", "sgbm", "fill_from_left",
           "scores"]

# Disparities are searched in [0, 64): the Motorcycle pair's reach 60 px.  P1 and P2 are the
# usual 8 * and 32 * channels * blockSize^2 (one grey channel).
SGBM_SETTINGS = {
    "minDisparity": 0,
    "numDisparities": 64,
    "blockSize": 5,
    "P1": 8 * 25,
    "P2": 32 * 25,
    "disp12MaxDiff": 1,
    "uniquenessRatio": 10,
    "speckleWindowSize": 100,
    "speckleRange": 2,
}
# What :func:`sgbm` with these settings scores on skimage.data.stereo_motorcycle() at full size
# (OpenCV 4.x and 5.x), over its pixels with finite ground truth.
MOTORCYCLE_SGBM = {"epe": 3.51, "bad2": 0.161}


def opencv_available() -> bool:
    """Whether ``cv2`` can be imported (the ``sgbm`` extra)."""
    try:
        import cv2  # noqa: F401
    except ImportError:
        return False
    return True


def _require_cv2():
    try:
        import cv2
    except ImportError as exc:
        raise ImportError("the SGBM baseline needs OpenCV: pip install 'gwcnet[sgbm]' (or "
                          "opencv-python-headless)") from exc
    return cv2


def fill_from_left(disparity: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Replace each invalid pixel by the nearest valid pixel to its left on the same row (0
    where there is none).

    disparity: ``[H, W]``; invalid: bool ``[H, W]`` -> a new float32 ``[H, W]``.
    """
    disparity = np.asarray(disparity, dtype=np.float32)
    if disparity.ndim != 2 or invalid.shape != disparity.shape:
        raise ValueError(f"disparity must be [H, W] and invalid the same shape, got "
                         f"{disparity.shape} and {invalid.shape}")
    h, w = disparity.shape
    # Index of the last valid pixel at or before each column (-1: none yet).
    last = np.where(invalid, -1, np.arange(w)[None, :])
    np.maximum.accumulate(last, axis=1, out=last)
    filled = np.take_along_axis(disparity, np.maximum(last, 0), axis=1)
    return np.where(last < 0, np.float32(0.0), filled).astype(np.float32)


def sgbm(left: np.ndarray, right: np.ndarray, **overrides) -> np.ndarray:
    """OpenCV SGBM disparity of a rectified pair, invalid pixels filled (see the module
    docstring).

    Args:
        left, right: uint8 ``[H, W, 3]`` RGB (or ``[H, W]`` grey) of the same shape.
        overrides: ``cv2.StereoSGBM_create`` arguments replacing :data:`SGBM_SETTINGS`.

    Returns:
        float32 ``[H, W]`` disparity of the left view, in pixels.

    Raises:
        ImportError: OpenCV is not installed.
        ValueError: the images are not uint8 of one shape.
    """
    cv2 = _require_cv2()
    left, right = np.asarray(left), np.asarray(right)
    if left.shape != right.shape or left.dtype != np.uint8 or right.dtype != np.uint8:
        raise ValueError(f"left and right must be uint8 images of one shape, got {left.shape} "
                         f"{left.dtype} and {right.shape} {right.dtype}")
    if left.ndim == 3:
        left = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
        right = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    settings = {**SGBM_SETTINGS, **overrides}
    matcher = cv2.StereoSGBM_create(**settings, mode=cv2.STEREO_SGBM_MODE_HH)
    raw = matcher.compute(left, right)  # int16, 4 fractional bits
    invalid = raw < settings["minDisparity"] * 16
    return fill_from_left(raw.astype(np.float32) / 16.0, invalid)


def scores(pred: np.ndarray, gt: np.ndarray) -> Dict[str, float]:
    """EPE (px) and bad-1/2/3 (fractions, bad-2 is Middlebury's bad-2.0) of ``pred`` over the
    pixels where ``gt`` is finite, plus their count.

    pred, gt: ``[H, W]`` -> ``{"epe", "bad1", "bad2", "bad3", "d1", "pixels"}``.
    """
    valid = np.isfinite(gt)
    m = disparity_metrics(np.asarray(pred, np.float32), np.where(valid, gt, 0.0).astype(
        np.float32), valid)
    return {"epe": m["epe"], "bad1": m["thres1"], "bad2": m["thres2"], "bad3": m["thres3"],
            "d1": m["d1"], "pixels": int(valid.sum())}
