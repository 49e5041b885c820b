"""Seeded procedural stereo pairs with exact ground-truth disparity.

A scene is a stack of textured planar layers seen by a rectified stereo rig: a background plane
that covers everything, an optional floor (a plane whose disparity grows down the image and
meets the background along a horizon), solid shapes (ellipses, rotated rectangles, star-shaped
polygons, rings) and thin structures (bars, arcs, see-through grilles and meshes) in front of
it, each at its own disparity, some of them slanted.  Every layer is a plane in disparity space,
``d(x, y) = p + gx * x + gy * y``, written in *left-view* coordinates, and its texture is a
continuous function of the left-view point ``(x, y)`` it paints (the texture is glued to the
surface).  Both views are rendered from that one description:

* left view, pixel ``(x, y)``: every layer whose shape covers ``(x, y)`` is a candidate;
* right view, pixel ``(xr, y)``: layer ``L`` shows its surface point ``x`` with
  ``x - d_L(x, y) = xr``, i.e. ``x = (xr + p + gy * y) / (1 - gx)``;

and in both the candidate with the largest disparity (the closest surface) wins: a z-buffer.
The left disparity map is therefore exact, ``right(x - d(x)) = left(x)`` holds on every pixel
whose surface point is also the winner at ``x - d(x)`` in the right view (the non-occluded
pixels, also returned), and :meth:`SyntheticScene.render` evaluates either view at arbitrary
real coordinates so that this can be checked without resampling error.

With ``integer_disparity=True`` every layer is fronto-parallel at an integer disparity, so the
same identity also holds between the *pixel grids* of the two images, bit for bit.

Textures.  A layer's texture is the bilinear interpolation of a lattice of texels, one per
integer left-view point, so it is continuous everywhere and the left view reads texels as they
are.  Texel values are one of: a photograph among those scikit-image ships
(:data:`NATURAL_IMAGES`, never its stereo pair; read by :mod:`gwcnet.data.skimage_data`) at a
random scale, orientation, crop and colour transform, with a mirrored continuation beyond its
border; smooth multi-octave value noise; or an almost uniform colour with a gentle shading
ramp (textureless surfaces).  A periodic pattern (stripes, square waves or a checkerboard:
repetitive texture) may be laid over any of them.

Photometric differences are applied after rendering, independently for each view, as real
stereo rigs differ: per-surface brightness that differs between the views (non-Lambertian
surfaces), vignetting, lens blur, exposure (gain, offset, colour cast), sensor noise, gamma, and
8-bit quantisation.  They leave the ground truth untouched.

The same seed gives the same bytes (with the same numpy and scikit-image data files).  A
256x512 pair takes about 50 ms of one busy CPU core (``bench/bench_synthetic.py``), twice as
fast as the first, plainer version of this generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .skimage_data import NATURAL_FILES, read_image

__all__ = ["NATURAL_IMAGES", "SyntheticConfig", "SyntheticPair", "SyntheticScene",
           "render_pair"]

# Photographs (and micrographs, scans, an astronomical image) that ship with scikit-image;
# its stereo pair, the demo's test pair, is deliberately absent.
NATURAL_IMAGES = tuple(NATURAL_FILES)
# Longest side of a pool image at its finest level, and the number of 2x coarser levels kept.
_POOL_MAX_SIDE = 768
_POOL_LEVELS = 3


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the generator.

    Disparities of all visible surfaces lie in ``[min_disp, max_disp]`` (pixels); one scene
    spans a random part of it, at least ``min_range`` of its width.  A scene has
    ``min_shapes..max_shapes`` solid shapes, ``0..max_thin`` thin structures and, with
    probability ``floor_prob``, a floor.  A shape is slanted with probability ``slant_prob``,
    with ``|dd/dx|, |dd/dy| <= max_slant``.  A texture is a photograph with probability
    ``natural_prob``, textureless with ``flat_prob``, else value noise.  ``photometric`` turns
    the per-view camera effects on; ``noise_std``, ``max_blur`` (Gaussian sigma, px) and
    ``vignetting`` (darkening at the corners) bound them.
    """

    height: int = 256
    width: int = 512
    min_disp: float = 1.0
    max_disp: float = 96.0
    min_shapes: int = 4
    max_shapes: int = 14
    max_thin: int = 6
    slant_prob: float = 0.5
    max_slant: float = 0.15
    floor_prob: float = 0.4
    min_range: float = 0.3
    natural_prob: float = 0.6
    flat_prob: float = 0.12
    photometric: bool = True
    noise_std: float = 0.02
    max_blur: float = 1.0
    vignetting: float = 0.3
    integer_disparity: bool = False

    def __post_init__(self) -> None:
        if self.height < 1 or self.width < 1:
            raise ValueError(f"SyntheticConfig: height and width must be >= 1, got "
                             f"{self.height}x{self.width}")
        if not 0.0 <= self.min_disp < self.max_disp:
            raise ValueError(f"SyntheticConfig: need 0 <= min_disp < max_disp, got "
                             f"min_disp={self.min_disp}, max_disp={self.max_disp}")
        if not 0 <= self.min_shapes <= self.max_shapes:
            raise ValueError(f"SyntheticConfig: need 0 <= min_shapes <= max_shapes, got "
                             f"{self.min_shapes}, {self.max_shapes}")
        if self.max_thin < 0:
            raise ValueError(f"SyntheticConfig: max_thin must be >= 0, got {self.max_thin}")
        if not 0.0 <= self.max_slant < 0.5:
            # The right-view inversion divides by 1 - gx; slopes near 1 would fold surfaces.
            raise ValueError(f"SyntheticConfig: max_slant must be in [0, 0.5), got "
                             f"{self.max_slant}")
        if not 0.0 < self.min_range <= 1.0:
            raise ValueError(f"SyntheticConfig: min_range must be in (0, 1], got "
                             f"{self.min_range}")
        for name in ("slant_prob", "floor_prob", "natural_prob", "flat_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SyntheticConfig: {name} must be in [0, 1], got "
                                 f"{getattr(self, name)}")
        if self.natural_prob + self.flat_prob > 1.0:
            raise ValueError(f"SyntheticConfig: natural_prob + flat_prob must be <= 1, got "
                             f"{self.natural_prob} + {self.flat_prob}")
        for name in ("noise_std", "max_blur", "vignetting"):
            if getattr(self, name) < 0:
                raise ValueError(f"SyntheticConfig: {name} must be >= 0, got "
                                 f"{getattr(self, name)}")
        if self.vignetting >= 1.0:
            raise ValueError(f"SyntheticConfig: vignetting must be < 1, got {self.vignetting}")


@dataclass
class SyntheticPair:
    """One rendered stereo pair.

    Attributes:
        left, right: float32 ``[H, W, 3]`` RGB in ``[0, 1]`` (multiples of 1/255 when
            ``photometric``).
        disparity: float32 ``[H, W]`` left-view disparity, dense (every pixel has a surface).
        nonoccluded: bool ``[H, W]``, True where the left pixel's surface point is visible in the
            right view and inside its frame.
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    nonoccluded: np.ndarray


# ------------------------------------------------------------------------------- image pool

_POOL: Optional[list] = None


def _box_down(image: np.ndarray) -> np.ndarray:
    """2x2 box average of ``[h, w, c]`` (odd last row/column dropped)."""
    h, w = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2
    im = image[:h, :w]
    return 0.25 * (im[0::2, 0::2] + im[1::2, 0::2] + im[0::2, 1::2] + im[1::2, 1::2])


def _natural_pool() -> list:
    """``[levels]`` per entry of :data:`NATURAL_IMAGES`: float32 ``[h, w, 1 or 3]`` images in
    ``[0, 1]``, finest first, each level half the previous.  Loaded once per process."""
    global _POOL
    if _POOL is None:
        pool = []
        for name, file in NATURAL_FILES.items():
            try:
                image = read_image(file)
            except (OSError, ValueError) as exc:  # absent or unreadable: say which file
                raise RuntimeError(
                    f"synthetic textures: cannot read scikit-image's {name!r} image ({exc}); "
                    f"or render without photographs: SyntheticConfig(natural_prob=0)") from exc
            image = image.astype(np.float32) / 255.0
            image = image[..., None] if image.ndim == 2 else image
            while max(image.shape[:2]) > _POOL_MAX_SIDE:
                image = _box_down(image)
            levels = [np.ascontiguousarray(image)]
            for _ in range(_POOL_LEVELS - 1):
                levels.append(_box_down(levels[-1]))
            pool.append(levels)
        _POOL = pool
    return _POOL


# ------------------------------------------------------------------------------------ textures

def _mirror(index: np.ndarray, n: int) -> np.ndarray:
    """Integer indices reflected into ``[0, n)`` (..., 1, 0, 0, 1, ..., n-1, n-1, n-2, ...),
    which continues an image by its mirror images without a seam."""
    index = np.mod(index, 2 * n)
    return np.where(index < n, index, 2 * n - 1 - index)


def _resample(src: np.ndarray, ys: np.ndarray, xs: np.ndarray, smooth: bool,
              mirror: bool) -> np.ndarray:
    """``src [h, w, c]`` at the grid ``ys [m] x xs [n]`` of real lattice coordinates.

    Separable bilinear interpolation (rows, then columns); with ``smooth`` the weights go
    through smoothstep (C1-continuous value noise).  Beyond the lattice its border values
    extend, or with ``mirror`` its mirror images.  Returns float32 ``[m, n, c]``; each output
    value depends only on its own coordinates, not on the rest of the grid.
    """
    h, w = src.shape[:2]
    y0 = np.floor(ys)
    x0 = np.floor(xs)
    fy = (ys - y0).astype(np.float32)
    fx = (xs - x0).astype(np.float32)
    if smooth:
        fy = fy * fy * (3.0 - 2.0 * fy)
        fx = fx * fx * (3.0 - 2.0 * fx)
    y0 = y0.astype(np.int64)
    x0 = x0.astype(np.int64)
    if mirror:
        r0, r1, c0, c1 = _mirror(y0, h), _mirror(y0 + 1, h), _mirror(x0, w), _mirror(x0 + 1, w)
    else:
        r0, r1 = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
        c0, c1 = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    # Only the source window that the grid touches takes part in the row pass.
    rl, rh = int(min(r0.min(), r1.min())), int(max(r0.max(), r1.max()))
    cl, ch = int(min(c0.min(), c1.min())), int(max(c0.max(), c1.max()))
    win = src[rl:rh + 1, cl:ch + 1]
    top = np.take(win, r0 - rl, axis=0)
    rows = top + (np.take(win, r1 - rl, axis=0) - top) * fy[:, None, None]
    left = np.take(rows, c0 - cl, axis=1)
    return left + (np.take(rows, c1 - cl, axis=1) - left) * fx[None, :, None]


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


class _Texture:
    """A random continuous RGB texture ``T(x, y)`` on the plane of left-view coordinates.

    ``T`` is the bilinear interpolation of texels at the integer points; :meth:`texels`
    computes them over any integer window (a pointwise function of the position, so windows
    agree where they overlap) and :meth:`__call__` evaluates ``T`` anywhere.  ``box`` is the
    region of the plane the views can see, over which the random lattices are drawn; ``T`` is
    defined, and continuous, beyond it.
    """

    def __init__(self, rng: np.random.Generator, box: tuple[float, float, float, float],
                 cfg: SyntheticConfig):
        x0, y0, x1, y1 = box
        self.origin = (math.floor(x0), math.floor(y0))
        extent = (max(1.0, x1 - x0), max(1.0, y1 - y0))
        draw = rng.random()
        if draw < cfg.natural_prob:
            self.kind = "natural"
            self._init_natural(rng, extent)
        elif draw < cfg.natural_prob + cfg.flat_prob:
            self.kind = "flat"
            self.base = rng.uniform(0.05, 0.95, size=3).astype(np.float32)
            # A shading ramp of at most ~0.15 across the box: lit walls are not uniform.
            ramp = rng.uniform(-0.15, 0.15, size=2) / np.array(extent)
            self.ramp = ramp.astype(np.float32)
        else:
            self.kind = "noise"
            self._init_noise(rng, extent)
        self.pattern = None
        # Photographs have their own structure: a pattern over them is rarer.
        if rng.random() < (0.1 if self.kind == "natural" else 0.3):
            phi = rng.uniform(0.0, math.pi)
            kind = rng.choice(["sine", "square", "checker"])
            self.pattern = (str(kind), math.cos(phi), math.sin(phi),
                            2 * math.pi / _log_uniform(rng, 5.0, 48.0), rng.uniform(0, 2 * math.pi),
                            (rng.uniform(0.1, 0.35) * rng.uniform(-1.0, 1.0, size=3)
                             ).astype(np.float32))

    def _init_natural(self, rng: np.random.Generator, extent: tuple[float, float]) -> None:
        pool = _natural_pool()
        levels = pool[int(rng.integers(len(pool)))]
        # Screen pixels per texel of the finest level; minification goes through the coarser
        # levels so that no level is sampled below one pixel per texel (no aliasing).
        zoom = _log_uniform(rng, 0.3, 2.0)
        level = 0
        while zoom < 1.0 and level < len(levels) - 1:
            zoom *= 2.0
            level += 1
        self.zoom = zoom
        image = levels[level]
        k = int(rng.integers(4))
        image = np.rot90(image, k)
        if rng.random() < 0.5:
            image = image[:, ::-1]
        self.image = image
        h, w = image.shape[:2]
        # Offset of the box's corner in the image: anywhere the box still fits, else anywhere.
        self.shift = (rng.uniform(0.0, max(1.0, w - extent[0] / zoom)),
                      rng.uniform(0.0, max(1.0, h - extent[1] / zoom)))
        contrast = _log_uniform(rng, 0.35, 1.3)
        if image.shape[2] == 1:
            # Grey photographs become duotones between a dark and a light colour.
            dark = rng.uniform(0.0, 0.4, size=3)
            light = rng.uniform(0.5, 1.0, size=3)
            mid = 0.5 * (dark + light)
            self.colour = ((mid - 0.5 * contrast * (light - dark)).astype(np.float32),
                           (contrast * (light - dark)).astype(np.float32))
            self.mix = None
        else:
            perm = rng.permutation(3) if rng.random() < 0.5 else np.arange(3)
            saturation = rng.uniform(0.2, 1.2)
            # out = M @ rgb: channel permutation, then saturation around the grey, then
            # contrast; one 3x3 matrix and an offset.
            grey = np.full((3, 3), 1.0 / 3.0)
            mix = contrast * (saturation * np.eye(3)[perm] + (1 - saturation) * grey)
            self.mix = mix.T.astype(np.float32)
            offset = 0.5 - 0.5 * contrast + rng.uniform(-0.15, 0.15)
            self.colour = (np.full(3, offset, np.float32), None)

    def _init_noise(self, rng: np.random.Generator, extent: tuple[float, float]) -> None:
        self.base = rng.uniform(0.15, 0.85, size=3).astype(np.float32)
        chroma = rng.uniform(0.1, 0.8)
        self.octaves = []
        for spacing in rng.choice([1.5, 2.5, 4.0, 7.0, 12.0, 20.0, 35.0], size=rng.integers(2, 5),
                                  replace=False):
            shape = (int(extent[1] / spacing) + 3, int(extent[0] / spacing) + 3)
            lum = rng.uniform(-1.0, 1.0, size=(*shape, 1)).astype(np.float32)
            col = rng.uniform(-1.0, 1.0, size=(*shape, 3)).astype(np.float32)
            grid = (1.0 - chroma) * lum + chroma * col
            self.octaves.append((float(spacing), rng.uniform(0.0, 1.0, size=2), grid,
                                 np.float32(rng.uniform(0.08, 0.3))))

    def texels(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Texel values at the integer points ``[y0..y1] x [x0..x1]``: float32
        ``[y1 - y0 + 1, x1 - x0 + 1, 3]`` in ``[0, 1]``."""
        xs = np.arange(x0, x1 + 1, dtype=np.float64)
        ys = np.arange(y0, y1 + 1, dtype=np.float64)
        ox, oy = self.origin
        if self.kind == "natural":
            sx, sy = self.shift
            source = _resample(self.image, (ys - oy) / self.zoom + sy,
                               (xs - ox) / self.zoom + sx, smooth=False, mirror=True)
            offset, scale = self.colour
            out = source * scale + offset if self.mix is None else source @ self.mix + offset
        elif self.kind == "flat":
            out = (self.base + self.ramp[0] * (xs - ox).astype(np.float32)[None, :, None]
                   + self.ramp[1] * (ys - oy).astype(np.float32)[:, None, None])
        else:
            out = np.broadcast_to(self.base, (ys.size, xs.size, 3)).copy()
            for spacing, phase, grid, amplitude in self.octaves:
                out += amplitude * _resample(grid, (ys - oy) / spacing + phase[1],
                                             (xs - ox) / spacing + phase[0], smooth=True,
                                             mirror=False)
        if self.pattern is not None:
            kind, cx, cy, freq, phase, amp = self.pattern
            t = (cx * xs[None, :] + cy * ys[:, None]) * freq + phase
            if kind == "sine":
                wave = np.sin(t)
            elif kind == "square":
                # A square wave with soft edges (about a tenth of the period).
                wave = np.clip(4.0 * np.sin(t), -1.0, 1.0)
            else:
                t2 = (cy * xs[None, :] - cx * ys[:, None]) * freq
                wave = np.clip(8.0 * np.sin(t) * np.sin(t2), -1.0, 1.0)
            out = out + wave.astype(np.float32)[..., None] * amp
        return np.clip(out, 0.0, 1.0)

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """x, y: ``[N]`` left-view coordinates -> ``[N, 3]`` float32 colours in ``[0, 1]``."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.size == 0:
            return np.zeros((0, 3), np.float32)
        x0, y0 = math.floor(x.min()), math.floor(y.min())
        texels = self.texels(x0, y0, math.floor(x.max()) + 1, math.floor(y.max()) + 1)
        return _bilinear(texels, x - x0, y - y0)


def _bilinear(texels: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``texels [h, w, 3]`` at real positions ``x, y`` (``[N]``, within ``[0, w-1] x [0, h-1]``
    after flooring; texel ``(i, j)`` sits at ``(j, i)``).  Integer positions read texels
    exactly, and whole rows skip the vertical step, as in the pixel rows of the two views."""
    h, w = texels.shape[:2]
    flat = texels.reshape(-1, 3)
    xi = np.floor(x)
    yi = np.floor(y)
    fx = (x - xi).astype(np.float32)[:, None]
    fy = (y - yi).astype(np.float32)[:, None]
    xi = xi.astype(np.int64)
    idx = yi.astype(np.int64) * w + xi
    nxt = np.minimum(xi + 1, w - 1) - xi
    top = np.take(flat, idx, axis=0)
    if fx.any():
        top += (np.take(flat, idx + nxt, axis=0) - top) * fx
    if fy.any():
        down = np.where(yi < h - 1, w, 0)
        bottom = np.take(flat, idx + down, axis=0)
        if fx.any():
            bottom += (np.take(flat, idx + down + nxt, axis=0) - bottom) * fx
        top += (bottom - top) * fy
    return top


# -------------------------------------------------------------------------------------- shapes

class _Shape:
    """A random closed region of the left-view plane around ``(cx, cy)``.

    Solid kinds: ellipse, rectangle, star-shaped polygon, ring (an elliptic annulus).  Thin
    kinds: bar (a rectangle 1-6 px wide), arc (part of a thin ring) and grille (a rectangle of
    parallel slats, or a mesh of crossing ones, with gaps that show what is behind).
    """

    def __init__(self, rng: np.random.Generator, height: int, width: int, thin: bool):
        scale = min(height, width)
        if thin:
            self.kind = str(rng.choice(["bar", "bar", "arc", "grille"]))
        else:
            self.kind = str(rng.choice(["ellipse", "rectangle", "polygon", "ring"],
                                       p=[0.3, 0.3, 0.3, 0.1]))
        self.cx = rng.uniform(-0.1, 1.1) * width
        self.cy = rng.uniform(-0.1, 1.1) * height
        # Log-uniform sizes: many small objects, a few large ones.
        self.ra = _log_uniform(rng, 0.03, 0.45) * scale
        self.rb = self.ra * rng.uniform(0.3, 1.0)
        angle = rng.uniform(0.0, math.pi)
        self.cos, self.sin = math.cos(angle), math.sin(angle)
        if self.kind == "bar":
            self.ra = rng.uniform(0.1, 0.8) * scale
            self.rb = rng.uniform(0.5, 3.0)
        elif self.kind in ("ring", "arc"):
            if self.kind == "ring":
                self.inner = rng.uniform(0.3, 0.8)
            else:
                # A curve 0.7-5 px thick (on the major axis; less on the minor one).
                thickness = _log_uniform(rng, 0.7, 5.0)
                self.ra = max(self.ra, 3.0 * thickness)
                self.inner = 1.0 - thickness / self.ra
            self.rb = self.ra * rng.uniform(0.5, 1.0)
            # Arcs cover an angular span starting at arc0 (full rings cover 2 pi).
            self.arc0 = rng.uniform(0.0, 2 * math.pi)
            self.span = rng.uniform(0.5, 1.8) * math.pi if self.kind == "arc" else 2 * math.pi
        elif self.kind == "grille":
            self.ra = _log_uniform(rng, 0.08, 0.45) * scale
            self.rb = self.ra * rng.uniform(0.4, 1.0)
            self.period = _log_uniform(rng, 4.0, 32.0)
            self.duty = rng.uniform(0.15, 0.6)
            self.phase = rng.uniform(0.0, 1.0)
            self.mesh = rng.random() < 0.35
        elif self.kind == "polygon":
            n = int(rng.integers(3, 9))
            # Jittered even spacing keeps every angular gap below pi (at most 1.4 * 2pi/3), so
            # the centre is inside and the sector test below is exact.
            step = 2 * math.pi / n
            self.angles = (np.arange(n) + rng.uniform(-0.2, 0.2, size=n)) * step + rng.uniform(
                0.0, step)
            self.angles = np.sort(self.angles % (2 * math.pi))
            radii = self.ra * rng.uniform(0.4, 1.0, size=n)
            self.vx = radii * np.cos(self.angles)
            self.vy = radii * np.sin(self.angles)

    def bbox(self) -> tuple[float, float, float, float]:
        """``(x0, y0, x1, y1)`` enclosing the shape."""
        c, s = abs(self.cos), abs(self.sin)
        if self.kind == "polygon":
            # Vertices are in the unrotated frame (the polygon is not rotated).
            return (self.cx + self.vx.min(), self.cy + self.vy.min(),
                    self.cx + self.vx.max(), self.cy + self.vy.max())
        if self.kind in ("rectangle", "bar", "grille"):
            ex, ey = c * self.ra + s * self.rb, s * self.ra + c * self.rb
        else:  # ellipses and rings: the exact extent of the rotated ellipse
            ex = math.hypot(self.ra * c, self.rb * s)
            ey = math.hypot(self.ra * s, self.rb * c)
        # A hair of margin: the tests below run in floating point.
        ex, ey = ex + 1e-6, ey + 1e-6
        return self.cx - ex, self.cy - ey, self.cx + ex, self.cy + ey

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bool array of ``x``'s shape: which points lie inside."""
        dx = x - self.cx
        dy = y - self.cy
        if self.kind == "polygon":
            return self._polygon_contains(dx, dy)
        u = self.cos * dx + self.sin * dy
        v = -self.sin * dx + self.cos * dy
        if self.kind == "ellipse":
            return (u / self.ra) ** 2 + (v / self.rb) ** 2 <= 1.0
        if self.kind in ("rectangle", "bar"):
            return (np.abs(u) <= self.ra) & (np.abs(v) <= self.rb)
        if self.kind == "grille":
            inside = (np.abs(u) <= self.ra) & (np.abs(v) <= self.rb)
            slat = np.mod(u / self.period + self.phase, 1.0) < self.duty
            if self.mesh:
                slat |= np.mod(v / self.period + self.phase, 1.0) < self.duty
            return inside & slat
        r2 = (u / self.ra) ** 2 + (v / self.rb) ** 2
        inside = (r2 <= 1.0) & (r2 >= self.inner ** 2)
        if self.kind == "arc":
            sel = np.flatnonzero(inside)
            theta = np.mod(np.arctan2(v.ravel()[sel], u.ravel()[sel]) - self.arc0, 2 * math.pi)
            flat = inside.ravel()  # a copy or a view: written back below either way
            flat[sel] = theta <= self.span
            inside = flat.reshape(inside.shape)
        return inside

    def _polygon_contains(self, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        # The polygon is star-shaped around its centre: a point is inside when it lies on the
        # inner side of the edge spanning its angular sector.
        theta = np.arctan2(dy, dx) % (2 * math.pi)
        n = self.angles.shape[0]
        k = (np.searchsorted(self.angles, theta) - 1) % n
        k1 = (k + 1) % n
        ex = self.vx[k1] - self.vx[k]
        ey = self.vy[k1] - self.vy[k]
        cross = ex * (dy - self.vy[k]) - ey * (dx - self.vx[k])
        # Vertices run counter-clockwise (increasing angle), so inside is to the left.
        return cross >= 0.0


# --------------------------------------------------------------------------------------- scene

@dataclass
class _Layer:
    shape: Optional[_Shape]  # None: an infinite plane (the background, the floor)
    p: float
    gx: float
    gy: float
    texture: _Texture

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.p + self.gx * x + self.gy * y


def _fit_plane(rng: np.random.Generator, cfg: SyntheticConfig, lo: float, hi: float,
               box: tuple[float, float, float, float], slanted: bool) -> tuple[float, float, float]:
    """A plane ``(p, gx, gy)`` whose disparity stays within ``[lo, hi]`` over ``box``.

    The centre disparity is uniform in ``[lo, hi]``; slopes are drawn in ``[-max_slant,
    max_slant]`` and shrunk until the plane fits the range at the corners of ``box``.
    """
    if cfg.integer_disparity:
        return float(rng.integers(math.ceil(lo), math.floor(hi) + 1)), 0.0, 0.0
    x0, y0, x1, y1 = box
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    dc = rng.uniform(lo, hi)
    gx = gy = 0.0
    if slanted:
        gx, gy = rng.uniform(-cfg.max_slant, cfg.max_slant, size=2)
        # Largest excursion from the centre over the box, per unit of slope scaling.
        reach = abs(gx) * 0.5 * (x1 - x0) + abs(gy) * 0.5 * (y1 - y0)
        room = min(dc - lo, hi - dc)
        if reach > room:
            shrink = room / reach
            gx *= shrink
            gy *= shrink
    return float(dc - gx * cx - gy * cy), float(gx), float(gy)


def _intersect(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    return max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])


Window = tuple  # (row slice, column slice) of the arrays a z-buffer pass works on


class SyntheticScene:
    """A random layered scene (see the module docstring); ``render`` draws either view."""

    def __init__(self, rng: np.random.Generator, cfg: SyntheticConfig):
        self.cfg = cfg
        h, w = cfg.height, cfg.width
        lo, hi = self._scene_range(rng)
        span = hi - lo
        # What either view can see, in left-view coordinates: the right view sees surface
        # points up to hi / (1 - slope) beyond the left frame's right edge.
        self.box = (-1.0, -1.0, w + hi / (1.0 - cfg.max_slant) + 1.0, h + 1.0)
        # The background is the farthest surface class; shapes stand in front of it (their
        # ranges overlap a little so that slanted shapes may cut into it).
        bg_hi = lo + 0.3 * span
        bg = _fit_plane(rng, cfg, lo, bg_hi, self.box, rng.random() < 0.7)
        self.layers = [_Layer(None, *bg, _Texture(rng, self.box, cfg))]
        if not cfg.integer_disparity and rng.random() < cfg.floor_prob:
            self.layers.append(_Layer(None, *self._floor(rng, bg, hi),
                                      _Texture(rng, self.box, cfg)))
        n_solid = int(rng.integers(cfg.min_shapes, cfg.max_shapes + 1))
        n_thin = int(rng.integers(0, cfg.max_thin + 1))
        for k in range(n_solid + n_thin):
            shape = _Shape(rng, h, w, thin=k >= n_solid)
            box = shape.bbox()
            plane = _fit_plane(rng, cfg, lo + 0.15 * span, hi, box,
                               rng.random() < cfg.slant_prob)
            # Texture only the part of the shape that either view can see.
            seen = _intersect(box, self.box)
            if seen[0] >= seen[2] or seen[1] >= seen[3]:
                continue  # outside both views: never visible
            self.layers.append(_Layer(shape, *plane, _Texture(rng, seen, cfg)))

    def _scene_range(self, rng: np.random.Generator) -> tuple[float, float]:
        """The disparity range of this scene: a random part of the configured one (near and
        far scenes, deep and shallow ones), more often at small disparities."""
        cfg = self.cfg
        if cfg.integer_disparity:
            return cfg.min_disp, cfg.max_disp
        span = cfg.max_disp - cfg.min_disp
        scene_span = span * rng.uniform(cfg.min_range, 1.0)
        lo = cfg.min_disp + (span - scene_span) * rng.uniform() ** 2
        return lo, lo + scene_span

    def _floor(self, rng: np.random.Generator, bg: tuple[float, float, float],
               hi: float) -> tuple[float, float, float]:
        """A floor: a plane whose disparity meets the background's at a horizon row and grows
        down the image to at most ``hi`` on the bottom row (slightly yawed).  It is drawn
        where it is in front of the background, i.e. below the horizon."""
        h = self.cfg.height
        x0, _, x1, _ = self.box
        p, gx, gy = bg
        cx = 0.5 * (x0 + x1)
        horizon = rng.uniform(-0.2, 0.8) * h
        d_horizon = p + gx * cx + gy * horizon
        # Disparity grows by baseline / camera height per row: a tenth to a half pixel for
        # usual rigs.
        fgy = min(rng.uniform(0.05, 0.5), (hi - d_horizon) / max(h - 1 - horizon, 1.0))
        d_bottom = d_horizon + fgy * (h - 1 - horizon)
        fgx = rng.uniform(-0.03, 0.03)
        # Keep the bottom row within hi across everything the views can see.
        room = hi - d_bottom
        reach = abs(fgx) * 0.5 * (x1 - x0)
        if reach > room:
            fgx *= room / reach
        fp = d_horizon - fgx * cx - fgy * horizon
        return float(fp), float(fgx), float(fgy)

    # ------------------------------------------------------------------------- z-buffer

    def _zbuffer(self, view: str, xs: np.ndarray, ys: np.ndarray, windows: list
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The z-buffer over ``[R, C]`` coordinate arrays; layer ``i`` is tested only inside
        ``windows[i]`` (None: nowhere).  Returns (disparity, layer id, u) as :meth:`visible`."""
        best_d = np.full(xs.shape, -np.inf)
        best_id = np.full(xs.shape, -1, dtype=np.int64)
        best_u = np.zeros(xs.shape)
        for i, (layer, win) in enumerate(zip(self.layers, windows)):
            if win is None:
                continue
            x, y = xs[win], ys[win]
            u = x if view == "left" else (x + layer.p + layer.gy * y) / (1.0 - layer.gx)
            d = layer.disparity(u, y)
            closer = d > best_d[win]
            if layer.shape is not None:
                bx0, by0, bx1, by1 = layer.shape.bbox()
                closer &= (u >= bx0) & (u <= bx1) & (y >= by0) & (y <= by1)
                # The exact shape test only where the cheap tests pass.
                idx = np.flatnonzero(closer)
                outside = ~layer.shape.contains(u.ravel()[idx], y.ravel()[idx])
                closer.ravel()[idx[outside]] = False
            np.copyto(best_d[win], d, where=closer)
            np.copyto(best_id[win], i, where=closer)
            np.copyto(best_u[win], u, where=closer)
        return best_d, best_id, best_u

    def _row_window(self, layer: _Layer, height: int) -> Optional[slice]:
        if layer.shape is None:
            return slice(0, height)
        _, by0, _, by1 = layer.shape.bbox()
        # One row of margin either way: the tests inside decide, in floating point.
        r0, r1 = max(0, math.floor(by0) - 1), min(height - 1, math.ceil(by1) + 1)
        return slice(r0, r1 + 1) if r0 <= r1 else None

    def _grid_windows(self, view: str) -> list:
        """Per layer, the window of the pixel grid of ``view`` where it can appear."""
        h, w = self.cfg.height, self.cfg.width
        windows = []
        for layer in self.layers:
            rows = self._row_window(layer, h)
            if rows is None or layer.shape is None:
                windows.append(None if rows is None else (rows, slice(0, w)))
                continue
            bx0, _, bx1, _ = layer.shape.bbox()
            if view == "right":
                # xr = (1 - gx) u - p - gy y over the rows, for u in [bx0, bx1].
                gy_lo = min(layer.gy * (rows.start - 1), layer.gy * rows.stop)
                gy_hi = max(layer.gy * (rows.start - 1), layer.gy * rows.stop)
                bx0 = (1.0 - layer.gx) * bx0 - layer.p - gy_hi
                bx1 = (1.0 - layer.gx) * bx1 - layer.p - gy_lo
            c0, c1 = max(0, math.floor(bx0) - 1), min(w - 1, math.ceil(bx1) + 1)
            windows.append((rows, slice(c0, c1 + 1)) if c0 <= c1 else None)
        return windows

    def visible(self, view: str, x: np.ndarray, y: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Z-buffer one view at real image coordinates.

        Args:
            view: ``"left"`` or ``"right"``.
            x, y: float arrays of one shape ``S`` (pixel coordinates of that view).

        Returns:
            ``(disparity [*S], layer id [*S] int64, u [*S])`` of the visible surface point:
            its disparity (for the right view, the offset to its left-view position,
            ``u = x + d``), the index of its layer in ``self.layers`` and its left-view x.
        """
        if view not in ("left", "right"):
            raise ValueError(f"view must be 'left' or 'right', got {view!r}")
        shape = np.shape(x)
        xf = np.asarray(x, dtype=np.float64).reshape(1, -1)
        yf = np.broadcast_to(np.asarray(y, dtype=np.float64), shape).reshape(1, -1)
        everywhere = (slice(None), slice(None))
        d, ids, u = self._zbuffer(view, xf, yf, [everywhere] * len(self.layers))
        return d.reshape(shape), ids.reshape(shape), u.reshape(shape)

    def render(self, view: str, x: np.ndarray, y: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Colours of one view at real image coordinates ``x, y`` (arrays of shape ``S``).

        Returns ``(rgb [*S, 3] float32 in [0, 1], disparity [*S], layer id [*S])``, the last
        two as in :meth:`visible`.
        """
        disp, ids, u = self.visible(view, x, y)
        yf = np.broadcast_to(np.asarray(y, dtype=np.float64), ids.shape)
        rgb = np.empty((*ids.shape, 3), np.float32)
        for i, layer in enumerate(self.layers):
            sel = ids == i
            if sel.any():
                rgb[sel] = layer.texture(u[sel], yf[sel])
        return rgb, disp, ids

    # ------------------------------------------------------------------------- the pair

    def render_pair(self, rng: np.random.Generator) -> SyntheticPair:
        """Both views on the pixel grid, with photometric effects drawn from ``rng``.

        The same result as :meth:`render` on the two pixel grids, computed faster: each layer
        is z-buffered only in the windows it can reach, and its texels are computed once, over
        the region both views see of it.
        """
        cfg = self.cfg
        h, w = cfg.height, cfg.width
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        win_l = self._grid_windows("left")
        win_r = self._grid_windows("right")
        disp, left_id, _ = self._zbuffer("left", xs, ys, win_l)
        _, right_id, right_u = self._zbuffer("right", xs, ys, win_r)
        # Where does each left pixel land in the right view, and is the same surface seen there?
        xr = xs - disp
        # Rows only: these points are anywhere along them (a layer beyond the left frame's
        # right edge still hides what is behind it from the right view).
        rows = [self._row_window(layer, h) for layer in self.layers]
        rows = [None if r is None else (r, slice(0, w)) for r in rows]
        _, seen_id, _ = self._zbuffer("right", xr, ys, rows)
        nonocc = (seen_id == left_id) & (xr >= 0.0)

        left = np.empty((h, w, 3), np.float32)
        right = np.empty((h, w, 3), np.float32).reshape(-1, 3)
        for i, layer in enumerate(self.layers):
            box_l = _winner_box(left_id, win_l[i], i)
            pts_r = None
            if win_r[i] is not None:
                r, c = np.nonzero(right_id[win_r[i]] == i)
                if r.size:
                    pts_r = r + win_r[i][0].start, c + win_r[i][1].start
            if box_l is None and pts_r is None:
                continue
            # The integer texel region both views read from (right: u and its next texel).
            x_lo, x_hi, y_lo, y_hi = math.inf, -math.inf, math.inf, -math.inf
            if box_l is not None:
                y_lo, y_hi, x_lo, x_hi = box_l
            if pts_r is not None:
                r, c = pts_r
                u = right_u[r, c]
                x_lo, x_hi = min(x_lo, math.floor(u.min())), max(x_hi, math.floor(u.max()) + 1)
                y_lo, y_hi = min(y_lo, int(r.min())), max(y_hi, int(r.max()))
            texels = layer.texture.texels(x_lo, y_lo, x_hi, y_hi)
            if box_l is not None:
                r0, r1, c0, c1 = box_l
                np.copyto(left[r0:r1 + 1, c0:c1 + 1],
                          texels[r0 - y_lo:r1 + 1 - y_lo, c0 - x_lo:c1 + 1 - x_lo],
                          where=(left_id[r0:r1 + 1, c0:c1 + 1] == i)[..., None])
            if pts_r is not None:
                r, c = pts_r
                right[r * w + c] = _bilinear(texels, u - x_lo, (r - y_lo).astype(np.float64))
        right = right.reshape(h, w, 3)
        if cfg.photometric:
            # One brightness per surface and view: glossy surfaces look different from the
            # two viewpoints; most are nearly Lambertian.
            n = len(self.layers)
            glossy = rng.random(n) < 0.3
            gains = np.where(glossy[None], rng.uniform(0.85, 1.15, size=(2, n)),
                             rng.uniform(0.98, 1.02, size=(2, n))).astype(np.float32)
            left = _camera(rng, left, gains[0][left_id], cfg)
            right = _camera(rng, right, gains[1][right_id], cfg)
        return SyntheticPair(left, right, disp.astype(np.float32), nonocc)


def _winner_box(ids: np.ndarray, win: Optional[Window], i: int
                ) -> Optional[tuple[int, int, int, int]]:
    """``(r0, r1, c0, c1)``, the inclusive bounding box of the pixels of layer ``i`` (inside
    its window), or None if it has none."""
    if win is None:
        return None
    mask = ids[win] == i
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(rows[0]) + win[0].start, int(rows[-1]) + win[0].start,
            int(cols[0]) + win[1].start, int(cols[-1]) + win[1].start)


# --------------------------------------------------------------------------------- the camera

def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of float32 ``[H, W, 3]`` (5 taps, edges replicated)."""
    taps = np.exp(-0.5 * (np.arange(-2, 3) / sigma) ** 2)
    taps = (taps / taps.sum()).astype(np.float32)
    for axis in (0, 1):
        n = image.shape[axis]
        pad = [(0, 0)] * 3
        pad[axis] = (2, 2)
        padded = np.pad(image, pad, mode="edge")

        def shifted(k: int) -> np.ndarray:
            index = [slice(None)] * 3
            index[axis] = slice(k, k + n)
            return padded[tuple(index)]

        image = shifted(2) * taps[2]
        for near, far in ((1, 3), (0, 4)):
            pair = shifted(near) + shifted(far)
            pair *= taps[near]
            image += pair
    return image


# The sensor values the tone curve covers (noise and slightly over-exposed surfaces reach
# beyond [0, 1]) and its number of entries: the nearest entry is within a twentieth of an 8-bit
# step of the exact curve.
_SENSOR_RANGE = (-0.2, 1.4)
_TONE_STEPS = 8192


def _camera(rng: np.random.Generator, image: np.ndarray, shading: np.ndarray,
            cfg: SyntheticConfig) -> np.ndarray:
    """One view's camera: per-pixel ``shading`` times vignetting, lens blur, sensor noise (read
    and shot noise, in luminance and per channel), then the response: exposure gain with a
    colour cast, offset, gamma and 8-bit quantisation, in one lookup table per channel.

    image: float32 ``[H, W, 3]`` in [0, 1] (overwritten); shading: float32 ``[H, W]`` (the
    surfaces' own brightness in this view) -> float32 ``[H, W, 3]``, multiples of 1/255.
    """
    h, w = image.shape[:2]
    strength = rng.uniform(0.0, cfg.vignetting)
    cx, cy = rng.uniform(0.35, 0.65) * w, rng.uniform(0.35, 0.65) * h
    radius = 0.5 * math.hypot(w, h)
    r2x = (((np.arange(w) - cx) / radius) ** 2).astype(np.float32)
    r2y = (((np.arange(h) - cy) / radius) ** 2).astype(np.float32)
    shading = shading * (np.float32(1.0) - np.float32(strength) * (r2y[:, None] + r2x[None, :]))
    image *= shading[..., None]
    sigma = rng.uniform(0.0, cfg.max_blur) if rng.random() < 0.7 else 0.0
    if sigma > 0.3:  # below, the outer taps of the kernel vanish: no blur
        image = _blur(image, sigma)
    read, shot = rng.uniform(0.0, cfg.noise_std, size=2).astype(np.float32)
    # Shot noise grows with the signal (the green channel stands for it).
    std = read + shot * np.sqrt(np.clip(image[..., 1:2], 0.0, 1.0))
    # Unit variance: Gaussian in luminance, uniform per channel (cheaper to draw).
    noise = rng.random((h, w, 3), dtype=np.float32)
    noise -= np.float32(0.5)
    noise *= np.float32(0.6 * 2 * math.sqrt(3))
    noise += np.float32(0.8) * rng.standard_normal((h, w, 1), dtype=np.float32)
    noise *= std
    image += noise
    # The response of each channel as a table over sensor values (np.power and np.round are
    # slow); the image becomes the table index.
    gain = rng.uniform(0.8, 1.2) * rng.uniform(0.93, 1.07, size=3)
    offset = rng.uniform(-0.04, 0.04)
    gamma = rng.uniform(0.8, 1.25)
    lo, hi = _SENSOR_RANGE
    sensor = np.linspace(lo, hi, _TONE_STEPS)
    exposed = np.clip(sensor[None, :] * gain[:, None] + offset, 0.0, 1.0)
    tone = (np.floor(exposed ** gamma * 255.0 + 0.5) / 255.0).astype(np.float32).ravel()
    image -= np.float32(lo)
    image *= np.float32((_TONE_STEPS - 1) / (hi - lo))
    image += np.float32(0.5)
    index = image.astype(np.int32)
    np.clip(index, 0, _TONE_STEPS - 1, out=index)
    index += np.arange(0, 3 * _TONE_STEPS, _TONE_STEPS, dtype=np.int32)
    return np.take(tone, index)


def render_pair(seed: int | np.random.Generator | list[int],
                cfg: SyntheticConfig | None = None) -> SyntheticPair:
    """Render one pair; ``seed`` (an int, a list of ints for ``SeedSequence``, or a Generator)
    fixes the scene and the photometric draw completely."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    scene = SyntheticScene(rng, cfg or SyntheticConfig())
    return scene.render_pair(rng)
