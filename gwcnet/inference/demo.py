"""GwcNet on the Middlebury 2014 Motorcycle pair shipped with scikit-image (``gwcnet demo``).

``skimage.data.stereo_motorcycle()`` gives the left and right views (uint8, 500x741, the
benchmark's images downsampled 4x) and the ground-truth disparity at that resolution (float32,
at most 60 px; unknown pixels are ``inf`` in recent scikit-image, NaN in its docstring: both
count as unknown); :func:`load_motorcycle` reads the same files (:mod:`gwcnet.data.skimage_data`).

Without ``--loadckpt`` the demo runs the pretrained weights that ship with gwcnet
(:func:`gwcnet.load_pretrained`), or random ones, loudly flagged, where none ship.  The default
is the authors' test setting: full resolution (padded to 752x512) and maxdisp 192; the
full-size GwcNet-gc takes 12-35 s for it on a 2-core CPU (2 GB of memory).  ``--scale`` runs
the network on a downscaled pair (area averaging) for speed; its disparity map is then
upsampled back (bilinear, values divided by the scale), so that the scores are always taken at
the ground truth's resolution: EPE and Middlebury's bad-2.0 over every pixel with finite ground
truth, beside those of OpenCV's SGBM on the same pair where OpenCV is installed
(:mod:`gwcnet.inference.baselines`).  ``--maxdisp`` is the range at the *network's* resolution.

The demo also shows the pair in 3D (:func:`cloud_picture`): the pixels the network is surest of
(lowest entropy), through the pair's calibration (:data:`MOTORCYCLE_CALIBRATION`: the one
scikit-image documents for its quarter-size images, the Middlebury 2014 Motorcycle calib.txt
divided by 4), as a point cloud seen from the upper left.
"""

from __future__ import annotations

import time

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from ..data.calib import Calibration
from ..data.skimage_data import load_motorcycle
from . import baselines
from .confidence import entropy_mask
from .depth import colors_of, depth_from_disparity, points_from_depth
from .pointcloud import render_point_cloud
from .predict import predict
from .predictor import StereoPredictor

__all__ = ["load_motorcycle", "predict_motorcycle", "predict_motorcycle_confidence",
           "comparison", "scaled_width", "resize", "MOTORCYCLE_CALIBRATION", "CLOUD_KEEP",
           "cloud_picture"]

# skimage.data.stereo_motorcycle's docstring: "The calibration data in the following ... are
# valid for the down-sampled images": focal length, principal point, its x difference between
# the views (doffs) and the baseline.  (Middlebury 2014 Motorcycle: f 3979.911, cx 1244.772,
# cy 1019.507, doffs 124.343 at 2964x2000, baseline 193.001 mm.)
MOTORCYCLE_CALIBRATION = Calibration(
    focal=994.978, baseline=193.001, cx=311.193, cy=254.877, doffs=31.086, unit="mm",
    width=741, height=500, source="scikit-image's stereo_motorcycle (Middlebury 2014 / 4)")
# The share of the pixels, those of lowest entropy, that the demo's point cloud shows.
CLOUD_KEEP = 0.8


def scaled_width(width: int, scale: float) -> int:
    """A length of ``width`` pixels at ``scale``, at least 1."""
    return max(1, round(width * scale))


def resize(image: np.ndarray, scale: float) -> np.ndarray:
    """Area-average downscale of a uint8 ``[H, W, 3]`` image by ``scale`` <= 1."""
    if scale == 1.0:
        return image
    h, w = image.shape[:2]
    size = (scaled_width(w, scale), scaled_width(h, scale))
    return np.asarray(Image.fromarray(image).resize(size, Image.BOX))


def _upsample(values: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear ``[h, w]`` -> ``[H, W]``."""
    t = torch.from_numpy(np.ascontiguousarray(values))[None, None]
    return F.interpolate(t, size=size, mode="bilinear", align_corners=False)[0, 0].numpy()


def _upsample_disparity(disp: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """``[h, w]`` disparity at ``scale`` -> ``[H, W]`` at full resolution, in full-res pixels."""
    if scale == 1.0:
        return disp
    return _upsample(disp, size) / scale


def _upsample_entropy(entropy: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """``[h, w]`` entropy at ``scale`` -> ``[H, W]`` (entropy has no unit of length)."""
    return entropy if scale == 1.0 else _upsample(entropy, size)


def _scaled_pair(scale: float, pair: tuple[np.ndarray, np.ndarray] | None
                 ) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"--scale must be in (0, 1], got {scale}")
    left, right = pair if pair is not None else load_motorcycle()[:2]
    return resize(left, scale), resize(right, scale), left.shape[:2]


def predict_motorcycle(model: torch.nn.Module, scale: float = 1.0, amp: str | None = None,
                       pair: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[np.ndarray, float]:
    """The network's disparity of the Motorcycle pair at full size, and the seconds inference
    took (synchronised, on the model's device).

    The network sees the pair downscaled by ``scale`` in (0, 1]; its output is brought back to
    500x741 full-size pixels.  ``pair``: the (left, right) images, if already loaded.
    """
    small_left, small_right, size = _scaled_pair(scale, pair)
    start = time.perf_counter()
    disp = predict(model, small_left, small_right, amp=amp)
    elapsed = time.perf_counter() - start  # predict returns numpy: the device is done
    return _upsample_disparity(disp, size, scale), elapsed


def predict_motorcycle_confidence(model: torch.nn.Module, scale: float = 1.0,
                                  amp: str | None = None,
                                  pair: tuple[np.ndarray, np.ndarray] | None = None
                                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`predict_motorcycle` with each pixel's entropy (from the same pass; the model must
    have ``disparity_and_entropy``): ``(disparity, entropy, seconds)`` at 500x741."""
    small_left, small_right, size = _scaled_pair(scale, pair)
    predictor = StereoPredictor(model, device=next(model.parameters()).device, amp=amp,
                                confidence=True)
    start = time.perf_counter()
    result = predictor(small_left, small_right)
    elapsed = time.perf_counter() - start
    return (_upsample_disparity(result.disparity, size, scale),
            _upsample_entropy(result.entropy, size, scale), elapsed)


def cloud_picture(disp: np.ndarray, entropy: np.ndarray, left: np.ndarray,
                  keep: float = CLOUD_KEEP) -> tuple[np.ndarray, int]:
    """A picture (uint8, the left image's size) of the point cloud of the share ``keep`` of
    the pixels of lowest entropy, through :data:`MOTORCYCLE_CALIBRATION`; and its number of
    points."""
    calib = MOTORCYCLE_CALIBRATION
    depth, valid = depth_from_disparity(disp, calib, entropy_mask(entropy, keep=keep))
    points = points_from_depth(depth, calib, valid)
    return render_point_cloud(points, colors_of(left, valid), left.shape[:2]), len(points)


def comparison(disp: np.ndarray, gt: np.ndarray, left: np.ndarray, right: np.ndarray,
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
