"""Training augmentations and test-time protocols for stereo samples.

A *sample* is a dict with (at least)

* ``"left"``, ``"right"``: float32 ``[3, H, W]`` RGB, in ``[0, 1]`` until :class:`Normalize`
  (ImageNet mean/std) runs;
* ``"disp"``: float32 ``[H, W]`` left-view disparity in pixels, 0 where unknown, and
  ``"valid"``: bool ``[H, W]`` (both absent for test sets without ground truth).

Every transform is called as ``t(sample, rng)`` with a ``numpy.random.Generator`` and returns
the new sample; transforms that add padding record it as ``"pad"``: int64 ``[4]`` tensor
``(top, bottom, left, right)``, so that predictions can be cropped back to the input size.
Randomness comes only from ``rng``: a sample's augmentation is a pure function of its seed.

:func:`train_transform` builds the paper's pipeline (random 256x512 crop, normalisation) plus
the optional augmentations; :func:`eval_transform` the authors' test protocols.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ..model.network import SIZE_MULTIPLE

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "PROTOCOLS",
    "Compose",
    "RandomScale",
    "RandomCrop",
    "ColorJitter",
    "RandomEraser",
    "Normalize",
    "CropBottomRight",
    "PadTopRight",
    "PadToMultiple",
    "normalize",
    "denormalize",
    "parse_size",
    "train_transform",
    "eval_transform",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Test protocols of the authors: Scene Flow is cropped to its bottom-right 960x512, KITTI is
# padded on the top and right to 1248x384; "pad16" pads any size to the next multiple of 16.
PROTOCOLS = ("sceneflow", "kitti", "pad16", "none")

Sample = dict
Transform = Callable[[Sample, np.random.Generator], Sample]


def _stats(like: Tensor, values: Sequence[float]) -> Tensor:
    return torch.tensor(values, dtype=like.dtype, device=like.device).view(-1, 1, 1)


def normalize(image: Tensor) -> Tensor:
    """``[3, H, W]`` (or ``[B, 3, H, W]``) RGB in [0, 1] -> ImageNet-normalised."""
    return (image - _stats(image, IMAGENET_MEAN)) / _stats(image, IMAGENET_STD)


def denormalize(image: Tensor) -> Tensor:
    """Inverse of :func:`normalize`, clipped to [0, 1] (for display)."""
    return (image * _stats(image, IMAGENET_STD) + _stats(image, IMAGENET_MEAN)).clamp(0.0, 1.0)


def parse_size(text: str, name: str = "size") -> tuple[int, int]:
    """Parse ``"HxW"`` (e.g. ``"256x512"``) into ``(H, W)`` positive ints."""
    parts = text.lower().split("x")
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"{name} must be HEIGHTxWIDTH such as 256x512, got {text!r}") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"{name} must be positive, got {text!r}")
    return h, w


class Compose:
    """Apply transforms in order."""

    def __init__(self, transforms: Sequence[Transform]):
        self.transforms = list(transforms)

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        for t in self.transforms:
            sample = t(sample, rng)
        return sample

    def __repr__(self) -> str:
        return "Compose(" + ", ".join(type(t).__name__ for t in self.transforms) + ")"


def _has_gt(sample: Sample) -> bool:
    return "disp" in sample


def _pad(sample: Sample, top: int, bottom: int, left: int, right: int) -> Sample:
    """Zero-pad images, disparity (0) and validity (False); accumulate ``"pad"``."""
    if top == bottom == left == right == 0:
        return sample
    out = dict(sample)
    spec = (left, right, top, bottom)
    out["left"] = F.pad(sample["left"], spec)
    out["right"] = F.pad(sample["right"], spec)
    if _has_gt(sample):
        out["disp"] = F.pad(sample["disp"], spec)
        out["valid"] = F.pad(sample["valid"], spec)
    previous = sample.get("pad", torch.zeros(4, dtype=torch.int64))
    out["pad"] = previous + torch.tensor([top, bottom, left, right], dtype=torch.int64)
    return out


def _crop(sample: Sample, y0: int, x0: int, h: int, w: int) -> Sample:
    out = dict(sample)
    for key in ("left", "right"):
        out[key] = sample[key][:, y0:y0 + h, x0:x0 + w]
    if _has_gt(sample):
        out["disp"] = sample["disp"][y0:y0 + h, x0:x0 + w]
        out["valid"] = sample["valid"][y0:y0 + h, x0:x0 + w]
    return out


class RandomScale:
    """Resize by a factor drawn log-uniformly from ``[min_scale, max_scale]`` (with
    probability ``prob``); disparities are multiplied by the factor.

    Images are resampled bilinearly (antialiased when shrinking).  Ground truth is resampled by
    nearest neighbour, which keeps sparse (KITTI) maps sparse and never blends the disparities
    of a foreground and a background surface into a value neither has.
    """

    def __init__(self, min_scale: float, max_scale: float, prob: float = 1.0):
        if not 0 < min_scale <= max_scale:
            raise ValueError(f"RandomScale: need 0 < min_scale <= max_scale, got "
                             f"{min_scale}, {max_scale}")
        self.min_scale, self.max_scale, self.prob = min_scale, max_scale, prob

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        if rng.random() >= self.prob:
            return sample
        s = math.exp(rng.uniform(math.log(self.min_scale), math.log(self.max_scale)))
        h, w = sample["left"].shape[-2:]
        nh, nw = max(1, round(h * s)), max(1, round(w * s))
        out = dict(sample)
        images = torch.stack([sample["left"], sample["right"]])
        images = F.interpolate(images, size=(nh, nw), mode="bilinear", align_corners=False,
                               antialias=nw < w)
        out["left"], out["right"] = images[0].clamp(0.0, 1.0), images[1].clamp(0.0, 1.0)
        if _has_gt(sample):
            # Nearest source pixel of target pixel i: round((i + 0.5) * h / nh - 0.5).
            ys = ((torch.arange(nh) + 0.5) * (h / nh)).long().clamp(max=h - 1)
            xs = ((torch.arange(nw) + 0.5) * (w / nw)).long().clamp(max=w - 1)
            valid = sample["valid"][ys][:, xs]
            out["valid"] = valid
            out["disp"] = torch.where(valid, sample["disp"][ys][:, xs] * (nw / w), 0.0)
        return out


class RandomCrop:
    """Random ``height x width`` window (the paper: 256x512).  A smaller sample is first
    zero-padded at the bottom/right (padding is invalid ground truth)."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        h, w = sample["left"].shape[-2:]
        sample = dict(_pad(sample, 0, max(0, self.height - h), 0, max(0, self.width - w)))
        # Padding under a random crop is not meant to be undone; dropping the record also keeps
        # every training sample's keys alike for batching.
        sample.pop("pad", None)
        h, w = sample["left"].shape[-2:]
        y0 = int(rng.integers(0, h - self.height + 1))
        x0 = int(rng.integers(0, w - self.width + 1))
        return _crop(sample, y0, x0, self.height, self.width)


_LUMA = (0.299, 0.587, 0.114)


class ColorJitter:
    """Photometric jitter: brightness, contrast, saturation (factors in ``1 +- amount``) and
    gamma (in ``gamma``).

    Both views get the same draw, except with probability ``asymmetric_prob`` where the right
    view gets its own (asymmetric augmentation: real rigs differ in exposure and colour).
    """

    def __init__(self, brightness: float = 0.4, contrast: float = 0.4, saturation: float = 0.4,
                 gamma: tuple[float, float] = (0.8, 1.2), asymmetric_prob: float = 0.0):
        for name, value in (("brightness", brightness), ("contrast", contrast),
                            ("saturation", saturation)):
            if not 0.0 <= value < 1.0:
                raise ValueError(f"ColorJitter: {name} must be in [0, 1), got {value}")
        if not 0 < gamma[0] <= gamma[1]:
            raise ValueError(f"ColorJitter: gamma must be (lo, hi) with 0 < lo <= hi, got {gamma}")
        self.brightness, self.contrast, self.saturation = brightness, contrast, saturation
        self.gamma = gamma
        self.asymmetric_prob = asymmetric_prob

    def _draw(self, rng: np.random.Generator) -> tuple[float, float, float, float]:
        return (rng.uniform(1 - self.brightness, 1 + self.brightness),
                rng.uniform(1 - self.contrast, 1 + self.contrast),
                rng.uniform(1 - self.saturation, 1 + self.saturation),
                rng.uniform(*self.gamma))

    @staticmethod
    def _apply(image: Tensor, params: tuple[float, float, float, float]) -> Tensor:
        brightness, contrast, saturation, gamma = params
        luma = _stats(image, _LUMA)
        out = image * brightness
        mean = (out * luma).sum(0).mean()
        out = (out - mean) * contrast + mean
        gray = (out * luma).sum(0, keepdim=True)
        out = gray + (out - gray) * saturation
        return out.clamp(0.0, 1.0).pow(gamma)

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        params = self._draw(rng)
        right_params = self._draw(rng) if rng.random() < self.asymmetric_prob else params
        out = dict(sample)
        out["left"] = self._apply(sample["left"], params)
        out["right"] = self._apply(sample["right"], right_params)
        return out


class RandomEraser:
    """With probability ``prob``, paint 1..``max_count`` rectangles of side ``size`` (pixels,
    ``(lo, hi)``) in the *right* image with its mean colour: simulated occlusions that force
    the network to infer disparity from context.  Ground truth is unchanged."""

    def __init__(self, prob: float = 0.5, max_count: int = 2, size: tuple[int, int] = (50, 100)):
        if max_count < 1 or not 0 < size[0] <= size[1]:
            raise ValueError(f"RandomEraser: need max_count >= 1 and 0 < size[0] <= size[1], "
                             f"got max_count={max_count}, size={size}")
        self.prob, self.max_count, self.size = prob, max_count, size

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        if rng.random() >= self.prob:
            return sample
        right = sample["right"].clone()
        h, w = right.shape[-2:]
        mean = right.mean(dim=(1, 2), keepdim=True)
        for _ in range(int(rng.integers(1, self.max_count + 1))):
            eh = min(h, int(rng.integers(self.size[0], self.size[1] + 1)))
            ew = min(w, int(rng.integers(self.size[0], self.size[1] + 1)))
            y0 = int(rng.integers(0, h - eh + 1))
            x0 = int(rng.integers(0, w - ew + 1))
            right[:, y0:y0 + eh, x0:x0 + ew] = mean
        out = dict(sample)
        out["right"] = right
        return out


class Normalize:
    """ImageNet mean/std normalisation of both images."""

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        out = dict(sample)
        out["left"] = normalize(sample["left"])
        out["right"] = normalize(sample["right"])
        return out


class CropBottomRight:
    """The bottom-right ``height x width`` window (the authors' Scene Flow test: 512x960)."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        h, w = sample["left"].shape[-2:]
        if h < self.height or w < self.width:
            raise ValueError(f"CropBottomRight({self.height}x{self.width}): image "
                             f"{sample.get('name', '')!r} is only {h}x{w}")
        return _crop(sample, h - self.height, w - self.width, self.height, self.width)


class PadTopRight:
    """Zero-pad on the top and right to ``height x width`` (the authors' KITTI test:
    384x1248).  Run after :class:`Normalize`, as the authors do, so padding is 0 after
    normalisation."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        h, w = sample["left"].shape[-2:]
        if h > self.height or w > self.width:
            raise ValueError(f"PadTopRight({self.height}x{self.width}): image "
                             f"{sample.get('name', '')!r} is larger, {h}x{w}")
        return _pad(sample, self.height - h, 0, 0, self.width - w)


class PadToMultiple:
    """Zero-pad on the top and right to the next multiple of ``multiple`` (any input size)."""

    def __init__(self, multiple: int = SIZE_MULTIPLE):
        self.multiple = multiple

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        h, w = sample["left"].shape[-2:]
        return _pad(sample, -h % self.multiple, 0, 0, -w % self.multiple)


def train_transform(crop: tuple[int, int] = (256, 512), color_jitter: bool = False,
                    asymmetric: float = 0.0, eraser: float = 0.0,
                    scale: tuple[float, float] | None = None) -> Compose:
    """The training pipeline.

    Args:
        crop: ``(H, W)`` random crop, multiples of 16 (the paper: 256x512).
        color_jitter: add :class:`ColorJitter` (symmetric unless ``asymmetric`` > 0).
        asymmetric: probability that the right view gets its own colour jitter (turns the jitter
            on by itself).
        eraser: probability of :class:`RandomEraser` on the right view (0 = off).
        scale: ``(min, max)`` factors of :class:`RandomScale`, or None (off).

    The order is scale, crop, colour, eraser, normalisation: photometric work is done on the
    crop only.
    """
    h, w = crop
    if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE:
        raise ValueError(f"crop must be multiples of {SIZE_MULTIPLE} (the network's stride), "
                         f"got {h}x{w}")
    steps: list[Transform] = []
    if scale is not None:
        steps.append(RandomScale(*scale))
    steps.append(RandomCrop(h, w))
    if color_jitter or asymmetric > 0:
        steps.append(ColorJitter(asymmetric_prob=asymmetric))
    if eraser > 0:
        # Rectangles of 50-100 px on a 256x512 crop; scaled with the crop so the occluded
        # fraction stays comparable.
        f = min(h / 256, w / 512)
        steps.append(RandomEraser(eraser, size=(max(1, round(50 * f)), max(1, round(100 * f)))))
    steps.append(Normalize())
    return Compose(steps)


def eval_transform(protocol: str, size: tuple[int, int] | None = None) -> Compose:
    """The evaluation pipeline of a protocol (see :data:`PROTOCOLS`).

    ``"sceneflow"``: normalise, crop the bottom-right ``size`` (default 512x960);
    ``"kitti"``: normalise, pad top/right to ``size`` (default 384x1248);
    ``"pad16"``: normalise, pad top/right to multiples of 16;
    ``"none"``: normalise only (the size must already suit the network).
    """
    if protocol == "sceneflow":
        return Compose([Normalize(), CropBottomRight(*(size or (512, 960)))])
    if protocol == "kitti":
        return Compose([Normalize(), PadTopRight(*(size or (384, 1248)))])
    if protocol == "pad16":
        return Compose([Normalize(), PadToMultiple(SIZE_MULTIPLE)])
    if protocol == "none":
        return Compose([Normalize()])
    raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
