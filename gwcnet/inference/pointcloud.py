"""Coloured point clouds: binary PLY files (:func:`write_ply`, with the ``plyfile`` package)
and a picture of a cloud from another viewpoint (:func:`render_point_cloud`), so that a
reconstruction can be looked at without a 3D viewer.

The renderer is a software splatter in numpy: the points turn about a pivot in front of the
camera (the median point) by ``yaw`` (about the vertical axis; positive looks from the right)
and ``pitch`` (about the horizontal axis; positive looks from above), are projected through a
pinhole camera that frames them (the 1st to 99th percentile of the projected points fill the
picture), and each is drawn as a square of ``splat`` pixels; the nearest point wins each
pixel (a z-buffer: sort by depth, keep the first per pixel).  At yaw = pitch = 0 the picture
is the left image seen through its own points.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional, Sequence, Tuple

import numpy as np
from plyfile import PlyData, PlyElement

from ..data.io import PathLike, write_image
from ..files import atomic_write

__all__ = ["write_ply", "render_point_cloud", "write_cloud_image", "DEFAULT_VIEW"]

# (yaw, pitch) in degrees of the default picture: from the left and above, so that the depth
# steps show as the sides of objects.
DEFAULT_VIEW = (-30.0, 20.0)
_BACKGROUND = (255, 255, 255)


def write_ply(path: PathLike, points: np.ndarray, colors: Optional[np.ndarray] = None,
              comments: Sequence[str] = ()) -> Path:
    """Write ``points`` float32 ``[N, 3]`` (x, y, z) and ``colors`` uint8 ``[N, 3]`` (red,
    green, blue) as a binary little-endian PLY file with one ``vertex`` element, atomically.

    Raises:
        ValueError: bad shapes, or a non-finite coordinate (a point at infinity would ruin
            every viewer's bounding box: mask such pixels before).
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"write_ply({os.fspath(path)!r}): points must be [N, 3], got "
                         f"{pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"write_ply({os.fspath(path)!r}): points must be finite")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        cols = np.asarray(colors)
        if cols.shape != pts.shape or cols.dtype != np.uint8:
            raise ValueError(f"write_ply({os.fspath(path)!r}): colors must be uint8 "
                             f"{pts.shape}, got {cols.dtype} {cols.shape}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertex = np.empty(len(pts), dtype=fields)
    vertex["x"], vertex["y"], vertex["z"] = pts.T
    if colors is not None:
        vertex["red"], vertex["green"], vertex["blue"] = cols.T
    data = PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<",
                   comments=list(comments))
    return atomic_write(path, data.write)


def _rotation(yaw: float, pitch: float) -> np.ndarray:
    """The rotation that shows the scene from ``yaw`` degrees to the side and ``pitch``
    degrees above (x right, y down, z forward)."""
    a, b = math.radians(yaw), math.radians(pitch)
    turn = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    tilt = np.array([[1, 0, 0], [0, math.cos(b), math.sin(b)], [0, -math.sin(b), math.cos(b)]])
    return tilt @ turn


def render_point_cloud(points: np.ndarray, colors: np.ndarray, size: Tuple[int, int],
                       yaw: float = DEFAULT_VIEW[0], pitch: float = DEFAULT_VIEW[1],
                       splat: Optional[int] = None) -> np.ndarray:
    """A picture of a coloured point cloud from a viewpoint turned about its median point.

    Args:
        points: float ``[N, 3]`` in a camera frame (x right, y down, z forward).
        colors: uint8 ``[N, 3]``.
        size: ``(height, width)`` of the picture.
        yaw, pitch: the viewpoint, in degrees (see the module docstring).
        splat: side of each point's square in pixels; default from the density, so that the
            points cover the picture's share they span.

    Returns:
        uint8 ``[height, width, 3]``, white where no point falls.
    """
    h, w = size
    image = np.empty((h, w, 3), np.uint8)
    image[:] = _BACKGROUND
    pts = np.asarray(points, dtype=np.float64)
    keep = np.isfinite(pts).all(axis=1)
    pts, cols = pts[keep], np.asarray(colors)[keep]
    if len(pts) == 0:
        return image
    pivot = np.median(pts, axis=0)
    # Turned about the pivot, and seen from where the camera was (at the pivot's distance).
    view = (pts - pivot) @ _rotation(yaw, pitch).T + [0.0, 0.0, np.linalg.norm(pivot)]
    near = view[:, 2] > 1e-6 * max(float(np.abs(view[:, 2]).max()), 1e-12)
    view, cols = view[near], cols[near]
    if len(view) == 0:
        return image
    u, v = view[:, 0] / view[:, 2], view[:, 1] / view[:, 2]
    lo_u, hi_u = np.percentile(u, [1, 99])
    lo_v, hi_v = np.percentile(v, [1, 99])
    margin = 0.05
    scale = (1 - 2 * margin) * min(w / max(hi_u - lo_u, 1e-12), h / max(hi_v - lo_v, 1e-12))
    px = (u - (lo_u + hi_u) / 2) * scale + w / 2
    py = (v - (lo_v + hi_v) / 2) * scale + h / 2
    if splat is None:
        covered = (hi_u - lo_u) * (hi_v - lo_v) * scale ** 2
        splat = int(np.clip(math.ceil(1.5 * math.sqrt(covered / len(view))), 1, 8))
    # Nearest first; np.unique keeps the first entry of each pixel (a stable sort).
    order = np.argsort(view[:, 2], kind="stable")
    px, py, cols = px[order], py[order], cols[order]
    offsets = np.arange(splat) - (splat - 1) / 2
    xs = np.rint(px[:, None, None] + offsets[None, None, :]).astype(np.int64)
    ys = np.rint(py[:, None, None] + offsets[None, :, None]).astype(np.int64)
    xs, ys = np.broadcast_arrays(xs, ys)
    xs, ys = xs.reshape(len(px), -1), ys.reshape(len(px), -1)
    inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    flat = (ys * w + xs)[inside]
    owner = np.broadcast_to(np.arange(len(px))[:, None], inside.shape)[inside]
    first = np.unique(flat, return_index=True)[1]
    image.reshape(-1, 3)[flat[first]] = cols[owner[first]]
    return image


def write_cloud_image(path: PathLike, points: np.ndarray, colors: np.ndarray,
                      size: Tuple[int, int], yaw: float = DEFAULT_VIEW[0],
                      pitch: float = DEFAULT_VIEW[1]) -> None:
    """Save :func:`render_point_cloud` as PNG."""
    write_image(path, render_point_cloud(points, colors, size, yaw, pitch))
