"""gwc_volume, concat_volume and soft_argmin as registered torch ops, together: opcheck
(schemas, fake kernels, autograd registration), torch.compile with fullgraph, meta tensors,
the device and gradient-shape checks, the build information.  The CUDA variants skip
without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import CUDA, DEVICES, assert_compiled_matches_eager, make_cost, make_features
from torch.testing._internal.optests import opcheck

import gwc_ops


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


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_inputs_on_the_cpu_and_cuda_are_refused():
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


def test_build_info():
    info = gwc_ops.build_info()
    assert info["openmp"] is not None
    assert info["torch"] == torch.__version__
    if CUDA:
        assert info["cuda"] is not None
