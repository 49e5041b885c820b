"""gwc_ops.concat_volume against gwc_ops.reference: forward (bitwise, a pure copy), backward
(float64 gradcheck and gradients against the reference's), dtypes, layouts, awkward shapes,
bad input, a volume past 2^31 elements.  The CUDA variants skip without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import (
    BAD_FEATURES,
    DEVICES,
    FLOAT_DTYPES,
    LARGE_DEVICES,
    LAYOUT_IDS,
    LAYOUTS,
    VOLUME_GRAD_SHAPES,
    VOLUME_SHAPE_IDS,
    VOLUME_SHAPES,
    assert_grads_as_precise_as_reference,
    assert_rows_match_op_on_rows,
    at_storage_offset_one,
    make_features,
    require_memory,
)

import gwc_ops
from gwc_ops import reference


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("shape", VOLUME_SHAPES, ids=VOLUME_SHAPE_IDS)
def test_concat_volume_forward(device, dtype, contiguous, shape):
    b, c, h, w, d, _ = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    out = gwc_ops.concat_volume(left, right, d)
    assert out.shape == (b, 2 * c, d, h, w) and out.is_contiguous()
    # A pure copy: bitwise equal to the reference in every dtype.
    assert torch.equal(out.cpu(), reference.concat_volume(left.cpu(), right.cpu(), d))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", VOLUME_GRAD_SHAPES, ids=str)
def test_concat_volume_gradcheck(device, contiguous, shape):
    b, c, h, w, d, _ = shape
    left, right = make_features((b, c, h, w), torch.float64, device, contiguous, True)
    assert torch.autograd.gradcheck(lambda x, y: gwc_ops.concat_volume(x, y, d), (left, right))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", [True, "offset"], ids=["contig", "offset"])
@pytest.mark.parametrize("shape", VOLUME_SHAPES, ids=VOLUME_SHAPE_IDS)
def test_concat_volume_backward_matches_reference(device, dtype, contiguous, shape):
    b, c, h, w, d, _ = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    grad_out = torch.randn(b, 2 * c, d, h, w, dtype=torch.float64).to(device=device, dtype=dtype)
    if contiguous == "offset":
        grad_out = at_storage_offset_one(grad_out)
    assert_grads_as_precise_as_reference(
        lambda x, y: gwc_ops.concat_volume(x, y, d), lambda x, y: reference.concat_volume(x, y, d), [left, right], grad_out
    )


@pytest.mark.parametrize("case", [0, 1, 2, 3, 4, 5])
def test_concat_volume_bad_input(case):
    left, right = make_features((1, 4, 3, 6), torch.float32, "cpu", True)
    make_args, message = BAD_FEATURES[case]
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.concat_volume(*make_args(left, right)[:3])


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_concat_volume_past_2_31_elements(device, dtype):
    b, c, h, w, d = 1, 20, 1024, 1152, 48  # output: 2.26e9 elements
    require_memory(device, 2 * b * 2 * c * d * h * w * dtype.itemsize + 2**31)
    left, right = (torch.randn(b, c, h, w, dtype=dtype, device=device, requires_grad=True) for _ in range(2))
    assert_rows_match_op_on_rows(lambda x, y: gwc_ops.concat_volume(x, y, d), [left, right])
