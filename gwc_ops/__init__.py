"""gwc_ops: fused cost-volume operators of GwcNet (CVPR 2019) as registered torch ops.

Public API (all differentiable with respect to every tensor argument):

``gwc_volume(left, right, max_disp, num_groups)``
    [B, C, H, W] x 2 -> [B, G, max_disp, H, W], group-wise correlation (mean over the C/G
    channels of each group of ``left[..., x] * right[..., x - d]``; 0 where x < d).
``concat_volume(left, right, max_disp)``
    [B, C, H, W] x 2 -> [B, 2C, max_disp, H, W], the concatenation volume.
``soft_argmin(cost)``
    [B, D, H, W] -> [B, H, W], ``sum_k k * softmax(cost, dim=1)[k]``.
``cost_volume(gwc_left, gwc_right, concat_left, concat_right, max_disp, num_groups)``
    GwcNet-gc's combined volume [B, G + 2 Cc, max_disp, H, W] in one pass.
``upsample_soft_argmin(cost, max_disp, size, return_entropy=False)``
    [B, 1, D', H', W'] -> [B, H, W]: trilinear upsampling to (max_disp, H, W), softmax and
    soft-argmin without storing the upsampled volume.

``gwc_ops.reference`` holds the same formulas in plain PyTorch; ``gwc_ops.onnx`` their
translations to standard ONNX operators, for ``torch.onnx.export(..., dynamo=True)``.
"""

from __future__ import annotations

from typing import Sequence, Tuple, Union

import torch
from torch import Tensor

from . import _C  # noqa: F401  (loads the compiled library, which registers torch.ops.gwc_ops)
from . import _meta  # noqa: F401  (fake kernels for torch.compile / opcheck)
from . import onnx  # light: onnx / onnxscript are imported by onnx.translation_table() only
from . import reference
from ._build_info import build_info

__all__ = [
    "gwc_volume",
    "concat_volume",
    "cost_volume",
    "soft_argmin",
    "upsample_soft_argmin",
    "build_info",
    "onnx",
    "reference",
]
__version__ = "0.1.0"


def gwc_volume(left: Tensor, right: Tensor, max_disp: int, num_groups: int) -> Tensor:
    """Group-wise correlation volume.

    Args:
        left, right: [B, C, H, W] feature maps (same shape, dtype and device).
        max_disp: number of disparity planes D >= 1 (may exceed W).
        num_groups: G >= 1, dividing C; group g holds channels g*C/G .. (g+1)*C/G - 1.

    Returns:
        [B, G, D, H, W]: ``out[b,g,d,y,x] = mean_{c in g} left[b,c,y,x] * right[b,c,y,x-d]``
        for x >= d, exactly 0 for x < d.
    """
    return torch.ops.gwc_ops.gwc_volume(left, right, max_disp, num_groups)


def concat_volume(left: Tensor, right: Tensor, max_disp: int) -> Tensor:
    """Concatenation volume.

    Args:
        left, right: [B, C, H, W] feature maps.
        max_disp: number of disparity planes D >= 1.

    Returns:
        [B, 2C, D, H, W]: ``out[:, :C, d, :, x] = left[..., x]`` and
        ``out[:, C:, d, :, x] = right[..., x - d]`` for x >= d, 0 for x < d.
    """
    return torch.ops.gwc_ops.concat_volume(left, right, max_disp)


def soft_argmin(cost: Tensor) -> Tensor:
    """Soft-argmin disparity regression (numerically stable).

    Args:
        cost: [B, D, H, W] matching scores (higher = more likely).

    Returns:
        [B, H, W]: ``sum_k k * softmax(cost, dim=1)[k]``, k = 0 .. D-1.
    """
    return torch.ops.gwc_ops.soft_argmin(cost)


def cost_volume(
    gwc_left: Tensor,
    gwc_right: Tensor,
    concat_left: Tensor,
    concat_right: Tensor,
    max_disp: int,
    num_groups: int,
) -> Tensor:
    """GwcNet-gc's cost volume in one pass: no torch.cat of the two volumes.

    Args:
        gwc_left, gwc_right: [B, C, H, W] features of the group-wise correlation.
        concat_left, concat_right: [B, Cc, H, W] features of the concatenation volume (same
            B, H, W, dtype and device).
        max_disp: number of disparity planes D >= 1.
        num_groups: G >= 1, dividing C.

    Returns:
        [B, G + 2 Cc, D, H, W]: channels [0, G) are ``gwc_volume(gwc_left, gwc_right, D, G)``,
        [G, G + Cc) the left and [G + Cc, G + 2 Cc) the right half of
        ``concat_volume(concat_left, concat_right, D)``.
    """
    return torch.ops.gwc_ops.cost_volume(
        gwc_left, gwc_right, concat_left, concat_right, max_disp, num_groups
    )


def upsample_soft_argmin(
    cost: Tensor, max_disp: int, size: Sequence[int], return_entropy: bool = False
) -> Union[Tensor, Tuple[Tensor, Tensor]]:
    """Fused disparity head: trilinear upsampling, softmax over disparity and soft-argmin.

    Equal (to rounding) to ``soft_argmin(F.interpolate(cost, [max_disp, H, W],
    mode="trilinear", align_corners=False).squeeze(1))``, but the [B, max_disp, H, W] volume
    is never stored: the forward interpolates on the fly inside an online softmax and keeps
    two float32 values per pixel for the backward, which recomputes the rest.

    Args:
        cost: [B, 1, D', H', W'] or [B, D', H', W'] low-resolution matching scores (higher =
            more likely), D', H', W' >= 1; B may be 0.
        max_disp: D >= 1, disparity planes after upsampling.
        size: (H, W) >= 1 of the output.
        return_entropy: also return the entropy ``-sum_k p_k log p_k`` of each pixel's
            softmax, from the same pass (0 for a certain pixel, log D for a uniform one;
            a confidence measure, not differentiable).

    Returns:
        [B, H, W] disparity ``sum_k k * p_k`` in the cost's dtype, or (disparity, entropy).
    """
    if torch.jit.is_tracing():
        return _traced_upsample_soft_argmin(cost, max_disp, size, return_entropy)
    size = list(size)
    if return_entropy:
        return torch.ops.gwc_ops.upsample_soft_argmin_entropy(cost, max_disp, size)
    return torch.ops.gwc_ops.upsample_soft_argmin(cost, max_disp, size)


_SCRIPTED_HEADS: dict = {}


def _traced_upsample_soft_argmin(cost: Tensor, max_disp: int, size: Sequence, return_entropy: bool):
    """upsample_soft_argmin under torch.jit.trace, with the output size kept dynamic.

    The tracer cannot record a ``SymInt[]`` argument whose elements are traced sizes (it
    stops on an internal assert), and turning them into Python ints would freeze the image
    size into the trace.  A scripted function that receives the sizes as tensors and converts
    them itself is recorded as a call instead, so the traced module follows the size of its
    input.  Scripted on first use: importing gwc_ops compiles nothing.
    """
    if return_entropy not in _SCRIPTED_HEADS:
        if return_entropy:

            def head(cost: Tensor, max_disp: int, height: Tensor, width: Tensor):
                return torch.ops.gwc_ops.upsample_soft_argmin_entropy(
                    cost, max_disp, [int(height), int(width)]
                )

        else:

            def head(cost: Tensor, max_disp: int, height: Tensor, width: Tensor):
                return torch.ops.gwc_ops.upsample_soft_argmin(
                    cost, max_disp, [int(height), int(width)]
                )

        _SCRIPTED_HEADS[return_entropy] = torch.jit.script(head)
    height, width = (torch.as_tensor(s) for s in size)
    return _SCRIPTED_HEADS[return_entropy](cost, max_disp, height, width)
