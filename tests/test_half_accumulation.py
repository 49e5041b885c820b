"""Half-precision inputs, single-precision sums: each op that reduces (gwc_volume and
cost_volume over a group's channels, soft_argmin and upsample_soft_argmin over disparities,
the backward over disparities) accumulates float16 / bfloat16 in float32, as the README says.

Judged where the two differ by many ulps: long reductions of positive terms.  A float32 sum
rounded once to the half type is within one ulp of the exact result of the same (rounded)
inputs; a sum kept in the half type stalls once the running total's ulp exceeds the terms
(float16 past 2048 ones, bfloat16 past 256) and ends far off, or overflows float16's 65504.
concat_volume only copies, so it has nothing to accumulate.
"""

from __future__ import annotations

import pytest
import torch
from conftest import DEVICES

import gwc_ops
from gwc_ops import reference

HALF = [torch.float16, torch.bfloat16]


def _ulp(value: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """The spacing of ``dtype`` at |value| (float64)."""
    v = value.abs().to(dtype)
    return (torch.nextafter(v, torch.full_like(v, float("inf"))).double() - v.double())


def _assert_within_one_ulp(out: torch.Tensor, exact: torch.Tensor) -> None:
    assert torch.isfinite(out).all()
    err = (out.double() - exact).abs()
    ulp = _ulp(exact, out.dtype)
    worst = (err / ulp).max().item()
    assert worst <= 1.0, f"{worst:.1f} ulp off (a sum in {out.dtype} is many ulps off)"


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", HALF, ids=str)
def test_gwc_volume_sums_a_group_in_float32(device, dtype):
    # One group of 4096 channels: the mean of 4096 products near 1.
    gen = torch.Generator().manual_seed(0)
    left, right = (0.5 + torch.rand(1, 4096, 2, 5, generator=gen) for _ in range(2))
    left, right = left.to(dtype), right.to(dtype)
    out = gwc_ops.gwc_volume(left.to(device), right.to(device), 3, 1).cpu()
    exact = reference.gwc_volume(left.double(), right.double(), 3, 1)
    _assert_within_one_ulp(out, exact)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", HALF, ids=str)
def test_cost_volume_sums_a_group_in_float32(device, dtype):
    gen = torch.Generator().manual_seed(1)
    gl, gr = ((0.5 + torch.rand(1, 4096, 2, 5, generator=gen)).to(dtype) for _ in range(2))
    cl, cr = (torch.rand(1, 3, 2, 5, generator=gen).to(dtype) for _ in range(2))
    out = gwc_ops.cost_volume(*(t.to(device) for t in (gl, gr, cl, cr)), 3, 1).cpu()
    exact = reference.cost_volume(gl.double(), gr.double(), cl.double(), cr.double(), 3, 1)
    _assert_within_one_ulp(out, exact)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", HALF, ids=str)
def test_soft_argmin_sums_disparities_in_float32(device, dtype):
    # 1024 near-equal costs: the softmax sums 1024 terms near 1 and the disparity
    # 1024 terms up to 1023 (their sum of order 5e5: beyond float16).
    gen = torch.Generator().manual_seed(2)
    cost = (0.01 * torch.randn(1, 1024, 2, 3, generator=gen)).to(dtype)
    out = gwc_ops.soft_argmin(cost.to(device)).cpu()
    exact = reference.soft_argmin(cost.double())
    _assert_within_one_ulp(out, exact)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", HALF, ids=str)
def test_upsample_soft_argmin_sums_disparities_in_float32(device, dtype):
    # 256 planes upsampled to 1024: the same sums after the trilinear weights.
    gen = torch.Generator().manual_seed(3)
    cost = (0.01 * torch.randn(1, 1, 256, 2, 3, generator=gen)).to(dtype)
    out, entropy = gwc_ops.upsample_soft_argmin(cost.to(device), 1024, (4, 6),
                                                return_entropy=True)
    exact, exact_entropy = reference.upsample_soft_argmin(cost.double(), 1024, (4, 6),
                                                          return_entropy=True)
    _assert_within_one_ulp(out.cpu(), exact)
    _assert_within_one_ulp(entropy.cpu(), exact_entropy)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", HALF, ids=str)
def test_gwc_volume_backward_sums_disparities_in_float32(device, dtype):
    """The gradient of a left feature sums the output gradient over the disparities (1024
    here), times the right feature, of near-constant sign."""
    gen = torch.Generator().manual_seed(4)
    left, right = ((0.5 + torch.rand(1, 2, 1, 1100, generator=gen)).to(dtype) for _ in range(2))
    grad = (0.5 + torch.rand(1, 1, 1024, 1, 1100, generator=gen)).to(dtype)
    out = torch.ops.gwc_ops._gwc_volume_backward(grad.to(device), left.to(device),
                                                 right.to(device), 1024, 1)
    l64, r64 = (t.double().requires_grad_() for t in (left, right))
    reference.gwc_volume(l64, r64, 1024, 1).backward(grad.double())
    _assert_within_one_ulp(out[0].cpu(), l64.grad)
    _assert_within_one_ulp(out[1].cpu(), r64.grad)
