"""Plain-PyTorch reference implementations of the gwc_ops formulas.

These follow the paper (and the authors' released code) literally: a Python loop over
disparities, one shifted slice per plane.  They are the oracle of the test suite and the
``impl="reference"`` path of the model; they are slow and memory hungry by design.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "gwc_volume",
    "concat_volume",
    "cost_volume",
    "soft_argmin",
    "upsample_soft_argmin",
    "softmax_entropy",
    "groupwise_correlation",
]


def groupwise_correlation(left: Tensor, right: Tensor, num_groups: int) -> Tensor:
    """Mean over each channel group of ``left * right``.

    left, right: [B, C, H, W] -> [B, G, H, W], with C divisible by G.
    """
    b, c, h, w = left.shape
    cpg = c // num_groups
    return (left * right).view(b, num_groups, cpg, h, w).mean(dim=2)


def gwc_volume(left: Tensor, right: Tensor, max_disp: int, num_groups: int) -> Tensor:
    """Group-wise correlation volume.

    left, right: [B, C, H, W] -> [B, G, max_disp, H, W];
    ``out[b, g, d, y, x] = mean_{c in g} left[b, c, y, x] * right[b, c, y, x - d]`` for x >= d,
    0 for x < d.
    """
    b, c, h, w = left.shape
    out = left.new_zeros(b, num_groups, max_disp, h, w)
    for d in range(max_disp):
        if d >= w:
            break
        if d == 0:
            out[:, :, 0] = groupwise_correlation(left, right, num_groups)
        else:
            out[:, :, d, :, d:] = groupwise_correlation(left[..., d:], right[..., :-d], num_groups)
    return out


def concat_volume(left: Tensor, right: Tensor, max_disp: int) -> Tensor:
    """Concatenation volume.

    left, right: [B, C, H, W] -> [B, 2C, max_disp, H, W];
    ``out[b, c, d, y, x] = left[b, c, y, x]``, ``out[b, C + c, d, y, x] = right[b, c, y, x - d]``
    for x >= d, both halves 0 for x < d.
    """
    b, c, h, w = left.shape
    out = left.new_zeros(b, 2 * c, max_disp, h, w)
    for d in range(max_disp):
        if d >= w:
            break
        if d == 0:
            out[:, :c, 0] = left
            out[:, c:, 0] = right
        else:
            out[:, :c, d, :, d:] = left[..., d:]
            out[:, c:, d, :, d:] = right[..., :-d]
    return out


def soft_argmin(cost: Tensor) -> Tensor:
    """Soft-argmin disparity regression.

    cost: [B, D, H, W] -> [B, H, W]; ``out = sum_k k * softmax(cost, dim=1)[k]``.
    """
    prob = torch.softmax(cost, dim=1)
    disp = torch.arange(cost.shape[1], dtype=cost.dtype, device=cost.device)
    return (prob * disp.view(1, -1, 1, 1)).sum(dim=1)


def cost_volume(
    gwc_left: Tensor,
    gwc_right: Tensor,
    concat_left: Tensor,
    concat_right: Tensor,
    max_disp: int,
    num_groups: int,
) -> Tensor:
    """GwcNet-gc's combined volume, as the authors build it with torch.cat.

    gwc_left, gwc_right: [B, C, H, W]; concat_left, concat_right: [B, Cc, H, W]
    -> [B, num_groups + 2 Cc, max_disp, H, W] (group-wise channels first).
    """
    return torch.cat(
        (
            gwc_volume(gwc_left, gwc_right, max_disp, num_groups),
            concat_volume(concat_left, concat_right, max_disp),
        ),
        dim=1,
    )


def upsample_soft_argmin(cost: Tensor, max_disp: int, size, return_entropy: bool = False):
    """GwcNet's disparity head in three steps: trilinear upsampling, softmax, soft-argmin.

    cost: [B, 1, D', H', W'] or [B, D', H', W'] -> [B, H, W], with size = (H, W); the cost
    is upsampled to [B, 1, max_disp, H, W] by ``F.interpolate(mode="trilinear",
    align_corners=False)`` as the authors' code does.  With ``return_entropy``, returns
    (disparity, :func:`softmax_entropy` of the upsampled cost, detached), as
    ``gwc_ops.upsample_soft_argmin`` does.
    """
    if cost.dim() == 4:
        cost = cost.unsqueeze(1)
    upsampled = F.interpolate(
        cost, [max_disp, size[0], size[1]], mode="trilinear", align_corners=False
    ).squeeze(1)
    disparity = soft_argmin(upsampled)
    if return_entropy:
        return disparity, softmax_entropy(upsampled.detach())
    return disparity


def softmax_entropy(cost: Tensor) -> Tensor:
    """Entropy ``-sum_k p_k log p_k`` of ``p = softmax(cost, dim=1)``: [B, D, H, W] -> [B, H, W]."""
    log_p = torch.log_softmax(cost, dim=1)
    return -(log_p.exp() * log_p).nan_to_num(0.0).sum(dim=1)
