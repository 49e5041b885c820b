"""Inference on a pair: :func:`predict` (the Python API) and :func:`write_prediction`.

:func:`predict` prepares images exactly as the authors' test code does: ``[0, 1]`` RGB, ImageNet
normalisation, then zero padding of the *normalised* image at the top and on the right up to a
multiple of 16 (their KITTI test set pads with ``np.lib.pad(..., mode="constant")`` the same
way); the network runs in eval mode under ``torch.no_grad`` and the output is cropped back to
the input size.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..data.io import write_kitti_disparity, write_pfm
from ..data.transforms import normalize
from ..device import autocast
from ..model.network import SIZE_MULTIPLE
from .visualize import write_disparity_image, write_error_image

__all__ = ["AMP_MODES", "OUTPUTS", "predict", "check_image_values", "write_prediction"]

AMP_MODES = ("none", "bf16")

ImageLike = Union[np.ndarray, Tensor]


def _to_unit_batch(image: ImageLike, name: str, device: torch.device) -> Tuple[Tensor, bool]:
    """An image (batch) as float32 ``[B, 3, H, W]`` in ``[0, 1]`` on ``device``.

    Accepts numpy ``[H, W, 3]`` / ``[B, H, W, 3]`` or tensors ``[3, H, W]`` / ``[B, 3, H, W]``,
    uint8 (0..255) or floating point (0..1).  Returns the batch and whether the input had a
    batch dimension.
    """
    if isinstance(image, np.ndarray):
        if image.ndim not in (3, 4) or image.shape[-1] != 3:
            raise ValueError(f"{name}: numpy images must be [H, W, 3] or [B, H, W, 3] RGB, got "
                             f"shape {image.shape}")
        batched = image.ndim == 4
        t = torch.tensor(image, device=device)  # a copy: the input may be read-only
        t = t.permute(0, 3, 1, 2) if batched else t.permute(2, 0, 1)
    elif isinstance(image, Tensor):
        if image.dim() not in (3, 4) or image.shape[-3] != 3:
            raise ValueError(f"{name}: tensors must be [3, H, W] or [B, 3, H, W] RGB, got shape "
                             f"{list(image.shape)}")
        batched = image.dim() == 4
        t = image.to(device)
    else:
        raise TypeError(f"{name}: expected a numpy array or a torch tensor, got "
                        f"{type(image).__name__}")
    if not batched:
        t = t.unsqueeze(0)
    if t.numel() == 0:
        raise ValueError(f"{name}: the image is empty (shape {list(image.shape)})")
    if t.dtype.is_floating_point:
        t = t.float()  # the range is judged in float32, the type the network gets
    check_image_values(t, name)
    return (t.float() / 255.0 if t.dtype == torch.uint8 else t), batched


def check_image_values(image: Tensor, name: str) -> None:
    """Refuse an image (tensor of any shape) that is neither uint8 (0..255) nor floating point
    in [0, 1].

    Raises:
        TypeError: another dtype.
        ValueError: floating-point values outside [0, 1] (the message names ``name``).
    """
    if image.dtype == torch.uint8:
        return
    if not image.dtype.is_floating_point:
        raise TypeError(f"{name}: images must be uint8 (0..255) or floating point (0..1), got "
                        f"{image.dtype}")
    lo, hi = torch.aminmax(image)
    # A 0..255 float image would be silently mis-normalised: refuse it instead.
    if not (0.0 <= float(lo) and float(hi) <= 1.0):
        raise ValueError(f"{name}: floating-point images must lie in [0, 1], got values in "
                         f"[{float(lo):g}, {float(hi):g}] (pass uint8 for 0..255 data)")


def _normalise_and_pad(images: Tensor) -> Tuple[Tensor, int]:
    """ImageNet-normalise ``[B, 3, H, W]`` and zero-pad top and right to multiples of 16.

    Returns the padded batch and the number of rows added at the top.
    """
    h, w = images.shape[-2:]
    top = -h % SIZE_MULTIPLE
    right = -w % SIZE_MULTIPLE
    # F.pad order: (left, right, top, bottom) of the last two dimensions.
    return F.pad(normalize(images), (0, right, top, 0), mode="constant", value=0.0), top


def _model_device(model: nn.Module) -> torch.device:
    param = next(model.parameters(), None)
    return param.device if param is not None else torch.device("cpu")


def predict(model: nn.Module, left: ImageLike, right: ImageLike,
            device: Union[str, torch.device, None] = None,
            amp: Optional[str] = None) -> ImageLike:
    """Disparity of the left view of a rectified stereo pair.

    Args:
        model: a GwcNet (any module with the same ``forward(left, right) -> [.., [B, H, W]]``).
        left, right: the same shape; numpy ``[H, W, 3]`` / ``[B, H, W, 3]`` or tensors
            ``[3, H, W]`` / ``[B, 3, H, W]``; RGB, uint8 0..255 or float 0..1; any H, W.
        device: where to run; default the model's device.  A different device moves the model
            there (in place, as ``model.to`` does).
        amp: ``None``/"none" (float32) or "bf16" (``torch.autocast`` with bfloat16).

    Returns:
        float32 disparity ``[H, W]`` (or ``[B, H, W]`` for batched input) in pixels of the left
        image: a numpy array for numpy input, else a tensor on the compute device.  The model's
        train/eval mode is restored afterwards.
    """
    if device is None:
        dev = _model_device(model)
    else:
        dev = torch.device(device)
        model.to(dev)
    autocast(amp, dev, AMP_MODES)  # reject a bad amp value before any work
    left_t, batched = _to_unit_batch(left, "left", dev)
    right_t, _ = _to_unit_batch(right, "right", dev)
    if left_t.shape != right_t.shape:
        raise ValueError(f"left and right must have the same shape, got {tuple(left.shape)} and "
                         f"{tuple(right.shape)}")
    h, w = left_t.shape[-2:]
    left_p, top = _normalise_and_pad(left_t)
    right_p, _ = _normalise_and_pad(right_t)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad(), autocast(amp, dev, AMP_MODES):
            disp = model(left_p, right_p)[-1]
    finally:
        model.train(was_training)
    disp = disp[:, top:top + h, :w].float()
    if not batched:
        disp = disp[0]
    if isinstance(left, np.ndarray):
        return disp.cpu().numpy()
    return disp


# What write_prediction can write, by name (``gwcnet predict --outputs``): the float PFM, the
# KITTI 16-bit PNG, the colour picture and, with ground truth, the error map.
OUTPUTS = ("pfm", "png", "color", "error")


def write_prediction(out_dir: Path, stem: str, disp: np.ndarray,
                     gt: Optional[np.ndarray] = None, gt_valid: Optional[np.ndarray] = None,
                     vmax: Optional[float] = None,
                     outputs: Sequence[str] = OUTPUTS) -> List[Path]:
    """Write ``{stem}_disp.pfm`` (float), ``{stem}_disp.png`` (KITTI 16-bit) and
    ``{stem}_color.png`` (colour map with bar, range ``[0, vmax]``, default the largest
    disparity) into ``out_dir``; with ground truth (``[H, W]`` and its validity mask) also
    ``{stem}_error.png``.  ``outputs`` names those to write (of :data:`OUTPUTS`).  Returns
    the paths written."""
    unknown = set(outputs) - set(OUTPUTS)
    if unknown:
        raise ValueError(f"outputs must be among {', '.join(OUTPUTS)}; got {sorted(unknown)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    if "pfm" in outputs:
        paths.append(out_dir / f"{stem}_disp.pfm")
        write_pfm(paths[-1], disp)
    if "png" in outputs:
        paths.append(out_dir / f"{stem}_disp.png")
        write_kitti_disparity(paths[-1], disp)
    if "color" in outputs:
        paths.append(out_dir / f"{stem}_color.png")
        write_disparity_image(paths[-1], disp, vmax=vmax)
    if gt is not None and "error" in outputs:
        paths.append(out_dir / f"{stem}_error.png")
        write_error_image(paths[-1], disp, gt, gt_valid)
    return paths
