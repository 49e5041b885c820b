"""gwc_ops.upsample_soft_argmin (the fused disparity head) against the three-step reference
(F.interpolate trilinear, softmax, soft-argmin): forward, entropy, backward, dtypes, layouts,
awkward sizes, bad input, opcheck, torch.compile, determinism, memory.  The CUDA variants
skip without a GPU."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from conftest import (
    CUDA,
    DEVICES,
    FLOAT_DTYPES,
    assert_close_as_precise_as_reference,
    assert_compiled_matches_eager,
    assert_independent_of_thread_count,
    capture_and_replay,
    grads,
    to_reference_dtype,
)
from torch.testing._internal.optests import opcheck

import gwc_ops
from gwc_ops import reference

# (B, D', H', W', D, H, W)
SHAPES = [
    (1, 4, 3, 5, 16, 12, 20),  # exactly 4x, as in GwcNet
    (2, 3, 2, 4, 9, 7, 11),  # sizes not a multiple of the low resolution
    (1, 1, 3, 4, 5, 6, 8),  # D' = 1
    (1, 3, 1, 4, 12, 1, 16),  # H' = 1 and H = 1
    (1, 3, 2, 1, 12, 8, 3),  # W' = 1
    (1, 5, 4, 6, 3, 3, 4),  # downsampling on every axis
    (1, 2, 2, 2, 1, 1, 1),  # D = H = W = 1
    (1, 12, 4, 8, 48, 16, 32),  # GwcNet's ratio at a small size, several cells per row
    (0, 3, 2, 3, 12, 8, 12),  # B = 0
]
SHAPE_IDS = ["B{}Dl{}Hl{}Wl{}D{}H{}W{}".format(*s) for s in SHAPES]
LAYOUTS = ["5d", "4d", "strided"]


def make_low_cost(shape, dtype, device, layout, scale=4.0, requires_grad=False):
    """Low-resolution cost [B, 1, D', H', W'] (5d, strided) or [B, D', H', W'] (4d)."""
    b, dl, hl, wl = shape[:4]
    if layout == "strided":
        t = torch.randn(b, wl, hl, dl, dtype=torch.float64).permute(0, 3, 2, 1).unsqueeze(1)
    else:
        t = torch.randn(b, 1, dl, hl, wl, dtype=torch.float64)
        if layout == "4d":
            t = t.squeeze(1)
    t = (t * scale).to(device=device, dtype=dtype)
    return t.requires_grad_(requires_grad)


def ref_head(cost, d, size):
    return reference.upsample_soft_argmin(cost, d, size)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_forward_matches_reference(device, dtype, layout, shape):
    b, _, _, _, d, h, w = shape
    cost = make_low_cost(shape, dtype, device, layout)
    out = gwc_ops.upsample_soft_argmin(cost, d, (h, w))
    assert out.shape == (b, h, w) and out.dtype == dtype and out.device.type == device
    ref64 = ref_head(to_reference_dtype(cost), d, (h, w))
    ref = ref_head(cost.detach().cpu(), d, (h, w))
    assert_close_as_precise_as_reference(out.cpu(), ref, ref64)


def test_float32_matches_reference_at_gwcnet_ratio():
    # The model's fixture tolerance is 1e-3 px: the fused head must track the float32
    # reference far closer than that at GwcNet's D' = D / 4 upsampling.
    cost = make_low_cost((2, 48, 6, 10), torch.float32, "cpu", "5d", scale=6.0)
    out = gwc_ops.upsample_soft_argmin(cost, 192, (24, 40))
    ref = ref_head(cost, 192, (24, 40))
    assert (out - ref).abs().max().item() < 1e-4


def test_huge_costs_match_torch_interpolation():
    # With costs ~1e9 one ulp of the upsampled cost is ~100, so a softmax near a tie flips
    # unless the upsampled values are ATen's bit for bit (same taps, same FMAs): e.g. the last
    # planes, whose disparity taps are clamped to one low-resolution plane, must tie exactly.
    cost = make_low_cost((2, 12, 5, 7), torch.float32, "cpu", "5d", scale=1e9)
    for d, size in ((48, (20, 28)), (37, (13, 23))):
        out = gwc_ops.upsample_soft_argmin(cost, d, size)
        assert (out - ref_head(cost, d, size)).abs().max().item() < 1e-3


@pytest.mark.parametrize("device", DEVICES)
def test_large_costs_stay_finite(device):
    cost = make_low_cost((2, 6, 3, 4), torch.float64, device, "5d", scale=1e4)
    out = gwc_ops.upsample_soft_argmin(cost.float(), 24, (12, 16))
    ref = ref_head(cost.cpu(), 24, (12, 16))
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.cpu().double(), ref, atol=1e-3, rtol=1e-5)


# ---------------------------------------------------------------------------------------
# Entropy.


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=str)
@pytest.mark.parametrize("shape", SHAPES[:3] + SHAPES[5:], ids=SHAPE_IDS[:3] + SHAPE_IDS[5:])
def test_entropy_matches_reference(device, dtype, shape):
    b, _, _, _, d, h, w = shape
    cost = make_low_cost(shape, dtype, device, "5d", requires_grad=True)
    disp, entropy = gwc_ops.upsample_soft_argmin(cost, d, (h, w), return_entropy=True)
    assert entropy.shape == (b, h, w) and entropy.dtype == dtype and not entropy.requires_grad
    torch.testing.assert_close(disp, gwc_ops.upsample_soft_argmin(cost, d, (h, w)), rtol=0, atol=0)
    up = F.interpolate(to_reference_dtype(cost), [d, h, w], mode="trilinear", align_corners=False)
    ref = reference.softmax_entropy(up.squeeze(1))
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    torch.testing.assert_close(entropy.detach().cpu().double(), ref, atol=tol * max(1.0, d), rtol=tol)


def test_entropy_bounds():
    # A uniform softmax has entropy log D, a (nearly) certain one 0.
    d = 16
    uniform = torch.zeros(1, 1, 4, 2, 2, dtype=torch.float64)
    _, ent = gwc_ops.upsample_soft_argmin(uniform, d, (4, 4), return_entropy=True)
    torch.testing.assert_close(ent, torch.full_like(ent, torch.log(torch.tensor(d * 1.0)).item()))
    peaked = torch.zeros(1, 1, 1, 2, 2, dtype=torch.float64).expand(1, 1, 4, 2, 2).clone()
    peaked[:, :, 2] = 1e4
    _, ent = gwc_ops.upsample_soft_argmin(peaked, 4, (2, 2), return_entropy=True)
    assert ent.abs().max().item() < 1e-9


# ---------------------------------------------------------------------------------------
# Backward.

GRAD_SHAPES = [
    (1, 3, 2, 3, 7, 5, 7),
    (2, 1, 1, 2, 3, 2, 5),
    (1, 4, 3, 3, 2, 2, 2),  # downsampling
    (1, 2, 2, 2, 8, 8, 8),  # 4x
]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("shape", GRAD_SHAPES, ids=str)
def test_gradcheck(device, layout, shape):
    d, h, w = shape[4:]
    cost = make_low_cost(shape, torch.float64, device, layout, scale=2.0, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: gwc_ops.upsample_soft_argmin(c, d, (h, w)), (cost,))


@pytest.mark.parametrize("device", DEVICES)
def test_gradcheck_through_entropy_variant(device):
    cost = make_low_cost((1, 3, 2, 3), torch.float64, device, "5d", requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda c: gwc_ops.upsample_soft_argmin(c, 7, (5, 7), return_entropy=True)[0], (cost,)
    )


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
@pytest.mark.parametrize("shape", SHAPES, ids=SHAPE_IDS)
def test_backward_matches_reference(device, dtype, shape):
    b, _, _, _, d, h, w = shape
    cost = make_low_cost(shape, dtype, device, "5d")
    grad_out = torch.randn(b, h, w, dtype=torch.float64)
    f = lambda c: gwc_ops.upsample_soft_argmin(c, d, (h, w))  # noqa: E731
    r = lambda c: ref_head(c, d, (h, w))  # noqa: E731
    ours = grads(f, [cost], grad_out.to(device=device, dtype=dtype))[0]
    ref64 = grads(r, [to_reference_dtype(cost)], grad_out)[0]
    ref = grads(r, [cost.cpu()], grad_out.to(dtype))[0]
    assert ours.shape == cost.shape
    assert_close_as_precise_as_reference(ours.cpu(), ref, ref64)


def test_double_backward_raises():
    cost = make_low_cost((1, 3, 2, 3), torch.float64, "cpu", "5d", requires_grad=True)
    out = gwc_ops.upsample_soft_argmin(cost, 7, (5, 7))
    (g,) = torch.autograd.grad((out**2).sum(), cost, create_graph=True)
    with pytest.raises(RuntimeError, match="double backward"):
        g.sum().backward()


def test_saves_no_full_resolution_tensor():
    # Autograd keeps the low-resolution cost and two statistics per pixel, nothing of size D*H*W.
    b, dl, hl, wl, d, h, w = 2, 12, 4, 8, 48, 16, 32
    cost = make_low_cost((b, dl, hl, wl), torch.float32, "cpu", "5d", requires_grad=True)
    saved = []
    with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t.numel()) or t, lambda t: t):
        gwc_ops.upsample_soft_argmin(cost, d, (h, w))
    assert sum(saved) <= cost.numel() + 2 * b * h * w, saved


# ---------------------------------------------------------------------------------------
# Bad input.

BAD = [
    (lambda c: (c[0, 0], 8, (4, 4)), "5-D tensor \\[B, 1, D', H', W'\\] or a 4-D tensor"),
    (lambda c: (c.expand(1, 2, 3, 2, 2), 8, (4, 4)), "5-D tensor \\[B, 1, D', H', W'\\]"),
    (lambda c: (c.int(), 8, (4, 4)), "floating-point"),
    (lambda c: (c[:, :, :0], 8, (4, 4)), "D', H', W' >= 1"),
    (lambda c: (c[..., :0], 8, (4, 4)), "D', H', W' >= 1"),
    (lambda c: (c, 0, (4, 4)), "max_disp >= 1"),
    (lambda c: (c, 8, (0, 4)), "H, W >= 1"),
    (lambda c: (c, 8, (4, 4, 4)), "size"),
]


@pytest.mark.parametrize("case", range(len(BAD)))
@pytest.mark.parametrize("meta", [False, True], ids=["eager", "meta"])
def test_bad_input(case, meta):
    cost = torch.zeros(1, 1, 3, 2, 2, device="meta" if meta else "cpu")
    make_args, message = BAD[case]
    with pytest.raises(RuntimeError, match=message):
        gwc_ops.upsample_soft_argmin(*make_args(cost))


def test_backward_op_bad_stats():
    cost = torch.zeros(1, 1, 3, 2, 2)
    _, stats, _ = torch.ops.gwc_ops._upsample_soft_argmin_forward(cost, 8, [4, 4], False)
    grad = torch.zeros(1, 4, 4)
    with pytest.raises(RuntimeError, match="expected stats of shape"):
        torch.ops.gwc_ops._upsample_soft_argmin_backward(grad, cost, stats[:, :, :2], 8)
    with pytest.raises(RuntimeError, match="expected stats of dtype"):
        torch.ops.gwc_ops._upsample_soft_argmin_backward(grad, cost, stats.double(), 8)
    with pytest.raises(RuntimeError, match="expected grad of shape"):
        torch.ops.gwc_ops._upsample_soft_argmin_backward(torch.zeros(2, 4, 4), cost, stats, 8)


# ---------------------------------------------------------------------------------------
# Registration: opcheck, torch.compile, meta tensors.


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("requires_grad", [False, True])
def test_opcheck(device, requires_grad):
    cost = make_low_cost((2, 3, 2, 3), torch.float32, device, "5d", requires_grad=requires_grad)
    opcheck(torch.ops.gwc_ops.upsample_soft_argmin.default, (cost, 9, [7, 11]))
    opcheck(torch.ops.gwc_ops.upsample_soft_argmin_entropy.default, (cost, 9, [7, 11]))
    if not requires_grad:
        for with_entropy in (False, True):
            opcheck(torch.ops.gwc_ops._upsample_soft_argmin_forward.default, (cost, 9, [7, 11], with_entropy))
        disp, stats, _ = torch.ops.gwc_ops._upsample_soft_argmin_forward(cost, 9, [7, 11], False)
        opcheck(torch.ops.gwc_ops._upsample_soft_argmin_backward.default, (torch.randn_like(disp), cost, stats, 9))


def head(cost, feat):
    """A toy network tail: a learned cost, the fused head, and the entropy for a loss weight."""
    disp, entropy = gwc_ops.upsample_soft_argmin(cost * feat.mean(), 12, (feat.shape[2], feat.shape[3]), True)
    return disp * (1 + entropy.detach())


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dynamic", [False, True], ids=["static", "dynamic"])
def test_torch_compile_fullgraph(device, dynamic):
    cost = make_low_cost((2, 3, 2, 3), torch.float32, device, "5d", requires_grad=True)
    feat = torch.randn(2, 4, 8, 12, device=device, requires_grad=True)
    assert_compiled_matches_eager(head, (cost, feat), dynamic)


def test_meta_tensors_give_shapes():
    cost = torch.empty(2, 1, 12, 5, 7, device="meta")
    assert gwc_ops.upsample_soft_argmin(cost, 48, (20, 28)).shape == (2, 20, 28)
    disp, ent = gwc_ops.upsample_soft_argmin(cost[:, 0], 48, (20, 28), return_entropy=True)
    assert disp.shape == ent.shape == (2, 20, 28)


def test_cpp_api_and_entropy_op_through_dispatcher():
    cost = make_low_cost((1, 3, 2, 3), torch.float64, "cpu", "4d")
    disp, ent = torch.ops.gwc_ops.upsample_soft_argmin_entropy(cost, 7, [5, 7])
    disp2, stats, ent2 = torch.ops.gwc_ops._upsample_soft_argmin_forward(cost, 7, [5, 7], True)
    assert torch.equal(disp, disp2) and torch.equal(ent, ent2)
    assert torch.equal(stats[1].to(disp.dtype), disp)


# ---------------------------------------------------------------------------------------
# Determinism and thread-count independence.


def run_head(cost, d=40, size=(37, 45)):
    c = cost.detach().clone().requires_grad_()
    out, ent = gwc_ops.upsample_soft_argmin(c, d, size, return_entropy=True)
    out.backward(torch.arange(out.numel(), device=out.device).view_as(out) % 5 - 2.0)
    return [out.detach(), ent, c.grad]


def test_results_independent_of_thread_count():
    cost = make_low_cost((2, 10, 9, 11), torch.float32, "cpu", "5d")
    assert_independent_of_thread_count(lambda: run_head(cost))


@pytest.mark.parametrize("device", DEVICES)
def test_backward_is_deterministic(device):
    cost = make_low_cost((2, 10, 9, 11), torch.float32, device, "5d")
    for a, b in zip(run_head(cost), run_head(cost)):
        assert torch.equal(a, b)


# ---------------------------------------------------------------------------------------
# CUDA specifics.


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
def test_cpu_cuda_parity(dtype):
    cost = make_low_cost((2, 12, 9, 17), dtype, "cpu", "5d")
    cpu = run_head(cost, 48, (36, 68))
    gpu = run_head(cost.cuda(), 48, (36, 68))
    tol = {torch.float64: 1e-12, torch.float32: 1e-5}.get(dtype, 2e-2)
    for a, b in zip(cpu, gpu):
        torch.testing.assert_close(b.cpu(), a, atol=tol * max(1.0, a.abs().max().item()), rtol=tol)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_cuda_gwcnet_size_against_reference():
    # GwcNet's training head at B2: [2, 1, 48, 64, 128] -> [2, 256, 512], D = 192.
    cost = make_low_cost((2, 48, 64, 128), torch.float32, "cuda", "5d")
    grad_out = torch.randn(2, 256, 512, device="cuda")
    f = lambda c: gwc_ops.upsample_soft_argmin(c, 192, (256, 512))  # noqa: E731
    r = lambda c: ref_head(c, 192, (256, 512))  # noqa: E731
    (ours,), (ref,) = grads(f, [cost], grad_out), grads(r, [cost.double()], grad_out.double())
    torch.testing.assert_close(f(cost).double(), r(cost.double()), atol=2e-3, rtol=0)
    torch.testing.assert_close(ours.double(), ref, atol=1e-5 * ref.abs().max().item(), rtol=1e-4)


@pytest.mark.skipif(not CUDA or torch.cuda.device_count() < 2, reason="needs 2 GPUs")
def test_second_gpu_while_first_is_current():
    torch.cuda.set_device(0)
    cost = make_low_cost((1, 6, 5, 7), torch.float32, "cuda:1", "5d")
    outs = run_head(cost, 24, (20, 28))
    ref = run_head(cost.cpu(), 24, (20, 28))
    for a, b in zip(outs, ref):
        assert a.device == torch.device("cuda:1")
        torch.testing.assert_close(a.cpu(), b, atol=1e-4, rtol=1e-5)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_cuda_graph_capture():
    cost = make_low_cost((2, 6, 5, 7), torch.float32, "cuda", "5d", requires_grad=True)

    def step():
        cost.grad = None  # a fresh gradient each step, also for the eager run after the replay
        out = gwc_ops.upsample_soft_argmin(cost, 24, (20, 28))
        out.sum().backward()
        return out.detach().clone(), cost.grad.clone()

    (out, grad), (expected_out, expected_grad) = capture_and_replay(step, (cost,))
    torch.testing.assert_close(out, expected_out)
    torch.testing.assert_close(grad, expected_grad)
