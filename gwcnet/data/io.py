"""Readers and writers for the stereo file formats GwcNet meets.

* PFM (SceneFlow, Middlebury disparities; our float output): :func:`read_pfm`, :func:`write_pfm`.
* KITTI 16-bit disparity PNG: :func:`read_kitti_disparity`, :func:`write_kitti_disparity`.
* Any disparity file by extension: :func:`read_disparity`.
* Middlebury 2014 ``calib.txt``: :func:`read_middlebury_calib`.
* Images: :func:`read_image` (8- or 16-bit, greyscale or colour -> 8-bit RGB),
  :func:`image_size` (checked without decoding), :func:`write_image` (8-bit).

Disparity convention of every reader here: a float32 ``[H, W]`` array plus a boolean ``[H, W]``
validity mask.  Unknown pixels (KITTI value 0; PFM ``inf``/``nan``; any disparity <= 0, which the
authors' masks ``disp_gt > 0`` also drop) are ``False`` in the mask and hold ``0.0`` in the array,
so the array never carries NaN or inf into arithmetic.

A malformed file raises a :class:`FileFormatError` (a ``ValueError``) naming the file and what is
wrong; a missing file raises the usual ``FileNotFoundError``.  The writers replace their file
atomically: one that cannot be written (a full disk, ...) raises a
:class:`~gwcnet.files.WriteError` and leaves no partial file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..files import atomic_write

__all__ = [
    "FileFormatError",
    "DisparityFileError",
    "CalibFileError",
    "ImageFileError",
    "read_pfm",
    "write_pfm",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_disparity",
    "MiddleburyCalib",
    "read_middlebury_calib",
    "read_image",
    "image_size",
    "write_image",
]

PathLike = Union[str, os.PathLike]


class FileFormatError(ValueError):
    """A file exists but its content is not what its format requires."""

    def __init__(self, path: PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class DisparityFileError(FileFormatError):
    """A malformed PFM or KITTI disparity PNG."""


class CalibFileError(FileFormatError):
    """A malformed Middlebury calib.txt."""


class ImageFileError(FileFormatError):
    """An image Pillow cannot decode."""


# ----------------------------------------------------------------------------------------- PFM


def _pfm_header_tokens(data: bytes, path: PathLike) -> tuple[list[bytes], int]:
    """Split the PFM header into its 4 tokens (type, width, height, scale).

    Tokens may be separated by any whitespace (writers differ: one line each, width and height on
    one line, CRLF endings) and ``#`` comments may stand between them.  Returns the tokens and the
    offset just after the scale token.
    """
    tokens: list[bytes] = []
    pos = 0
    n = len(data)
    while len(tokens) < 4:
        while pos < n and data[pos : pos + 1].isspace():
            pos += 1
        if pos < n and data[pos : pos + 1] == b"#":
            end = data.find(b"\n", pos)
            pos = n if end < 0 else end + 1
            continue
        start = pos
        while pos < n and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise DisparityFileError(path, f"PFM header ends after {len(tokens)} of 4 fields "
                                           "(expected 'PF'/'Pf', width, height, scale)")
        tokens.append(data[start:pos])
        # The 4 tokens fit in a few dozen bytes; a long run without them is binary junk.
        if pos > 4096:
            raise DisparityFileError(path, "no valid PFM header in the first 4096 bytes")
    return tokens, pos


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file.

    Returns float32 ``[H, W]`` (``Pf``) or ``[H, W, 3]`` (``PF``) in native byte order, top row
    first (PFM stores rows bottom-to-top).  Either endianness (sign of the scale field) is read.
    Values are returned as stored: ``inf``/``nan`` stay (see :func:`read_disparity` for masks).
    """
    data = Path(path).read_bytes()
    tokens, header_end = _pfm_header_tokens(data, path)
    kind, width_tok, height_tok, scale_tok = tokens
    if kind == b"PF":
        channels = 3
    elif kind == b"Pf":
        channels = 1
    else:
        raise DisparityFileError(path, f"not a PFM file: magic is {kind[:16]!r}, expected b'PF' "
                                       "(colour) or b'Pf' (greyscale)")
    try:
        width, height = int(width_tok), int(height_tok)
    except ValueError:
        raise DisparityFileError(path, f"PFM size must be two integers, got {width_tok[:16]!r} "
                                       f"{height_tok[:16]!r}") from None
    if width <= 0 or height <= 0:
        raise DisparityFileError(path, f"PFM size must be positive, got {width}x{height}")
    try:
        scale = float(scale_tok)
    except ValueError:
        raise DisparityFileError(path, f"PFM scale must be a number, got {scale_tok[:16]!r}") from None
    if scale == 0 or not np.isfinite(scale):
        raise DisparityFileError(path, f"PFM scale must be finite and non-zero (its sign gives "
                                       f"the byte order), got {scale_tok.decode(errors='replace')}")
    count = width * height * channels
    nbytes = 4 * count
    # The header ends with one whitespace byte, but some writers emit CRLF or extra blanks:
    # the samples are the last `nbytes` bytes, preceded only by whitespace after the scale.
    data_start = len(data) - nbytes
    if data_start <= header_end:
        raise DisparityFileError(path, f"truncated PFM: {width}x{height}x{channels} float32 needs "
                                       f"{nbytes} data bytes, found {max(len(data) - header_end - 1, 0)}")
    if not data[header_end:data_start].isspace():
        raise DisparityFileError(path, f"PFM has {data_start - header_end} unexpected bytes "
                                       f"between header and data (expected {nbytes} data bytes "
                                       f"for {width}x{height}x{channels})")
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    samples = np.frombuffer(data, dtype=dtype, count=count, offset=data_start)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(samples.reshape(shape)[::-1]).astype(np.float32, copy=False)


def write_pfm(path: PathLike, array: np.ndarray) -> None:
    """Write ``[H, W]`` (greyscale ``Pf``) or ``[H, W, 3]`` (colour ``PF``) as little-endian float32
    PFM with scale -1, rows bottom-to-top as the format requires."""
    arr = np.asarray(array)
    if arr.ndim == 2:
        kind = "Pf"
    elif arr.ndim == 3 and arr.shape[2] == 3:
        kind = "PF"
    else:
        raise ValueError(f"write_pfm({os.fspath(path)!r}): array must be [H, W] or [H, W, 3], "
                         f"got shape {arr.shape}")
    height, width = arr.shape[:2]
    data = f"{kind}\n{width} {height}\n-1\n".encode("ascii") + np.ascontiguousarray(
        arr[::-1], dtype="<f4").tobytes()
    atomic_write(path, lambda f: f.write(data), sync=False)


# ------------------------------------------------------------------------------- KITTI 16-bit PNG


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI disparity PNG (uint16, disparity * 256, 0 = unknown).

    Returns ``(disparity, valid)``: float32 ``[H, W]`` in pixels (0.0 where unknown) and bool
    ``[H, W]``.
    """
    try:
        with Image.open(path) as img:
            mode = img.mode
            raw = np.array(img)
    except UnidentifiedImageError:
        raise DisparityFileError(path, "not a readable image (expected a 16-bit PNG)") from None
    # Pillow decodes 16-bit greyscale PNGs as "I;16" (or "I" in older releases, as int32).
    if mode not in ("I;16", "I;16B", "I;16L", "I") or raw.ndim != 2:
        raise DisparityFileError(path, f"KITTI disparity must be a 16-bit single-channel PNG, got "
                                       f"Pillow mode {mode!r} with shape {raw.shape}")
    if raw.size and (raw.min() < 0 or raw.max() > 65535):
        raise DisparityFileError(path, f"values outside the uint16 range [0, 65535]: "
                                       f"[{raw.min()}, {raw.max()}]")
    valid = raw > 0
    return raw.astype(np.float32) / 256.0, valid


def write_kitti_disparity(path: PathLike, disparity: np.ndarray,
                          valid: np.ndarray | None = None) -> None:
    """Write ``[H, W]`` disparity (pixels) as a KITTI 16-bit PNG.

    Valid pixels store ``round(d * 256)`` clipped to ``[1, 65535]`` (so d = 0 stays valid as
    1/256 px and d > 255.996 saturates); invalid ones store 0.  ``valid`` defaults to the finite,
    non-negative pixels.
    """
    disp = np.asarray(disparity, dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"write_kitti_disparity({os.fspath(path)!r}): disparity must be [H, W], "
                         f"got shape {disp.shape}")
    finite = np.isfinite(disp)
    if valid is None:
        mask = finite & (disp >= 0)
    else:
        mask = np.asarray(valid, dtype=bool)
        if mask.shape != disp.shape:
            raise ValueError(f"write_kitti_disparity({os.fspath(path)!r}): valid has shape "
                             f"{mask.shape}, expected {disp.shape}")
        mask = mask & finite
    scaled = np.clip(np.round(np.where(mask, disp, 0.0) * 256.0), 1, 65535)
    out = Image.fromarray(np.where(mask, scaled, 0).astype(np.uint16))
    atomic_write(path, lambda f: out.save(f, format="PNG"), sync=False)


def read_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth disparity file by extension: ``.pfm`` or ``.png`` (KITTI).

    Returns ``(disparity, valid)`` as described in the module docstring: float32 ``[H, W]`` with
    0.0 at unknown pixels and bool ``[H, W]``.  For PFM, unknown = non-finite or <= 0.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".pfm":
        disp = read_pfm(path)
        if disp.ndim != 2:
            raise DisparityFileError(path, f"disparity PFM must have 1 channel ('Pf'), got "
                                           f"shape {disp.shape}")
        valid = np.isfinite(disp) & (disp > 0)
        return np.where(valid, disp, 0.0).astype(np.float32), valid
    if suffix == ".png":
        return read_kitti_disparity(path)
    raise DisparityFileError(path, f"unknown disparity format {suffix!r}: expected .pfm or "
                                   ".png (KITTI 16-bit)")


# ------------------------------------------------------------------------ Middlebury calib.txt


@dataclass
class MiddleburyCalib:
    """Contents of a Middlebury 2014 ``calib.txt``.

    ``cam0``/``cam1`` are the 3x3 intrinsics of the left/right camera; disparities of the scene
    are in ``[vmin, vmax]`` (``ndisp`` is a conservative bound); ``doffs = cx1 - cx0``; baseline is
    in mm.  Keys not listed here land in ``extra`` as strings.
    """

    cam0: np.ndarray
    cam1: np.ndarray
    doffs: float
    baseline: float
    width: int
    height: int
    ndisp: int
    isint: int | None = None
    vmin: float | None = None
    vmax: float | None = None
    dyavg: float | None = None
    dymax: float | None = None
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def focal(self) -> float:
        """Focal length of cam0 in pixels."""
        return float(self.cam0[0, 0])

    def depth_from_disparity(self, disparity: np.ndarray) -> np.ndarray:
        """Depth in mm: ``baseline * f / (d + doffs)`` (Middlebury's formula)."""
        return self.baseline * self.focal / (np.asarray(disparity, dtype=np.float64) + self.doffs)


_CALIB_REQUIRED = ("cam0", "cam1", "doffs", "baseline", "width", "height", "ndisp")
_CALIB_INT = ("width", "height", "ndisp", "isint")
_CALIB_FLOAT = ("doffs", "baseline", "vmin", "vmax", "dyavg", "dymax")


def _parse_matrix(text: str, path: PathLike, key: str) -> np.ndarray:
    """Parse ``[a b c; d e f; g h i]`` into a 3x3 float64 array."""
    body = text.strip()
    if not (body.startswith("[") and body.endswith("]")):
        raise CalibFileError(path, f"{key} must be a bracketed 3x3 matrix '[a b c; d e f; g h i]', "
                                   f"got {text!r}")
    rows = [row.split() for row in body[1:-1].split(";")]
    if [len(r) for r in rows] != [3, 3, 3]:
        raise CalibFileError(path, f"{key} must be 3x3, got {[len(r) for r in rows]} entries per row")
    try:
        return np.array([[float(v) for v in row] for row in rows], dtype=np.float64)
    except ValueError:
        raise CalibFileError(path, f"{key} has a non-numeric entry: {text!r}") from None


def read_middlebury_calib(path: PathLike) -> MiddleburyCalib:
    """Parse a Middlebury ``calib.txt`` (lines ``key=value``; blank lines ignored)."""
    values: dict[str, str] = {}
    for lineno, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition("=")
        if not sep:
            raise CalibFileError(path, f"line {lineno} is not 'key=value': {line!r}")
        values[key.strip()] = value.strip()
    missing = [k for k in _CALIB_REQUIRED if k not in values]
    if missing:
        raise CalibFileError(path, f"missing required keys {missing}")
    parsed: dict[str, object] = {
        "cam0": _parse_matrix(values.pop("cam0"), path, "cam0"),
        "cam1": _parse_matrix(values.pop("cam1"), path, "cam1"),
    }
    for key in _CALIB_INT + _CALIB_FLOAT:
        if key not in values:
            continue
        text = values.pop(key)
        try:
            # Some files write integers as "280.0"; accept them if they are whole.
            number = float(text)
        except ValueError:
            raise CalibFileError(path, f"{key} must be a number, got {text!r}") from None
        if key in _CALIB_INT:
            if not number.is_integer():
                raise CalibFileError(path, f"{key} must be an integer, got {text!r}")
            parsed[key] = int(number)
        else:
            parsed[key] = number
    return MiddleburyCalib(**parsed, extra=values)


# ----------------------------------------------------------------------------------------- images


# Pillow's modes of 16-bit greyscale ("I" in older releases, as int32).
_GREY16_MODES = ("I;16", "I;16B", "I;16L", "I")


def _open_image(path: PathLike) -> Image.Image:
    if Path(path).is_dir():
        raise ImageFileError(path, "is a folder, not an image file")
    try:
        img = Image.open(path)
    except UnidentifiedImageError:
        raise ImageFileError(path, "not an image Pillow can decode") from None
    if img.mode == "F" or img.width == 0 or img.height == 0:
        img.close()
        problem = ("a floating-point image (a disparity map?); expected an 8- or 16-bit image"
                   if img.mode == "F" else f"the image is empty ({img.width}x{img.height})")
        raise ImageFileError(path, problem)
    return img


def image_size(path: PathLike) -> tuple[int, int]:
    """``(height, width)`` of an image that :func:`read_image` accepts, from its header only
    (no pixel is decoded: cheap enough to check a whole batch before running it)."""
    with _open_image(path) as img:
        return img.height, img.width


def read_image(path: PathLike) -> np.ndarray:
    """Read a PNG/JPG/... image as uint8 RGB ``[H, W, 3]``.

    Greyscale is replicated and alpha dropped.  16-bit images keep their high byte, colour
    and greyscale alike (Pillow reduces 16-bit colour PNGs that way; greyscale is done here
    the same way); 32-bit float images are refused.
    """
    try:
        with _open_image(path) as img:
            if img.mode in _GREY16_MODES:
                raw = np.asarray(img)
                if raw.size and (raw.min() < 0 or raw.max() > 65535):
                    raise ImageFileError(path, f"32-bit integer image with values in "
                                               f"[{raw.min()}, {raw.max()}]; expected 8 or "
                                               f"16 bits")
                grey = (raw.astype(np.uint32) >> 8).astype(np.uint8)
                return np.repeat(grey[..., None], 3, axis=2)
            return np.asarray(img.convert("RGB"), dtype=np.uint8).copy()
    except OSError as err:
        if isinstance(err, FileNotFoundError):
            raise
        # Pillow signals truncated/corrupt data with a plain OSError.
        raise ImageFileError(path, f"corrupt image data ({err})") from None


_EXT_FORMAT = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".bmp": "BMP", ".ppm": "PPM"}


def write_image(path: PathLike, image: np.ndarray) -> None:
    """Write a uint8 ``[H, W, 3]`` RGB or ``[H, W]`` greyscale image; format from the extension."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise ValueError(f"write_image({os.fspath(path)!r}): expected uint8 [H, W, 3] or [H, W], "
                         f"got {arr.dtype} {arr.shape}")
    suffix = Path(path).suffix.lower()
    if suffix not in _EXT_FORMAT:
        raise ValueError(f"write_image({os.fspath(path)!r}): unknown extension {suffix!r}, "
                         f"expected one of {sorted(_EXT_FORMAT)}")
    image = Image.fromarray(arr)
    atomic_write(path, lambda f: image.save(f, format=_EXT_FORMAT[suffix]), sync=False)
