"""gwc_ops against gwc_ops.reference: forward, backward, dtypes, layouts, awkward shapes,
bad input, opcheck, torch.compile, thread-count independence, tensors past 2^31
elements.  The CUDA variants skip without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import (
    CUDA,
    DEVICES,
    FLOAT_DTYPES,
    LARGE_DEVICES,
    LAYOUT_IDS,
    LAYOUTS,
    assert_close_as_precise_as_reference,
    assert_compiled_matches_eager,
    assert_independent_of_thread_count,
    assert_rows_match_op_on_rows,
    at_storage_offset_one,
    capture_and_replay,
    grads,
    make_cost,
    make_features,
    require_memory,
    to_reference_dtype,
)
from torch.testing._internal.optests import opcheck

import gwc_ops
from gwc_ops import reference

# (B, C, H, W, max_disp, num_groups)
SHAPES = [
    (1, 8, 5, 7, 3, 2),  # basic
    (2, 6, 4, 5, 9, 3),  # max_disp > W, B > 1
    (1, 4, 3, 1, 4, 2),  # W = 1
    (1, 4, 1, 9, 4, 4),  # H = 1, G = C
    (1, 5, 3, 6, 2, 1),  # G = 1 (full correlation), odd C
    (2, 16, 3, 133, 50, 2),  # more than one x tile and one disparity block on CUDA
    (1, 20, 2, 37, 13, 1),  # C/G = 20: several channel chunks on CUDA
    (1, 18, 2, 21, 8, 2),  # C/G = 9: a partial channel chunk
    (1, 8, 3, 24, 11, 2),  # W a multiple of 8: the CUDA kernels' vector paths
    (2, 16, 3, 136, 50, 4),  # ... with two x tiles and two disparity blocks
    (1, 40, 2, 40, 13, 2),  # ... with C/G = 20
    (2, 8, 200, 16, 5, 2),  # more tiles than the CUDA forward's persistent grid has blocks
    (1, 2, 2, 1030, 70, 1),  # W > 1024, D > 64: rows wider than a block's x tile, many planes
    (0, 4, 3, 6, 4, 2),  # B = 0
    (1, 4, 0, 6, 4, 2),  # H = 0
    (1, 4, 3, 0, 4, 2),  # W = 0
]
SHAPE_IDS = ["B{}C{}H{}W{}D{}G{}".format(*s) for s in SHAPES]
# Shapes small enough for float64 gradcheck.
GRAD_SHAPES = [(1, 4, 2, 5, 3, 2), (2, 3, 2, 3, 5, 3), (1, 2, 1, 1, 2, 1), (1, 6, 2, 4, 4, 6)]


# ---------------------------------------------------------------------------------------
# Forward against the reference.


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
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
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", LAYOUTS, ids=LAYOUT_IDS)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_concat_volume_forward(device, dtype, contiguous, shape):
    b, c, h, w, d, _ = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    out = gwc_ops.concat_volume(left, right, d)
    assert out.shape == (b, 2 * c, d, h, w) and out.is_contiguous()
    # A pure copy: bitwise equal to the reference in every dtype.
    assert torch.equal(out.cpu(), reference.concat_volume(left.cpu(), right.cpu(), d))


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


# ---------------------------------------------------------------------------------------
# Backward: float64 gradcheck, and float32/half gradients against the reference's.


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", GRAD_SHAPES, ids=str)
def test_gwc_volume_gradcheck(device, contiguous, shape):
    b, c, h, w, d, g = shape
    left, right = make_features((b, c, h, w), torch.float64, device, contiguous, True)
    assert torch.autograd.gradcheck(lambda x, y: gwc_ops.gwc_volume(x, y, d, g), (left, right))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", GRAD_SHAPES, ids=str)
def test_concat_volume_gradcheck(device, contiguous, shape):
    b, c, h, w, d, _ = shape
    left, right = make_features((b, c, h, w), torch.float64, device, contiguous, True)
    assert torch.autograd.gradcheck(lambda x, y: gwc_ops.concat_volume(x, y, d), (left, right))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", [(1, 5, 2, 3), (2, 1, 1, 2), (1, 3, 1, 1)], ids=str)
def test_soft_argmin_gradcheck(device, contiguous, shape):
    cost = make_cost(shape, torch.float64, device, contiguous).requires_grad_()
    assert torch.autograd.gradcheck(gwc_ops.soft_argmin, (cost,))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", [True, "offset"], ids=["contig", "offset"])
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_gwc_volume_backward_matches_reference(device, dtype, contiguous, shape):
    b, c, h, w, d, g = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    grad_out = torch.randn(b, g, d, h, w, dtype=torch.float64).to(device=device, dtype=dtype)
    if contiguous == "offset":
        grad_out = at_storage_offset_one(grad_out)
    ours = grads(lambda x, y: gwc_ops.gwc_volume(x, y, d, g), (left, right), grad_out)
    f = lambda x, y: reference.gwc_volume(x, y, d, g)  # noqa: E731
    ref64 = grads(f, [to_reference_dtype(t) for t in (left, right)], grad_out.double().cpu())
    ref = grads(f, [left.cpu(), right.cpu()], grad_out.cpu())
    for o, r, r64 in zip(ours, ref, ref64):
        assert_close_as_precise_as_reference(o.cpu(), r, r64)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", [True, "offset"], ids=["contig", "offset"])
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_concat_volume_backward_matches_reference(device, dtype, contiguous, shape):
    b, c, h, w, d, _ = shape
    left, right = make_features((b, c, h, w), dtype, device, contiguous)
    grad_out = torch.randn(b, 2 * c, d, h, w, dtype=torch.float64).to(device=device, dtype=dtype)
    if contiguous == "offset":
        grad_out = at_storage_offset_one(grad_out)
    ours = grads(lambda x, y: gwc_ops.concat_volume(x, y, d), (left, right), grad_out)
    f = lambda x, y: reference.concat_volume(x, y, d)  # noqa: E731
    ref64 = grads(f, [to_reference_dtype(t) for t in (left, right)], grad_out.double().cpu())
    ref = grads(f, [left.cpu(), right.cpu()], grad_out.cpu())
    for o, r, r64 in zip(ours, ref, ref64):
        assert_close_as_precise_as_reference(o.cpu(), r, r64)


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


def test_double_backward_raises():
    left, right = make_features((1, 4, 2, 5), torch.float64, "cpu", True, True)
    out = gwc_ops.gwc_volume(left, right, 3, 2)
    (gl,) = torch.autograd.grad(out.sum(), left, create_graph=True)
    with pytest.raises(RuntimeError, match="double backward"):
        gl.sum().backward()


# ---------------------------------------------------------------------------------------
# Bad input: a clear error naming the argument, never a crash.

BAD_FEATURES = [
    (lambda l, r: (l[0], r[0], 4, 2), "expected left to be a 4-D tensor"),
    (lambda l, r: (l, r[0], 4, 2), "expected right to be a 4-D tensor"),
    (lambda l, r: (l, r[:, :, :, :5], 4, 2), "same shape"),
    (lambda l, r: (l, r.double(), 4, 2), "same dtype"),
    (lambda l, r: (l.int(), r.int(), 4, 2), "floating-point"),
    (lambda l, r: (l, r, 0, 2), "max_disp >= 1"),
    (lambda l, r: (l, r, 4, 0), "num_groups >= 1"),
    (lambda l, r: (l, r, 4, 3), "divisible by num_groups"),
]


@pytest.mark.parametrize("case", range(len(BAD_FEATURES)))
@pytest.mark.parametrize("meta", [False, True], ids=["eager", "meta"])
def test_gwc_volume_bad_input(case, meta):
    left, right = make_features((1, 4, 3, 6), torch.float32, "meta" if meta else "cpu", True)
    make_args, message = BAD_FEATURES[case]
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.gwc_volume(*make_args(left, right))


@pytest.mark.parametrize("case", [0, 1, 2, 3, 4, 5])
def test_concat_volume_bad_input(case):
    left, right = make_features((1, 4, 3, 6), torch.float32, "cpu", True)
    make_args, message = BAD_FEATURES[case]
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.concat_volume(*make_args(left, right)[:3])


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


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_device_mismatch():
    left, right = make_features((1, 4, 3, 6), torch.float32, "cpu", True)
    with pytest.raises(RuntimeError, match="same device"):
        gwc_ops.gwc_volume(left, right.cuda(), 4, 2)
    with pytest.raises(RuntimeError, match="same device"):
        gwc_ops.concat_volume(left.cuda(), right, 4)


def test_backward_op_bad_grad():
    left, right = make_features((1, 4, 3, 6), torch.float32, "cpu", True)
    with pytest.raises(RuntimeError, match="expected grad of shape"):
        torch.ops.gwc_ops._gwc_volume_backward(torch.zeros(1, 2, 3, 3, 5), left, right, 4, 2)
    with pytest.raises(RuntimeError, match="even channel count"):
        torch.ops.gwc_ops._concat_volume_backward(torch.zeros(1, 3, 2, 3, 6))


# ---------------------------------------------------------------------------------------
# Registration: opcheck, torch.compile, meta tensors.


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("requires_grad", [False, True])
def test_opcheck(device, requires_grad):
    left, right = make_features((2, 6, 3, 7), torch.float32, device, True, requires_grad)
    cost = make_cost((2, 5, 3, 4), torch.float32, device, True).requires_grad_(requires_grad)
    opcheck(torch.ops.gwc_ops.gwc_volume.default, (left, right, 5, 3))
    opcheck(torch.ops.gwc_ops.concat_volume.default, (left, right, 9))
    opcheck(torch.ops.gwc_ops.soft_argmin.default, (cost,))
    if not requires_grad:
        grad = torch.randn(2, 3, 5, 3, 7, device=device)
        opcheck(torch.ops.gwc_ops._gwc_volume_backward.default, (grad, left, right, 5, 3))
        opcheck(torch.ops.gwc_ops._concat_volume_backward.default, (torch.randn(2, 12, 9, 3, 7, device=device),))
        disp, stats = torch.ops.gwc_ops._soft_argmin_forward(cost)
        opcheck(torch.ops.gwc_ops._soft_argmin_forward.default, (cost,))
        opcheck(torch.ops.gwc_ops._soft_argmin_backward.default, (torch.randn_like(disp), cost, stats))


def stereo_head(left, right, cl, cr):
    """A toy network tail that uses every op, as GwcNet-gc does."""
    vol = torch.cat([gwc_ops.gwc_volume(left, right, 6, 2), gwc_ops.concat_volume(cl, cr, 6)], 1)
    return gwc_ops.soft_argmin(vol.mean(1))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dynamic", [False, True], ids=["static", "dynamic"])
def test_torch_compile_fullgraph(device, dynamic):
    inputs = [*make_features((2, 4, 3, 9), torch.float32, device, True, True)]
    inputs += make_features((2, 3, 3, 9), torch.float32, device, True, True)
    assert_compiled_matches_eager(stereo_head, inputs, dynamic)


def test_meta_tensors_give_shapes():
    left = torch.empty(2, 8, 5, 7, device="meta")
    assert gwc_ops.gwc_volume(left, left, 9, 4).shape == (2, 4, 9, 5, 7)
    assert gwc_ops.concat_volume(left, left, 3).shape == (2, 16, 3, 5, 7)
    assert gwc_ops.soft_argmin(left).shape == (2, 5, 7)


# ---------------------------------------------------------------------------------------
# Determinism and thread-count independence.


def run_all(left, right, cost):
    outs = []
    for fn in (
        lambda a, b: gwc_ops.gwc_volume(a, b, 11, 2),
        lambda a, b: gwc_ops.concat_volume(a, b, 11),
    ):
        a, b = left.detach().clone().requires_grad_(), right.detach().clone().requires_grad_()
        out = fn(a, b)
        out.backward(torch.ones_like(out) * 0.5 + torch.arange(out.numel(), device=out.device).view_as(out) % 3)
        outs += [out.detach(), a.grad, b.grad]
    c = cost.detach().clone().requires_grad_()
    out = gwc_ops.soft_argmin(c)
    out.backward(torch.ones_like(out))
    return outs + [out.detach(), c.grad]


def test_results_independent_of_thread_count():
    left, right = make_features((2, 8, 13, 29), torch.float32, "cpu", True)
    cost = make_cost((2, 11, 13, 29), torch.float32, "cpu", True)
    assert_independent_of_thread_count(lambda: run_all(left, right, cost))


@pytest.mark.parametrize("device", DEVICES)
def test_backward_is_deterministic(device):
    left, right = make_features((2, 16, 9, 150), torch.float32, device, True)
    cost = make_cost((2, 60, 9, 150), torch.float32, device, True)
    for a, b in zip(run_all(left, right, cost), run_all(left, right, cost)):
        assert torch.equal(a, b)


# ---------------------------------------------------------------------------------------
# CUDA specifics.


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
def test_cpu_cuda_parity(dtype):
    left, right = make_features((2, 40, 7, 70), dtype, "cpu", True)
    cost = make_cost((2, 48, 7, 70), dtype, "cpu", True)
    cpu = run_all(left, right, cost)
    gpu = run_all(left.cuda(), right.cuda(), cost.cuda())
    tol = {torch.float64: 1e-12, torch.float32: 1e-5}.get(dtype, 2e-2)
    for a, b in zip(cpu, gpu):
        torch.testing.assert_close(b.cpu(), a, atol=tol * max(1.0, a.abs().max().item()), rtol=tol)


@pytest.mark.skipif(not CUDA or torch.cuda.device_count() < 2, reason="needs 2 GPUs")
def test_second_gpu_while_first_is_current():
    torch.cuda.set_device(0)
    left, right = make_features((1, 8, 5, 40), torch.float32, "cuda:1", True)
    cost = make_cost((1, 7, 5, 40), torch.float32, "cuda:1", True)
    outs = run_all(left, right, cost)
    ref = run_all(left.cpu(), right.cpu(), cost.cpu())
    for a, b in zip(outs, ref):
        assert a.device == torch.device("cuda:1")
        torch.testing.assert_close(a.cpu(), b, atol=1e-4, rtol=1e-5)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_cuda_graph_capture():
    left, right = make_features((2, 8, 6, 50), torch.float32, "cuda", True, True)
    cost = make_cost((2, 12, 6, 50), torch.float32, "cuda", True).requires_grad_()

    def step():
        vol = gwc_ops.gwc_volume(left, right, 12, 4) + gwc_ops.concat_volume(left, right, 12)[:, :4]
        out = gwc_ops.soft_argmin(vol.mean(1) + cost)
        out.sum().backward()
        return out

    captured, expected = capture_and_replay(step, (left, right, cost))
    torch.testing.assert_close(captured, expected)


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


# ---------------------------------------------------------------------------------------
# Tensors past 2^31 elements: no offset may wrap at 32 bits.  Each shape's largest tensor
# (and its gradient) has just over 2^31 elements; rows_to_check picks the rows to compare.


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_gwc_volume_past_2_31_elements(device, dtype):
    b, c, h, w, d, g = 1, 80, 1024, 1152, 48, 40  # output: 2.26e9 elements
    require_memory(device, 2 * b * g * d * h * w * dtype.itemsize + 2**31)
    left, right = (torch.randn(b, c, h, w, dtype=dtype, device=device, requires_grad=True) for _ in range(2))
    assert_rows_match_op_on_rows(lambda x, y: gwc_ops.gwc_volume(x, y, d, g), [left, right])


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_concat_volume_past_2_31_elements(device, dtype):
    b, c, h, w, d = 1, 20, 1024, 1152, 48  # output: 2.26e9 elements
    require_memory(device, 2 * b * 2 * c * d * h * w * dtype.itemsize + 2**31)
    left, right = (torch.randn(b, c, h, w, dtype=dtype, device=device, requires_grad=True) for _ in range(2))
    assert_rows_match_op_on_rows(lambda x, y: gwc_ops.concat_volume(x, y, d), [left, right])


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_soft_argmin_past_2_31_elements(device, dtype):
    shape = (8, 192, 1024, 1408)  # the cost: 2.21e9 elements
    require_memory(device, 2 * shape[0] * shape[1] * shape[2] * shape[3] * dtype.itemsize + 2**31)
    cost = (4 * torch.randn(shape, dtype=dtype, device=device)).requires_grad_()
    assert_rows_match_op_on_rows(gwc_ops.soft_argmin, [cost])


def test_build_info():
    info = gwc_ops.build_info()
    assert info["openmp"] is not None
    assert info["torch"] == torch.__version__
    if CUDA:
        assert info["cuda"] is not None
