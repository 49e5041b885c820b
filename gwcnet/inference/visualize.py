"""Pictures of disparity maps and their errors (numpy + Pillow only).

* :func:`colorize` maps values in [0, 1] through a turbo-like colour table defined here.
* :func:`disparity_image` renders a disparity map with a colour bar on its right, ticked at
  round values (steps of 1, 2 or 5 times a power of ten).
* :func:`error_image` renders a KITTI-style error map: the error normalised by the D1 outlier
  threshold, ``n = |pred - gt| / max(3, 0.05 * |gt|)`` (n > 1 is a D1 outlier), binned on a
  log-2 scale from dark blue (tiny error) to dark red (gross error), with a legend below.

Invalid pixels are black in both.  Maps too small for the colour bar's labels or the legend's
are enlarged by a whole factor (each pixel a block; padded with white beyond
:data:`MAX_ENLARGED_SIDE`).  All functions return uint8 ``[H', W', 3]`` RGB arrays; the
``write_*`` helpers save them as PNG.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..data.io import PathLike, write_image

__all__ = ["colorize", "colorize_disparity", "disparity_image", "error_image",
           "write_disparity_image", "write_error_image", "nice_ticks", "MAX_ENLARGED_SIDE"]

# Height below which a disparity picture is enlarged, so that its colour bar has room for the
# label and at least three tick labels.
_MIN_BAR_HEIGHT = 128
# A small map is enlarged up to this many pixels on its long side; beyond, it is padded.
MAX_ENLARGED_SIDE = 2048

# Anchors of a perceptually ordered rainbow (dark blue -> cyan -> green -> yellow -> dark red),
# interpolated linearly in RGB.  Rainbow rather than a single-hue ramp because disparity maps
# need many distinguishable levels; the dark ends keep both extremes visible against black.
_TURBO_LIKE = np.array([
    [48, 18, 59],
    [67, 94, 216],
    [40, 163, 246],
    [27, 226, 196],
    [110, 254, 100],
    [197, 239, 52],
    [250, 184, 44],
    [233, 92, 18],
    [122, 4, 3],
], dtype=np.float64)

# Error bins: upper edges of the normalised error n (log-2 spaced around the outlier limit 1)
# and their colours, blue (good) to red (bad).
_ERROR_EDGES = np.array([1 / 16, 1 / 8, 1 / 4, 1 / 2, 1, 2, 4, 8, 16, np.inf])
_ERROR_LABELS = ("1/16", "1/8", "1/4", "1/2", "1", "2", "4", "8", "16", "")
_ERROR_COLOURS = np.array([
    [38, 58, 150],
    [52, 110, 190],
    [100, 165, 215],
    [160, 210, 235],
    [215, 240, 250],
    [255, 230, 150],
    [250, 180, 100],
    [240, 115, 70],
    [210, 50, 40],
    [150, 0, 30],
], dtype=np.uint8)


def colorize(values: np.ndarray) -> np.ndarray:
    """Map values in [0, 1] (clipped) of any shape ``S`` to uint8 RGB of shape ``S + (3,)``."""
    v = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0), 0.0, 1.0)
    xp = np.linspace(0.0, 1.0, len(_TURBO_LIKE))
    rgb = np.stack([np.interp(v, xp, _TURBO_LIKE[:, c]) for c in range(3)], axis=-1)
    return np.round(rgb).astype(np.uint8)


def _value_range(disp: np.ndarray, valid: np.ndarray, vmin: float | None,
                 vmax: float | None) -> tuple[float, float]:
    """Colour range: given bounds, else 0 and the largest valid disparity."""
    lo = 0.0 if vmin is None else float(vmin)
    if vmax is None:
        hi = float(disp[valid].max()) if valid.any() else lo + 1.0
    else:
        hi = float(vmax)
    # A constant map still needs a non-empty range to divide by.
    return lo, max(hi, lo + 1e-6)


def _prepare(disp: np.ndarray, valid: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(disp, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"disparity must be [H, W], got shape {d.shape}")
    mask = np.isfinite(d)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != d.shape:
            raise ValueError(f"valid has shape {v.shape}, expected the disparity's {d.shape}")
        mask &= v
    return d, mask


def colorize_disparity(disp: np.ndarray, valid: np.ndarray | None = None,
                       vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """``[H, W]`` disparity -> uint8 ``[H, W, 3]``; range ``[vmin, vmax]`` defaults to
    ``[0, max valid disparity]``; invalid or non-finite pixels are black."""
    d, mask = _prepare(disp, valid)
    lo, hi = _value_range(d, mask, vmin, vmax)
    rgb = colorize((d - lo) / (hi - lo))
    rgb[~mask] = 0
    return rgb


def _font(height: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    # Scale labels with the picture so they stay legible on KITTI-size and thumbnail images.
    return ImageFont.load_default(size=int(np.clip(height // 25, 9, 24)))


def nice_ticks(lo: float, hi: float, max_ticks: int = 6) -> tuple[np.ndarray, int]:
    """At most ``max_ticks`` (>= 2) round values in ``[lo, hi]``: the multiples of the smallest
    step of 1, 2 or 5 times a power of ten that keeps within the count.  Returns the values and
    the decimals that print them exactly."""
    max_ticks = max(max_ticks, 2)
    span = max(hi - lo, 1e-12)
    exponent = math.floor(math.log10(span / max_ticks))
    while True:
        for mantissa in (1, 2, 5):
            step = mantissa * 10.0 ** exponent
            first = math.ceil(lo / step - 1e-9)
            last = math.floor(hi / step + 1e-9)
            if last - first + 1 <= max_ticks:
                ticks = np.arange(first, last + 1) * step
                return ticks, max(0, -exponent)
        exponent += 1


def _enlarge(picture: np.ndarray, min_height: int = 0, min_width: int = 0) -> np.ndarray:
    """``picture`` enlarged by the whole factor that brings it to ``min_height`` x
    ``min_width`` (within :data:`MAX_ENLARGED_SIDE`), then padded with white to that size."""
    h, w = picture.shape[:2]
    factor = max(math.ceil(min_height / h), math.ceil(min_width / w), 1)
    factor = max(1, min(factor, MAX_ENLARGED_SIDE // max(h, w)))
    if factor > 1:
        picture = np.repeat(np.repeat(picture, factor, axis=0), factor, axis=1)
    h, w = picture.shape[:2]
    if h < min_height or w < min_width:
        picture = np.pad(picture, ((0, max(0, min_height - h)), (0, max(0, min_width - w)),
                                   (0, 0)), constant_values=255)
    return picture


def disparity_image(disp: np.ndarray, valid: np.ndarray | None = None,
                    vmin: float | None = None, vmax: float | None = None,
                    label: str = "disparity [px]") -> np.ndarray:
    """Colour-mapped ``[H, W]`` disparity with a vertical colour bar and ticks on its right.

    Returns uint8 ``[H', W' + bar_width, 3]``: ``H' = H``, ``W' = W`` for maps at least 128
    rows high; smaller ones are enlarged (see the module docstring) so that the bar fits.
    """
    d, mask = _prepare(disp, valid)
    lo, hi = _value_range(d, mask, vmin, vmax)
    picture = _enlarge(colorize_disparity(d, mask, lo, hi), min_height=_MIN_BAR_HEIGHT)
    height = picture.shape[0]
    font = _font(height)
    text_h = font.getbbox("0")[3]
    margin = max(4, text_h // 2)
    bar_w = max(8, text_h)
    # Leave room above and below the bar so the end ticks' labels are not cut off.
    top, bottom = margin + 2 * text_h, height - margin - text_h
    # Tick labels at least two text heights apart.
    ticks, decimals = nice_ticks(lo, hi, max(2, min(6, (bottom - top) // (2 * text_h) + 1)))
    tick_text = [f"{t:.{decimals}f}" for t in ticks]
    text_w = max(int(math.ceil(font.getlength(t))) for t in tick_text)
    panel_w = max(margin + bar_w + margin + text_w + margin,
                  margin + int(math.ceil(font.getlength(label))) + margin)
    panel = Image.new("RGB", (panel_w, height), (255, 255, 255))
    ramp = np.linspace(1.0, 0.0, bottom - top)  # top of the bar = vmax
    bar = np.repeat(colorize(ramp)[:, None, :], bar_w, axis=1)
    panel.paste(Image.fromarray(bar), (margin, top))
    draw = ImageDraw.Draw(panel)
    for value, text in zip(ticks, tick_text):
        y = bottom - 1 - (value - lo) / (hi - lo) * (bottom - top - 1)
        draw.line([(margin + bar_w, y), (margin + bar_w + margin // 2, y)], fill=(0, 0, 0))
        draw.text((2 * margin + bar_w, y), text, fill=(0, 0, 0), font=font, anchor="lm")
    draw.text((margin, margin // 2), label, fill=(0, 0, 0), font=font, anchor="lt")
    return np.concatenate([picture, np.asarray(panel)], axis=1)


def error_image(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray,
                legend: bool = True) -> np.ndarray:
    """KITTI-style log-colour error map (see module docstring); pixels not ``valid`` are black.

    Returns uint8 ``[H, W, 3]``, or with ``legend`` ``[H' + legend_height, W', 3]``: ``H' =
    H``, ``W' = W`` for maps wide enough for the legend, else enlarged (see the module
    docstring).
    """
    p, mask = _prepare(pred, valid)
    g = np.asarray(gt, dtype=np.float64)
    if g.shape != p.shape:
        raise ValueError(f"gt has shape {g.shape}, expected the prediction's {p.shape}")
    mask &= np.isfinite(g)
    err = np.abs(p - np.where(mask, g, 0.0))
    normalised = err / np.maximum(3.0, 0.05 * np.abs(np.where(mask, g, 0.0)))
    bins = np.searchsorted(_ERROR_EDGES, np.where(mask, normalised, 0.0), side="left")
    rgb = _ERROR_COLOURS[np.minimum(bins, len(_ERROR_COLOURS) - 1)]
    rgb[~mask] = 0
    if not legend:
        return rgb
    # The font of the map's own size, which the enlarged width is computed for.
    font = _font(rgb.shape[0])
    rgb = _enlarge(rgb, min_width=_legend_min_width(font))
    return np.concatenate([rgb, _error_legend(rgb.shape[1], font)], axis=0)


_LEGEND_CAPTION = "bin edges of |error| / max(3 px, 5% of gt)"


def _legend_min_width(font: ImageFont.ImageFont | ImageFont.FreeTypeFont) -> int:
    """The narrowest legend whose labels neither overlap nor leave the strip: each bin as
    wide as its widest label plus a gap, and the caption."""
    label_w = max(font.getlength(text) for text in _ERROR_LABELS)
    needed = max(len(_ERROR_COLOURS) * (label_w + 6), font.getlength(_LEGEND_CAPTION) + 6)
    return int(math.ceil(needed))


def _error_legend(width: int, font: ImageFont.ImageFont | ImageFont.FreeTypeFont) -> np.ndarray:
    """A strip of the error bins' colours, each labelled with its upper edge."""
    text_h = font.getbbox("0")[3]
    box_h = text_h + 4
    label_top = box_h + 4
    caption_top = label_top + text_h + 4
    strip = Image.new("RGB", (width, caption_top + text_h + 4), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    n = len(_ERROR_COLOURS)
    edges = np.linspace(0, width, n + 1).round().astype(int)
    for i, colour in enumerate(_ERROR_COLOURS):
        if edges[i + 1] <= edges[i]:
            continue  # narrower than one pixel per bin
        draw.rectangle([edges[i], 2, edges[i + 1] - 1, box_h], fill=tuple(int(c) for c in colour))
        if _ERROR_LABELS[i]:
            draw.text((edges[i + 1], label_top), _ERROR_LABELS[i], fill=(0, 0, 0), font=font,
                      anchor="mt")
    draw.text((2, caption_top), _LEGEND_CAPTION, fill=(0, 0, 0), font=font, anchor="lt")
    return np.asarray(strip)


def write_disparity_image(path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None,
                          vmin: float | None = None, vmax: float | None = None) -> None:
    """Save :func:`disparity_image` as PNG."""
    write_image(path, disparity_image(disp, valid, vmin, vmax))


def write_error_image(path: PathLike, pred: np.ndarray, gt: np.ndarray,
                      valid: np.ndarray) -> None:
    """Save :func:`error_image` (with legend) as PNG."""
    write_image(path, error_image(pred, gt, valid))
