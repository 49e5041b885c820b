"""The stereo calibration that turns disparity into metric depth: :class:`Calibration` and
:func:`read_calibration`, which reads the two common files, told apart by their content.

* Middlebury 2014 / MiddEval3 ``calib.txt`` (``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``cam1=...``,
  ``doffs=``, ``baseline=`` in mm, ``width=``, ``height=``, ``ndisp=``, ...; read by
  :func:`gwcnet.data.io.read_middlebury_calib`): focal length and principal point from
  ``cam0``, ``doffs = cx1 - cx0``, depth in mm.
* KITTI ``calib_cam_to_cam.txt`` (raw data and the stereo 2012/2015 calibration files: lines
  ``key: numbers``, ``P_rect_02:`` / ``P_rect_03:`` the 3x4 projection matrices of the
  rectified left and right colour cameras, ``S_rect_02:`` their size), or the object /
  odometry files' ``P2:`` / ``P3:``.  ``P_rect_0i = K [I | t_i]`` with ``P[0, 3] = f * t_x``
  and ``t`` in metres (KITTI devkit), so the baseline is ``(P_rect_02[0, 3] - P_rect_03[0, 3])
  / f`` (0.54 m on the car), ``doffs = P_rect_03[0, 2] - P_rect_02[0, 2]`` (0: both share one
  K), depth in metres.

Depth of a left-image pixel of disparity ``d``: ``Z = baseline * focal / (d + doffs)``, in the
baseline's unit (:attr:`Calibration.unit`); the 3D point is ``X = (u - cx) Z / focal``,
``Y = (v - cy) Z / focal`` in the left camera's frame (x right, y down, z forward), see
:mod:`gwcnet.inference.depth`.

A malformed, incomplete or inconsistent file raises :class:`~gwcnet.data.io.CalibFileError`
(a ``ValueError``) naming the file and the field.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np

from .io import CalibFileError, PathLike, read_middlebury_calib

__all__ = ["UNITS", "Calibration", "read_calibration", "read_kitti_calib",
           "read_middlebury_calibration"]

# Units a baseline (and so a depth) may be given in, as millimetres per unit.
UNITS = {"m": 1000.0, "cm": 10.0, "mm": 1.0}

# Focal lengths and principal points that differ by less than this (pixels, relative) are
# one value written twice: the files round to 3-7 significant digits.
_TOLERANCE = 1e-4


@dataclass(frozen=True)
class Calibration:
    """A rectified stereo pair's geometry, in pixels of the left image.

    Attributes:
        focal: focal length in pixels (the same for x and y, and for both views).
        baseline: distance between the two camera centres, > 0, in ``unit``; depths come
            out in that unit.
        cx, cy: principal point of the left view in pixels; None: the image centre
            ``((W - 1) / 2, (H - 1) / 2)``.
        doffs: ``cx_right - cx_left`` in pixels (Middlebury's disparity offset; 0 where both
            views share one principal point, as in KITTI).
        unit: "m", "cm" or "mm" (:data:`UNITS`).
        width, height: the image size the calibration is for, where the file says; None
            otherwise.
        source: where it came from (a file, "command line"), for messages.
    """

    focal: float
    baseline: float
    cx: Optional[float] = None
    cy: Optional[float] = None
    doffs: float = 0.0
    unit: str = "m"
    width: Optional[int] = None
    height: Optional[int] = None
    source: str = ""

    def __post_init__(self) -> None:
        where = f"{self.source}: " if self.source else ""
        if not (math.isfinite(self.focal) and self.focal > 0):
            raise ValueError(f"{where}the focal length must be a positive number of pixels, "
                             f"got {self.focal}")
        if not (math.isfinite(self.baseline) and self.baseline > 0):
            raise ValueError(f"{where}the baseline must be a positive length (the right camera "
                             f"to the right of the left one), got {self.baseline}")
        for name in ("cx", "cy", "doffs"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{where}{name} must be a finite number of pixels, got {value}")
        if self.unit not in UNITS:
            raise ValueError(f"{where}unit must be one of {', '.join(UNITS)}, got "
                             f"{self.unit!r}")

    @property
    def mm_per_unit(self) -> float:
        """Millimetres per unit of the baseline (1000 for metres)."""
        return UNITS[self.unit]

    def principal_point(self, height: int, width: int) -> Tuple[float, float]:
        """``(cx, cy)``: the calibration's, or the centre of a ``height`` x ``width`` image."""
        cx = (width - 1) / 2.0 if self.cx is None else self.cx
        cy = (height - 1) / 2.0 if self.cy is None else self.cy
        return cx, cy

    def depth_of(self, disparity: float) -> float:
        """The depth ``baseline * focal / (disparity + doffs)`` of one disparity (pixels)."""
        return self.baseline * self.focal / (disparity + self.doffs)

    def check_size(self, height: int, width: int, what: str) -> None:
        """Refuse an image of another size than the calibration's (where it has one).

        Raises:
            ValueError: naming ``what`` (the image) and both sizes.
        """
        if self.width is None or self.height is None:
            return
        if (self.width, self.height) != (width, height):
            raise ValueError(f"{self.source or 'the calibration'} is for {self.width}x"
                             f"{self.height} images but {what} is {width}x{height}: a "
                             f"calibration holds for one resolution (rescale focal, cx, cy "
                             f"and doffs with the image)")

    def to_dict(self) -> Dict[str, object]:
        """The fields as a JSON-ready dict."""
        return asdict(self)


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= _TOLERANCE * max(1.0, abs(a), abs(b))


def read_middlebury_calibration(path: PathLike) -> Calibration:
    """A Middlebury ``calib.txt`` as a :class:`Calibration` (depth in mm).

    Raises:
        CalibFileError: a field is missing or malformed, the matrices are not
            ``[f 0 cx; 0 f cy; 0 0 1]``, the two views disagree on ``f`` or ``cy`` (not
            rectified), or ``doffs`` is not ``cx1 - cx0``.
    """
    calib = read_middlebury_calib(path)
    for name, k in (("cam0", calib.cam0), ("cam1", calib.cam1)):
        if not (_close(k[0, 0], k[1, 1]) and k[0, 1] == k[1, 0] == 0
                and list(k[2]) == [0.0, 0.0, 1.0]):
            raise CalibFileError(path, f"{name} must be [f 0 cx; 0 f cy; 0 0 1] (a rectified "
                                       f"view), got {k.tolist()}")
    if not _close(calib.cam0[0, 0], calib.cam1[0, 0]):
        raise CalibFileError(path, f"cam0 and cam1 have different focal lengths "
                                   f"({calib.cam0[0, 0]:g} and {calib.cam1[0, 0]:g} px): not a "
                                   f"rectified pair")
    if not _close(calib.cam0[1, 2], calib.cam1[1, 2]):
        raise CalibFileError(path, f"cam0 and cam1 have different cy ({calib.cam0[1, 2]:g} and "
                                   f"{calib.cam1[1, 2]:g} px): not a rectified pair")
    expected = calib.cam1[0, 2] - calib.cam0[0, 2]
    # The files print doffs to 3 decimals, as the matrices.
    if abs(calib.doffs - expected) > 2e-3 + _TOLERANCE * abs(expected):
        raise CalibFileError(path, f"doffs={calib.doffs:g} but cam1's cx - cam0's cx is "
                                   f"{expected:g}: the fields disagree")
    if not calib.cam0[0, 0] > 0:
        raise CalibFileError(path, f"cam0 has focal length {calib.cam0[0, 0]:g}; expected > 0 px")
    if not (math.isfinite(calib.baseline) and calib.baseline > 0):
        raise CalibFileError(path, f"baseline={calib.baseline:g}; expected a positive length "
                                   f"in mm")
    return Calibration(focal=float(calib.cam0[0, 0]), baseline=calib.baseline,
                       cx=float(calib.cam0[0, 2]), cy=float(calib.cam0[1, 2]),
                       doffs=calib.doffs, unit="mm", width=calib.width, height=calib.height,
                       source=os.fspath(path))


_KITTI_LINE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:(.*)$")
# (left, right, size) keys of the calib_cam_to_cam.txt files and of the object / odometry ones.
_KITTI_KEYS = (("P_rect_02", "P_rect_03", "S_rect_02"), ("P2", "P3", None))


def _kitti_fields(text: str, path: PathLike) -> Dict[str, str]:
    fields: Dict[str, str] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        match = _KITTI_LINE.match(line)
        if match is None:
            raise CalibFileError(path, f"line {lineno} is not 'key: values': {line[:60]!r}")
        fields[match[1]] = match[2].strip()
    return fields


def _kitti_numbers(fields: Dict[str, str], key: str, count: int, path: PathLike) -> np.ndarray:
    text = fields[key]
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise CalibFileError(path, f"{key} must be {count} numbers, got {text[:60]!r}") from None
    if values.size != count or not np.isfinite(values).all():
        raise CalibFileError(path, f"{key} must be {count} finite numbers, got {values.size}: "
                                   f"{text[:60]!r}")
    return values


def read_kitti_calib(path: PathLike) -> Calibration:
    """A KITTI ``calib_cam_to_cam.txt`` (``P_rect_02``/``P_rect_03``, ``S_rect_02``) or object /
    odometry calibration (``P2``/``P3``) as a :class:`Calibration` (depth in metres).

    Raises:
        CalibFileError: the projection matrices are missing or malformed, disagree on the
            focal length or the row of the principal point (not a rectified pair), or put the
            right camera at or left of the left one.
    """
    fields = _kitti_fields(Path(path).read_text(), path)
    keys = next((k for k in _KITTI_KEYS if k[0] in fields or k[1] in fields), _KITTI_KEYS[0])
    left_key, right_key, size_key = keys
    missing = [k for k in (left_key, right_key) if k not in fields]
    if missing:
        raise CalibFileError(path, f"missing {' and '.join(missing)} (the rectified colour "
                                   f"cameras' 3x4 projection matrices)")
    p_left = _kitti_numbers(fields, left_key, 12, path).reshape(3, 4)
    p_right = _kitti_numbers(fields, right_key, 12, path).reshape(3, 4)
    focal = p_left[0, 0]
    if not focal > 0:
        raise CalibFileError(path, f"{left_key} has focal length {focal:g}; expected > 0 px")
    if not (_close(p_left[1, 1], focal) and _close(p_right[0, 0], focal)
            and _close(p_right[1, 1], focal)):
        raise CalibFileError(path, f"{left_key} and {right_key} have different focal lengths "
                                   f"({focal:g}, {p_left[1, 1]:g}, {p_right[0, 0]:g}, "
                                   f"{p_right[1, 1]:g} px): not a rectified pair")
    if not _close(p_left[1, 2], p_right[1, 2]):
        raise CalibFileError(path, f"{left_key} and {right_key} have different cy "
                                   f"({p_left[1, 2]:g} and {p_right[1, 2]:g} px): not a "
                                   f"rectified pair")
    # P[0, 3] = f * t_x, t_x the camera's x offset with the sign of KITTI's devkit: the
    # baseline is the left camera's t_x minus the right camera's.
    baseline = (p_left[0, 3] - p_right[0, 3]) / focal
    if not baseline > 0:
        raise CalibFileError(path, f"{left_key} and {right_key} give a baseline of "
                                   f"{baseline:g} m: the right camera must lie to the right of "
                                   f"the left one (are the two swapped?)")
    width = height = None
    if size_key is not None and size_key in fields:
        size = _kitti_numbers(fields, size_key, 2, path)
        if not (size > 0).all() or not all(float(s).is_integer() for s in size):
            raise CalibFileError(path, f"{size_key} must be a width and a height in pixels, "
                                       f"got {fields[size_key][:60]!r}")
        width, height = int(size[0]), int(size[1])
    return Calibration(focal=float(focal), baseline=float(baseline), cx=float(p_left[0, 2]),
                       cy=float(p_left[1, 2]), doffs=float(p_right[0, 2] - p_left[0, 2]),
                       unit="m", width=width, height=height, source=os.fspath(path))


def read_calibration(path: PathLike) -> Calibration:
    """Read a Middlebury ``calib.txt`` or a KITTI calibration file, whichever ``path`` holds:
    a ``cam0=`` line makes it Middlebury's, a ``P_rect_02:`` / ``P2:`` line KITTI's.

    Raises:
        FileNotFoundError: no such file.
        CalibFileError: neither format, or a malformed, incomplete or inconsistent file.
    """
    if Path(path).is_dir():
        raise CalibFileError(path, "is a folder, not a calibration file")
    try:
        text = Path(path).read_text()
    except UnicodeDecodeError:
        raise CalibFileError(path, "not a text file (expected a Middlebury calib.txt or a "
                                   "KITTI calib_cam_to_cam.txt)") from None
    if re.search(r"^\s*cam0\s*=", text, re.MULTILINE):
        return read_middlebury_calibration(path)
    if re.search(r"^\s*(P_rect_0[23]|P[23])\s*:", text, re.MULTILINE):
        return read_kitti_calib(path)
    raise CalibFileError(path, "neither a Middlebury calib.txt (cam0=, cam1=, doffs=, "
                               "baseline=) nor a KITTI calibration (P_rect_02:, P_rect_03: or "
                               "P2:, P3:)")
