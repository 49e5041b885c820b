"""gwc_ops.cost_volume (GwcNet-gc's combined volume in one pass) against torch.cat of the
reference volumes and of the separate ops: forward, backward, dtypes, layouts, awkward
shapes, bad input, opcheck, torch.compile, determinism, a volume past 2^31 elements.  The
CUDA variants skip without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import (
    CUDA,
    DEVICES,
    FLOAT_DTYPES,
    LARGE_DEVICES,
    assert_close_as_precise_as_reference,
    assert_compiled_matches_eager,
    assert_independent_of_thread_count,
    assert_rows_match_op_on_rows,
    grads,
    make_features,
    require_memory,
    to_reference_dtype,
)
from torch.testing._internal.optests import opcheck

import gwc_ops
from gwc_ops import reference

# (B, C, Cc, H, W, max_disp, num_groups)
SHAPES = [
    (1, 8, 3, 5, 7, 3, 2),  # basic
    (2, 6, 2, 4, 5, 9, 3),  # max_disp > W, B > 1
    (1, 4, 1, 3, 1, 4, 2),  # W = 1
    (1, 4, 2, 1, 9, 4, 4),  # H = 1, G = C
    (2, 16, 5, 3, 133, 50, 2),  # several x tiles and disparity blocks on CUDA
    (1, 40, 12, 3, 21, 12, 40),  # GwcNet-gc's channel counts: G = 40, Cc = 12
    (1, 4, 0, 3, 6, 4, 2),  # Cc = 0: the group-wise volume alone
    (0, 4, 2, 3, 6, 4, 2),  # B = 0
    (1, 4, 2, 0, 6, 4, 2),  # H = 0
    (1, 4, 2, 3, 0, 4, 2),  # W = 0
]
SHAPE_IDS = ["B{}C{}Cc{}H{}W{}D{}G{}".format(*s) for s in SHAPES]
GRAD_SHAPES = [(1, 4, 2, 2, 5, 3, 2), (2, 3, 1, 2, 3, 5, 3), (1, 2, 1, 1, 1, 2, 1)]


def make_inputs(shape, dtype, device, contiguous, requires_grad=False):
    b, c, cc, h, w, _, _ = shape
    gl, gr = make_features((b, c, h, w), dtype, device, contiguous, requires_grad)
    cl, cr = make_features((b, cc, h, w), dtype, device, contiguous, requires_grad)
    return [gl, gr, cl, cr]


def separate_ops(gl, gr, cl, cr, d, g):
    """What the model did before cost_volume: two ops and a torch.cat."""
    return torch.cat((gwc_ops.gwc_volume(gl, gr, d, g), gwc_ops.concat_volume(cl, cr, d)), dim=1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_forward(device, dtype, contiguous, shape):
    b, c, cc, h, w, d, g = shape
    inputs = make_inputs(shape, dtype, device, contiguous)
    out = gwc_ops.cost_volume(*inputs, d, g)
    assert out.shape == (b, g + 2 * cc, d, h, w) and out.is_contiguous() and out.dtype == dtype
    # The same kernels write the same values: bitwise equal to the separate ops.
    assert torch.equal(out, separate_ops(*inputs, d, g))
    ref64 = reference.cost_volume(*[to_reference_dtype(t) for t in inputs], d, g)
    ref = reference.cost_volume(*[t.cpu() for t in inputs], d, g)
    assert_close_as_precise_as_reference(out.cpu(), ref, ref64)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("contiguous", [True, False], ids=["contig", "strided"])
@pytest.mark.parametrize("shape", GRAD_SHAPES, ids=str)
def test_gradcheck(device, contiguous, shape):
    d, g = shape[5:]
    inputs = make_inputs(shape, torch.float64, device, contiguous, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *t: gwc_ops.cost_volume(*t, d, g), inputs)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_backward_matches_separate_ops_and_reference(device, dtype, shape):
    b, c, cc, h, w, d, g = shape
    inputs = make_inputs(shape, dtype, device, True)
    grad_out = torch.randn(b, g + 2 * cc, d, h, w, dtype=torch.float64)
    ours = grads(lambda *t: gwc_ops.cost_volume(*t, d, g), inputs, grad_out.to(device=device, dtype=dtype))
    separate = grads(lambda *t: separate_ops(*t, d, g), inputs, grad_out.to(device=device, dtype=dtype))
    f = lambda *t: reference.cost_volume(*t, d, g)  # noqa: E731
    ref64 = grads(f, [to_reference_dtype(t) for t in inputs], grad_out)
    ref = grads(f, [t.cpu() for t in inputs], grad_out.to(dtype))
    for o, s, r, r64 in zip(ours, separate, ref, ref64):
        assert torch.equal(o, s)
        assert_close_as_precise_as_reference(o.cpu(), r, r64)


def test_double_backward_raises():
    inputs = make_inputs(GRAD_SHAPES[0], torch.float64, "cpu", True, requires_grad=True)
    out = gwc_ops.cost_volume(*inputs, 3, 2)
    (g,) = torch.autograd.grad(out.sum(), inputs[0], create_graph=True)
    with pytest.raises(RuntimeError, match="double backward"):
        g.sum().backward()


# ---------------------------------------------------------------------------------------
# Bad input.

BAD = [
    (lambda gl, gr, cl, cr: (gl[0], gr, cl, cr, 4, 2), "expected gwc_left to be a 4-D tensor"),
    (lambda gl, gr, cl, cr: (gl, gr[..., :5], cl, cr, 4, 2), "gwc_left and gwc_right to have the same shape"),
    (lambda gl, gr, cl, cr: (gl, gr, cl[0], cr, 4, 2), "expected concat_left to be a 4-D tensor"),
    (lambda gl, gr, cl, cr: (gl, gr, cl, cr[:, :1], 4, 2), "concat_left and concat_right to have the same shape"),
    (lambda gl, gr, cl, cr: (gl, gr, cl[:, :, :2], cr[:, :, :2], 4, 2), "batch size and image size"),
    (lambda gl, gr, cl, cr: (gl, gr, cl.double(), cr.double(), 4, 2), "same dtype"),
    (lambda gl, gr, cl, cr: (gl.int(), gr.int(), cl, cr, 4, 2), "floating-point"),
    (lambda gl, gr, cl, cr: (gl, gr, cl, cr, 0, 2), "max_disp >= 1"),
    (lambda gl, gr, cl, cr: (gl, gr, cl, cr, 4, 3), "divisible by num_groups"),
]


@pytest.mark.parametrize("case", range(len(BAD)))
@pytest.mark.parametrize("meta", [False, True], ids=["eager", "meta"])
def test_bad_input(case, meta):
    inputs = make_inputs((1, 4, 2, 3, 6, 4, 2), torch.float32, "meta" if meta else "cpu", True)
    make_args, message = BAD[case]
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.cost_volume(*make_args(*inputs))


def test_backward_op_bad_grad():
    gl, gr, _, _ = make_inputs((1, 4, 2, 3, 6, 4, 2), torch.float32, "cpu", True)
    with pytest.raises(RuntimeError, match="expected grad of shape"):
        torch.ops.gwc_ops._cost_volume_backward(torch.zeros(1, 5, 4, 3, 6), gl, gr, 4, 2)
    with pytest.raises(RuntimeError, match="expected grad of shape"):
        torch.ops.gwc_ops._cost_volume_backward(torch.zeros(1, 6, 3, 3, 6), gl, gr, 4, 2)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_inputs_on_the_cpu_and_cuda_are_refused():
    gl, gr, cl, cr = make_inputs((1, 4, 2, 3, 6, 4, 2), torch.float32, "cpu", True)
    with pytest.raises(RuntimeError, match="same device"):
        gwc_ops.cost_volume(gl, gr, cl.cuda(), cr.cuda(), 4, 2)


# ---------------------------------------------------------------------------------------
# Registration: opcheck, torch.compile, meta tensors.


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("requires_grad", [False, True])
def test_opcheck(device, requires_grad):
    inputs = make_inputs((2, 6, 2, 3, 7, 5, 3), torch.float32, device, True, requires_grad)
    opcheck(torch.ops.gwc_ops.cost_volume.default, (*inputs, 5, 3))
    if not requires_grad:
        grad = torch.randn(2, 3 + 4, 5, 3, 7, device=device)
        opcheck(torch.ops.gwc_ops._cost_volume_backward.default, (grad, inputs[0], inputs[1], 5, 3))


def volume_tail(gl, gr, cl, cr):
    return gwc_ops.cost_volume(gl, gr, cl, cr, 6, 2).mean(1).amax(1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dynamic", [False, True], ids=["static", "dynamic"])
def test_torch_compile_fullgraph(device, dynamic):
    inputs = make_inputs((2, 4, 3, 3, 9, 6, 2), torch.float32, device, True, requires_grad=True)
    assert_compiled_matches_eager(volume_tail, inputs, dynamic)


def test_meta_tensors_give_shapes():
    g = torch.empty(2, 320, 5, 7, device="meta")
    c = torch.empty(2, 12, 5, 7, device="meta")
    assert gwc_ops.cost_volume(g, g, c, c, 48, 40).shape == (2, 64, 48, 5, 7)


# ---------------------------------------------------------------------------------------
# Determinism and thread-count independence.


def run_volume(inputs, d=11, g=2):
    leaves = [t.detach().clone().requires_grad_() for t in inputs]
    out = gwc_ops.cost_volume(*leaves, d, g)
    out.backward(torch.arange(out.numel(), device=out.device).view_as(out) % 3 - 1.0)
    return [out.detach()] + [t.grad for t in leaves]


def test_results_independent_of_thread_count():
    inputs = make_inputs((2, 8, 3, 13, 29, 11, 2), torch.float32, "cpu", True)
    assert_independent_of_thread_count(lambda: run_volume(inputs))


@pytest.mark.parametrize("device", DEVICES)
def test_backward_is_deterministic(device):
    inputs = make_inputs((2, 16, 6, 9, 150, 11, 4), torch.float32, device, True)
    for a, b in zip(run_volume(inputs, g=4), run_volume(inputs, g=4)):
        assert torch.equal(a, b)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
def test_cpu_cuda_parity(dtype):
    inputs = make_inputs((2, 40, 12, 7, 70, 48, 40), dtype, "cpu", True)
    cpu = run_volume(inputs, 48, 40)
    gpu = run_volume([t.cuda() for t in inputs], 48, 40)
    tol = {torch.float64: 1e-12, torch.float32: 1e-5}.get(dtype, 2e-2)
    for a, b in zip(cpu, gpu):
        torch.testing.assert_close(b.cpu(), a, atol=tol * max(1.0, a.abs().max().item()), rtol=tol)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_cuda_poisoned_output_fully_written():
    for _ in range(3):
        torch.full((2 * 64 * 60 * 5 * 141 * 2,), float("nan"), device="cuda")
    inputs = make_inputs((2, 40, 12, 5, 141, 60, 40), torch.float32, "cuda", True)
    out = gwc_ops.cost_volume(*inputs, 60, 40)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.cpu(), reference.cost_volume(*[t.cpu() for t in inputs], 60, 40))


@pytest.mark.slow
@pytest.mark.parametrize("device", LARGE_DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float32], ids=str)
def test_past_2_31_elements(device, dtype):
    # No offset may wrap at 32 bits: GwcNet-gc's channels (G = 40, Cc = 12), output 2.26e9
    # elements.  Rows of the output and gradients against the op on those rows alone.
    b, c, cc, h, w, d, g = 1, 80, 12, 768, 960, 48, 40
    require_memory(device, 2 * b * (g + 2 * cc) * d * h * w * dtype.itemsize + 2**31)
    inputs = [
        torch.randn(b, k, h, w, dtype=dtype, device=device, requires_grad=True) for k in (c, c, cc, cc)
    ]
    assert_rows_match_op_on_rows(lambda *x: gwc_ops.cost_volume(*x, d, g), inputs)
