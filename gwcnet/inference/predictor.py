"""A stereo network ready for a user's loop: :class:`StereoPredictor` loads (or takes) the model
once, keeps its padded input buffers and its CUDA graphs between calls, and turns each rectified
pair into a :class:`StereoResult`: disparity, the entropy of each pixel (confidence), the
confidence mask and, given a :class:`~gwcnet.data.calib.Calibration`, metric depth and a
coloured point cloud::

    predictor = gwcnet.StereoPredictor(device="cuda", cuda_graphs=True, keep=0.8,
                                       calibration="calib.txt")
    for left, right in frames:                  # numpy, PIL or torch images of any size
        result = predictor(left, right)
        result.points, result.colors            # [N, 3] float32, [N, 3] uint8

Images are prepared exactly as :func:`gwcnet.predict` prepares them (ImageNet normalisation,
zero padding at the top and on the right to a multiple of 16), so the disparity is the same.
With ``lr_check`` the mirrored pair runs in the same batch as the pair (one forward of batch 2).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np
import torch
from PIL import Image
from torch import Tensor, nn

from ..data.calib import Calibration, read_calibration
from ..data.transforms import IMAGENET_MEAN, IMAGENET_STD
from ..device import autocast, resolve_device
from ..model.checkpoint import load_model
from ..model.network import SIZE_MULTIPLE
from ..model.pretrained import DEFAULT_PRETRAINED, available, load_pretrained
from .confidence import DEFAULT_LR_THRESHOLD, entropy_mask, left_right_consistency
from .depth import colors_of, depth_from_disparity, points_from_depth
from .predict import AMP_MODES, check_image_values

__all__ = ["StereoPredictor", "StereoResult"]

ImageInput = Union[np.ndarray, Tensor, Image.Image]
Array = Union[np.ndarray, Tensor]
CalibrationLike = Union[Calibration, str, Path, None]

# Input sizes whose buffers are kept (each two [B, 3, H, W] float32 tensors).
_MAX_BUFFERS = 4


@dataclass
class StereoResult:
    """What :class:`StereoPredictor` gives for one pair; numpy arrays for numpy or PIL input,
    tensors on the predictor's device for tensor input.

    Attributes:
        disparity: float32 ``[H, W]`` disparity of the left view, in pixels.
        entropy: float32 ``[H, W]`` entropy of each pixel's distribution over the disparity
            planes (0 certain, ``log(maxdisp)`` uniform), or None without ``confidence``.
        mask: bool ``[H, W]``: the pixels the confidence mask keeps (``max_entropy`` /
            ``keep``, ``lr_check``); all True without those.
        right_disparity: float32 ``[H, W]`` disparity of the right view (``lr_check``), or None.
        depth: float32 ``[H, W]`` depth in the calibration's unit, NaN where not ``valid``;
            None without a calibration.
        valid: bool ``[H, W]``: finite depth within ``max_depth``, kept by ``mask``; None
            without a calibration.
        points: float32 ``[N, 3]`` (x right, y down, z forward) of the valid pixels in
            row-major order; None without a calibration.
        colors: uint8 ``[N, 3]``: their colours in the left image; None without a calibration.
    """

    disparity: Array
    entropy: Optional[Array] = None
    mask: Optional[Array] = None
    right_disparity: Optional[Array] = None
    depth: Optional[Array] = None
    valid: Optional[Array] = None
    points: Optional[Array] = None
    colors: Optional[Array] = None


def _image(image: ImageInput, name: str) -> Tensor:
    """``[3, H, W]`` uint8 or floating tensor of a PIL image, a numpy ``[H, W, 3]`` / ``[H, W]``
    array or a ``[3, H, W]`` tensor (a view where the input allows)."""
    if isinstance(image, Image.Image):
        image = np.array(image.convert("RGB"))
    if isinstance(image, np.ndarray):
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{name}: numpy images must be [H, W, 3] RGB or [H, W] grey, got "
                             f"shape {image.shape}")
        if not image.flags.writeable:
            image = image.copy()  # torch.from_numpy wants memory it may write
        t = torch.from_numpy(image).permute(2, 0, 1)
    elif isinstance(image, Tensor):
        if image.dim() != 3 or image.shape[0] != 3:
            raise ValueError(f"{name}: tensors must be [3, H, W] RGB, got shape "
                             f"{list(image.shape)}")
        t = image
    else:
        raise TypeError(f"{name}: expected a PIL image, a numpy array or a torch tensor, got "
                        f"{type(image).__name__}")
    if t.shape[1] == 0 or t.shape[2] == 0:
        raise ValueError(f"{name}: the image is empty ({t.shape[2]}x{t.shape[1]})")
    check_image_values(t, name)
    return t


def _calibration(calibration: CalibrationLike) -> Optional[Calibration]:
    """A calibration, read from its file where given a path."""
    if calibration is None or isinstance(calibration, Calibration):
        return calibration
    return read_calibration(calibration)


def _as_uint8(image: Tensor) -> Tensor:
    """``[3, H, W]`` image as uint8 0..255 (floats are rounded)."""
    if image.dtype == torch.uint8:
        return image
    return (image.float() * 255.0).round().clamp(0, 255).to(torch.uint8)


class StereoPredictor:
    """A stereo network that predicts disparity, confidence, depth and points pair after pair.

    Args:
        model: a network (``forward(left, right) -> [..., [B, H, W]]``, as :class:`GwcNet`);
            None: load ``weights``.
        weights: the name of shipped weights (default
            :data:`~gwcnet.model.pretrained.DEFAULT_PRETRAINED`) or a checkpoint file.
        device: where the network runs (default: CUDA if available); the model is moved there.
        amp: None / "none" (float32) or "bf16" (autocast).
        cuda_graphs: replay each input size from a CUDA graph (``model.cuda_graphs``).
        impl: cost-volume operators of a loaded model ("fused" or "reference").
        calibration: the default calibration of every call (a call may pass another): a
            :class:`Calibration` or the path of a file :func:`read_calibration` reads.
        confidence: compute each pixel's entropy (needs ``model.disparity_and_entropy``, as
            GwcNet has); default: where the model can.  Implied by ``max_entropy`` and
            ``keep``.
        max_entropy: mask out pixels whose entropy exceeds it.
        keep: mask out all but this share in (0, 1] of the pixels, those of lowest entropy.
        lr_check: mask out pixels failing the left-right check (the mirrored pair runs in the
            same batch: about twice the work).
        lr_threshold: the left-right check's tolerance in pixels.
        max_depth: depths beyond it (calibration's unit) are invalid.

    The settings are attributes of the same names, and may be changed between calls.
    """

    def __init__(self, model: Optional[nn.Module] = None, *,
                 weights: Union[str, Path, None] = None,
                 device: Union[str, torch.device, None] = None, amp: Optional[str] = None,
                 cuda_graphs: bool = False, impl: str = "fused",
                 calibration: CalibrationLike = None, confidence: Optional[bool] = None,
                 max_entropy: Optional[float] = None, keep: Optional[float] = None,
                 lr_check: bool = False, lr_threshold: float = DEFAULT_LR_THRESHOLD,
                 max_depth: Optional[float] = None):
        self.device = (resolve_device(None, "device") if device is None
                       else resolve_device(str(device), "device"))
        autocast(amp, self.device, AMP_MODES)  # reject a bad amp value before loading
        if model is not None and weights is not None:
            raise ValueError("give model or weights, not both")
        if model is None:
            model = self._load(weights, impl)
        self.model = model.to(self.device).eval()
        if cuda_graphs:
            self.model.cuda_graphs = True
        self.amp = amp
        self.calibration = _calibration(calibration)
        self.confidence = confidence
        self.max_entropy = max_entropy
        self.keep = keep
        self.lr_check = lr_check
        self.lr_threshold = lr_threshold
        self.max_depth = max_depth
        self._buffers: "OrderedDict[tuple, Tuple[Tensor, Tensor]]" = OrderedDict()
        self._mean = torch.tensor(IMAGENET_MEAN, device=self.device).view(3, 1, 1)
        self._std = torch.tensor(IMAGENET_STD, device=self.device).view(3, 1, 1)

    def _load(self, weights: Union[str, Path, None], impl: str) -> nn.Module:
        name = DEFAULT_PRETRAINED if weights is None else str(weights)
        if weights is None or (isinstance(weights, str) and name in available()):
            return load_pretrained(name, impl=impl, map_location=self.device)
        return load_model(weights, impl=impl, map_location=self.device)

    def __repr__(self) -> str:
        name = getattr(self.model, "name", type(self.model).__name__)
        return f"StereoPredictor({name}, device={self.device}, amp={self.amp!r})"

    def _wants_entropy(self) -> bool:
        has = hasattr(self.model, "disparity_and_entropy")
        wanted = (self.confidence if self.confidence is not None else has) or (
            self.max_entropy is not None or self.keep is not None)
        if wanted and not has:
            raise ValueError(f"confidence needs a model with disparity_and_entropy (a GwcNet), "
                             f"not a {type(self.model).__name__}")
        return bool(wanted)

    def _inputs(self, batch: int, height: int, width: int) -> Tuple[Tensor, Tensor]:
        """The zero-padded ``[batch, 3, H', W']`` left and right buffers of this size."""
        key = (batch, height, width)
        buffers = self._buffers.get(key)
        if buffers is None:
            shape = (batch, 3, -(-height // SIZE_MULTIPLE) * SIZE_MULTIPLE,
                     -(-width // SIZE_MULTIPLE) * SIZE_MULTIPLE)
            # Only the image region is written each call: the padding stays 0, the value of
            # the normalised padding in the authors' test code.
            buffers = (torch.zeros(shape, device=self.device),
                       torch.zeros(shape, device=self.device))
            self._buffers[key] = buffers
            while len(self._buffers) > _MAX_BUFFERS:
                self._buffers.popitem(last=False)
        else:
            self._buffers.move_to_end(key)
        return buffers

    def _fill(self, dst: Tensor, image: Tensor) -> None:
        """Normalise ``image`` [3, h, w] into the bottom-left of ``dst`` [3, H', W'], in the
        order of operations of :func:`gwcnet.predict` (so the same values)."""
        h, w = image.shape[-2:]
        region = dst[:, dst.shape[1] - h:, :w]
        region.copy_(image)
        if image.dtype == torch.uint8:
            region.div_(255.0)
        region.sub_(self._mean).div_(self._std)

    def __call__(self, left: ImageInput, right: ImageInput,
                 calibration: CalibrationLike = None) -> StereoResult:
        """Predict one rectified pair.

        Args:
            left, right: RGB images of one size (any): PIL images, numpy ``[H, W, 3]`` (or grey
                ``[H, W]``) or tensors ``[3, H, W]``; uint8 0..255 or float 0..1.
            calibration: the pair's calibration, or its file (default: the predictor's); with
                one, the result has depth and points.

        Returns:
            a :class:`StereoResult` (numpy arrays, or tensors on the device for tensor input).
        """
        as_numpy = not isinstance(left, Tensor)
        lt, rt = _image(left, "left"), _image(right, "right")
        if lt.shape != rt.shape:
            raise ValueError(f"left and right must have the same size, got "
                             f"{lt.shape[2]}x{lt.shape[1]} and {rt.shape[2]}x{rt.shape[1]}")
        calib = _calibration(calibration) if calibration is not None else self.calibration
        h, w = lt.shape[-2:]
        if calib is not None:
            calib.check_size(h, w, "the left image")
        entropy_wanted = self._wants_entropy()
        lbuf, rbuf = self._inputs(2 if self.lr_check else 1, h, w)
        self._fill(lbuf[0], lt)
        self._fill(rbuf[0], rt)
        if self.lr_check:
            # The mirrored pair: the flipped right view as the left one, and back.
            self._fill(lbuf[1], rt.flip(-1))
            self._fill(rbuf[1], lt.flip(-1))
        top = lbuf.shape[2] - h
        with torch.no_grad(), autocast(self.amp, self.device, AMP_MODES):
            if entropy_wanted:
                disp, entropy = self.model.disparity_and_entropy(lbuf, rbuf)
            else:
                disp, entropy = self.model(lbuf, rbuf)[-1], None
        disp = disp[:, top:, :w].float()
        result = StereoResult(disparity=disp[0].contiguous())
        mask = torch.ones((h, w), dtype=torch.bool, device=disp.device)
        if entropy is not None:
            result.entropy = entropy[0, top:, :w].float().contiguous()
            if self.max_entropy is not None or self.keep is not None:
                mask &= entropy_mask(result.entropy, self.max_entropy, self.keep)
        if self.lr_check:
            result.right_disparity = disp[1].flip(-1).contiguous()
            mask &= left_right_consistency(result.disparity, result.right_disparity,
                                           self.lr_threshold)
        result.mask = mask
        if calib is not None:
            depth, valid = depth_from_disparity(result.disparity, calib, mask, self.max_depth)
            result.depth, result.valid = depth, valid
            result.points = points_from_depth(depth, calib, valid)
            result.colors = colors_of(_as_uint8(lt).to(valid.device), valid)
        if as_numpy:
            for field in ("disparity", "entropy", "mask", "right_disparity", "depth", "valid",
                          "points", "colors"):
                value = getattr(result, field)
                if value is not None:
                    setattr(result, field, value.cpu().numpy())
        return result
