"""gwc_ops.gwc_volume against gwc_ops.reference: forward, backward (float64 gradcheck and
gradients against the reference's), dtypes, layouts, awkward shapes, bad input, an output
fully written on CUDA, a volume past 2^31 elements.  The CUDA variants skip without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import (
    BAD_FEATURES,
    CUDA,
    DEVICES,
    FLOAT_DTYPES,
    LARGE_DEVICES,
    LAYOUT_IDS,
    LAYOUTS,
    VOLUME_GRAD_SHAPES,
    VOLUME_SHAPE_IDS,
    VOLUME_SHAPES,
    assert_close_as_precise_as_reference,
    assert_grads_as_precise_as_reference,
    assert_rows_match_op_on_rows,
    at_storage_offset_one,
    make_features,
    require_memory,
    to_reference_dtype,
)

import gwc_ops
from gwc_ops import reference


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("shape", VOLUME_SHAPES, ids=VOLUME_SHAPE_IDS)
def test_gwc_volume_forward(device, dtype, contiguous, shape):
    b, c, h, w, d, g = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    out = gwc_ops.gwc_volume(left, right, d, g)
    assert out.shape == (b, g, d, h, w) and out.device.type == device and out.is_contiguous()
    ref64 = reference.gwc_volume(to_reference_dtype(left), to_reference_dtype(right), d, g)
    ref = reference.gwc_volume(left.cpu(), right.cpu(), d, g)
    assert_close_as_precise_as_reference(out.cpu(), ref, ref64)
    # Planes and pixels with x < d are exactly zero.
    for k in range(min(d, w + 1)):
        assert (out[:, :, k, :, :k] == 0).all()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", VOLUME_GRAD_SHAPES, ids=str)
def test_gwc_volume_gradcheck(device, contiguous, shape):
    b, c, h, w, d, g = shape
    left, right = make_features((b, c, h, w), torch.float64, device, contiguous, True)
    assert torch.autograd.gradcheck(lambda x, y: gwc_ops.gwc_volume(x, y, d, g), (left, right))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", [True, "offset"], ids=["contig", "offset"])
@pytest.mark.parametrize("shape", VOLUME_SHAPES, ids=VOLUME_SHAPE_IDS)
def test_gwc_volume_backward_matches_reference(device, dtype, contiguous, shape):
    b, c, h, w, d, g = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    grad_out = torch.randn(b, g, d, h, w, dtype=torch.float64).to(device=device, dtype=dtype)
    if contiguous == "offset":
        grad_out = at_storage_offset_one(grad_out)
    assert_grads_as_precise_as_reference(
        lambda x, y: gwc_ops.gwc_volume(x, y, d, g), lambda x, y: reference.gwc_volume(x, y, d, g), [left, right], grad_out
    )


def test_double_backward_raises():
    left, right = make_features((1, 4, 2, 5), torch.float64, "cpu", True, True)
    out = gwc_ops.gwc_volume(left, right, 3, 2)
    (gl,) = torch.autograd.grad(out.sum(), left, create_graph=True)
    with pytest.raises(RuntimeError, match="double backward"):
        gl.sum().backward()


@pytest.mark.parametrize("case", range(len(BAD_FEATURES)))
@pytest.mark.parametrize("meta", [False, True], ids=["eager", "meta"])
def test_gwc_volume_bad_input(case, meta):
    left, right = make_features((1, 4, 3, 6), torch.float32, "meta" if meta else "cpu", True)
    make_args, message = BAD_FEATURES[case]
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.gwc_volume(*make_args(left, right))


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_cuda_poisoned_output_fully_written():
    # The kernels must write every output element, including the x < d zeros: fill the
    # caching allocator's blocks with NaN first, then compare.
    shape = (2, 16, 5, 141)
    for _ in range(3):
        torch.full((2 * 8 * 60 * 5 * 141 * 2,), float("nan"), device="cuda")
    left, right = make_features(shape, torch.float32, "cuda", True)
    out = gwc_ops.gwc_volume(left, right, 60, 8)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.cpu(), reference.gwc_volume(left.cpu(), right.cpu(), 60, 8))


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_gwc_volume_past_2_31_elements(device, dtype):
    b, c, h, w, d, g = 1, 80, 1024, 1152, 48, 40  # output: 2.26e9 elements
    require_memory(device, 2 * b * g * d * h * w * dtype.itemsize + 2**31)
    left, right = (torch.randn(b, c, h, w, dtype=dtype, device=device, requires_grad=True) for _ in range(2))
    assert_rows_match_op_on_rows(lambda x, y: gwc_ops.gwc_volume(x, y, d, g), [left, right])
