"""gwc_ops.soft_argmin against gwc_ops.reference: forward (large, infinite and NaN costs
too), backward (float64 gradcheck and gradients against the reference's), dtypes, layouts,
awkward shapes, bad input, a cost past 2^31 elements.  The CUDA variants skip without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import (
    DEVICES,
    FLOAT_DTYPES,
    LARGE_DEVICES,
    LAYOUT_IDS,
    LAYOUTS,
    assert_close_as_precise_as_reference,
    assert_rows_match_op_on_rows,
    at_storage_offset_one,
    grads,
    make_cost,
    require_memory,
    to_reference_dtype,
)

import gwc_ops
from gwc_ops import reference


# (2, 6, 2, 6), (1, 5, 3, 4) and (2, 20, 2, 4): planes of a multiple of 4 pixels, the CUDA
# vector path.  D = 20 and 48: whole chunks of 8 planes (the kernels' push_chunk), 20 and
# the others a short last chunk too.
COST_SHAPES = [
    (1, 5, 3, 4),
    (2, 6, 2, 6),
    (2, 20, 2, 4),
    (2, 1, 2, 3),
    (1, 48, 3, 17),
    (3, 7, 1, 1),
    (0, 4, 2, 2),
    (1, 4, 0, 3),
]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("shape", COST_SHAPES, ids=str)
def test_soft_argmin_forward(device, dtype, contiguous, shape):
    cost = make_cost(shape, dtype, device, contiguous)
    out = gwc_ops.soft_argmin(cost)
    assert out.shape == (shape[0], shape[2], shape[3])
    ref64 = reference.soft_argmin(to_reference_dtype(cost))
    ref = reference.soft_argmin(cost.cpu())
    assert_close_as_precise_as_reference(out.cpu(), ref, ref64)


@pytest.mark.parametrize("device", DEVICES)
def test_soft_argmin_large_and_infinite_costs(device):
    # Costs far beyond exp's range stay finite because the maximum is subtracted.
    cost = torch.randn(2, 9, 3, 5, dtype=torch.float64, device=device) * 1e4
    cost[0, 3] = float("-inf")  # an impossible disparity gets probability 0
    cost[1, 0, 0, 0] = float("-inf")  # -inf as the first element of a pixel
    cost[1, :8, 1, 2] = float("-inf")  # a whole chunk of 8 planes of -inf, then finite costs
    out = gwc_ops.soft_argmin(cost.float())
    ref = reference.soft_argmin(cost.cpu())
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.cpu().double(), ref, atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("device", DEVICES)
def test_soft_argmin_nan_propagates(device):
    # A NaN cost makes its pixel's disparity NaN, as torch.softmax does, and no other pixel's.
    cost = torch.randn(1, 11, 2, 4, device=device)
    cost[0, 9, 1, 3] = float("nan")
    out = gwc_ops.soft_argmin(cost).cpu()
    ref = reference.soft_argmin(cost.cpu())
    assert torch.isnan(out[0, 1, 3]) and torch.isnan(ref[0, 1, 3])
    out[0, 1, 3] = ref[0, 1, 3] = 0
    torch.testing.assert_close(out, ref)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", [(1, 5, 2, 3), (2, 1, 1, 2), (1, 3, 1, 1)], ids=str)
def test_soft_argmin_gradcheck(device, contiguous, shape):
    cost = make_cost(shape, torch.float64, device, contiguous).requires_grad_()
    assert torch.autograd.gradcheck(gwc_ops.soft_argmin, (cost,))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", [True, "offset"], ids=["contig", "offset"])
@pytest.mark.parametrize("shape", COST_SHAPES, ids=str)
def test_soft_argmin_backward_matches_reference(device, dtype, contiguous, shape):
    cost = make_cost(shape, dtype, device, contiguous)
    grad_out = torch.randn(shape[0], shape[2], shape[3], dtype=torch.float64)
    grad_dev = grad_out.to(device=device, dtype=dtype)
    if contiguous == "offset":
        grad_dev = at_storage_offset_one(grad_dev)
    ours = grads(gwc_ops.soft_argmin, [cost], grad_dev)[0]
    ref64 = grads(reference.soft_argmin, [to_reference_dtype(cost)], grad_out)[0]
    ref = grads(reference.soft_argmin, [cost.cpu()], grad_out.to(dtype))[0]
    assert_close_as_precise_as_reference(ours.cpu(), ref, ref64)


@pytest.mark.parametrize(
    "cost, message",
    [
        (torch.zeros(2, 3, 4), "4-D tensor"),
        (torch.zeros(1, 3, 2, 2, dtype=torch.int64), "floating-point"),
        (torch.zeros(1, 0, 2, 2), "at least one disparity plane"),
    ],
)
def test_soft_argmin_bad_input(cost, message):
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.soft_argmin(cost)


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_soft_argmin_past_2_31_elements(device, dtype):
    shape = (8, 192, 1024, 1408)  # the cost: 2.21e9 elements
    require_memory(device, 2 * shape[0] * shape[1] * shape[2] * shape[3] * dtype.itemsize + 2**31)
    cost = (4 * torch.randn(shape, dtype=dtype, device=device)).requires_grad_()
    assert_rows_match_op_on_rows(gwc_ops.soft_argmin, [cost])
