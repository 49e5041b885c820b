"""From disparity to metric depth and 3D points, and the depth files ``gwcnet predict --depth``
writes.

With a :class:`~gwcnet.data.calib.Calibration` (focal ``f`` and principal point ``(cx, cy)``
in pixels, ``baseline`` in its unit, ``doffs``), the left-image pixel ``(u, v)`` of disparity
``d`` lies at depth ``Z = baseline * f / (d + doffs)`` and at ``X = (u - cx) Z / f``,
``Y = (v - cy) Z / f``: the left camera's frame, x right, y down, z forward, in the baseline's
unit.

A pixel is valid where ``d`` is finite, ``d + doffs > 0`` (zero disparity is infinitely far
where ``doffs = 0``), the depth is at most ``max_depth`` (if given) and the optional mask (a
confidence mask) keeps it.  Invalid pixels are NaN in the depth map, 0 in the 16-bit PNG (as
KITTI marks unknown pixels) and never become points.

The functions take and return numpy arrays or torch tensors alike (any device), the output
of the input's kind.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import torch
from PIL import Image

from ..data.calib import Calibration
from ..data.io import write_image, write_pfm
from .arrays import Array, as_tensor, like
from .visualize import disparity_image

__all__ = ["depth_from_disparity", "points_from_depth", "colors_of", "depth_png_values",
           "DEPTH_PNG_MAX_MM", "write_depth"]

# The largest depth the 16-bit millimetre PNG holds (65.535 m); deeper pixels are written as 0.
DEPTH_PNG_MAX_MM = 65535


def depth_from_disparity(disparity: Array, calib: Calibration, mask: Optional[Array] = None,
                         max_depth: Optional[float] = None) -> Tuple[Array, Array]:
    """Metric depth of a left-view disparity map.

    Args:
        disparity: ``[H, W]`` (or ``[B, H, W]``) disparity in pixels of the left image.
        calib: the pair's calibration.
        mask: bool, the shape of ``disparity``: pixels to keep (e.g. a confidence mask); None
            keeps all.
        max_depth: depths beyond it (in ``calib.unit``) are invalid; None: no limit.

    Returns:
        ``(depth, valid)``: float32 depth in ``calib.unit``, NaN where not valid, and the bool
        validity map (see the module docstring), both the shape of ``disparity``.
    """
    d = as_tensor(disparity)
    shifted = d.float() + calib.doffs
    valid = torch.isfinite(shifted) & (shifted > 0)
    depth = (calib.baseline * calib.focal) / torch.where(valid, shifted, 1.0)
    # A disparity a hair above -doffs gives a finite but huge (or, in float32, infinite) depth.
    valid &= torch.isfinite(depth)
    if max_depth is not None:
        valid &= depth <= max_depth
    if mask is not None:
        m = as_tensor(mask).to(device=d.device, dtype=torch.bool)
        if m.shape != d.shape:
            raise ValueError(f"mask has shape {tuple(m.shape)}, expected the disparity's "
                             f"{tuple(d.shape)}")
        valid &= m
    depth = torch.where(valid, depth, float("nan"))
    return like(depth, disparity), like(valid, disparity)


def points_from_depth(depth: Array, calib: Calibration, valid: Optional[Array] = None) -> Array:
    """The 3D points of the valid pixels of an ``[H, W]`` depth map, row by row.

    Args:
        depth: ``[H, W]`` depth in ``calib.unit`` (NaN where invalid).
        calib: its calibration (``cx``, ``cy`` default to the image centre).
        valid: bool ``[H, W]``; None: the finite depths.

    Returns:
        float32 ``[N, 3]`` ``(X, Y, Z)`` in the left camera's frame (x right, y down, z
        forward), one per valid pixel in row-major order (``np.flatnonzero(valid)``), never a
        non-finite value.
    """
    z = as_tensor(depth).float()
    if z.dim() != 2:
        raise ValueError(f"depth must be [H, W], got shape {tuple(z.shape)}")
    keep = torch.isfinite(z) if valid is None else as_tensor(valid).to(z.device, torch.bool)
    keep = keep & torch.isfinite(z)
    h, w = z.shape
    cx, cy = calib.principal_point(h, w)
    v, u = torch.nonzero(keep, as_tuple=True)
    zs = z[v, u]
    xs = (u.float() - cx) * zs / calib.focal
    ys = (v.float() - cy) * zs / calib.focal
    return like(torch.stack((xs, ys, zs), dim=1), depth)


def colors_of(image: Array, valid: Array) -> Array:
    """The colours of the valid pixels, in the order of :func:`points_from_depth`.

    ``image``: uint8 ``[H, W, 3]`` (numpy) or ``[3, H, W]`` (tensor); ``valid``: bool
    ``[H, W]``.  Returns uint8 ``[N, 3]``.
    """
    if isinstance(image, np.ndarray):
        return np.asarray(image)[np.asarray(valid, dtype=bool)]
    keep = as_tensor(valid).to(image.device, torch.bool)
    return image.permute(1, 2, 0)[keep]


def depth_png_values(depth: np.ndarray, calib: Calibration) -> np.ndarray:
    """``[H, W]`` depth (in ``calib.unit``, NaN invalid) as uint16 millimetres, rounded: 0 where
    invalid or beyond :data:`DEPTH_PNG_MAX_MM` (65.535 m; the PFM holds any depth), at least
    1 where valid."""
    mm = np.round(np.asarray(depth, dtype=np.float64) * calib.mm_per_unit)
    ok = np.isfinite(mm) & (mm <= DEPTH_PNG_MAX_MM)
    return np.where(ok, np.clip(np.where(ok, mm, 0.0), 1, DEPTH_PNG_MAX_MM), 0).astype(np.uint16)


def _depth_range(depth: np.ndarray, valid: np.ndarray,
                 max_depth: Optional[float]) -> Tuple[float, float]:
    """Colour range of a depth picture: the 2nd to the 98th percentile of the valid depths (a
    few stray far points would otherwise take the whole scale), or up to ``max_depth``."""
    if not valid.any():
        return 0.0, 1.0
    lo, hi = np.percentile(depth[valid], [2.0, 98.0])
    return float(lo), float(max_depth) if max_depth is not None else float(hi)


def write_depth(out_dir: Path, stem: str, depth: np.ndarray, valid: np.ndarray,
                calib: Calibration, max_depth: Optional[float] = None) -> List[Path]:
    """Write ``{stem}_depth.pfm`` (float32, ``calib.unit``, NaN invalid), ``{stem}_depth.png``
    (16-bit millimetres, 0 invalid: :func:`depth_png_values`) and ``{stem}_depth_color.png``
    (colour picture with a bar) into ``out_dir``; returns the paths."""
    paths = [out_dir / f"{stem}_depth.pfm", out_dir / f"{stem}_depth.png",
             out_dir / f"{stem}_depth_color.png"]
    write_pfm(paths[0], depth)
    Image.fromarray(depth_png_values(depth, calib)).save(paths[1], format="PNG")
    lo, hi = _depth_range(depth, valid, max_depth)
    write_image(paths[2], disparity_image(np.where(valid, depth, 0.0), valid, vmin=lo, vmax=hi,
                                          label=f"depth [{calib.unit}]"))
    return paths
