"""gwc_volume, concat_volume and soft_argmin give the same bits however they run: on one CPU
thread or several, twice in a row, captured in a CUDA graph and replayed; and CPU and CUDA
(and a second GPU) agree.  The CUDA variants skip without a GPU."""

from __future__ import annotations

import pytest
import torch
from conftest import (
    CUDA,
    DEVICES,
    FLOAT_DTYPES,
    assert_independent_of_thread_count,
    capture_and_replay,
    make_cost,
    make_features,
)

import gwc_ops


def run_all(left, right, cost):
    outs = []
    for fn in (
        lambda a, b: gwc_ops.gwc_volume(a, b, 11, 2),
        lambda a, b: gwc_ops.concat_volume(a, b, 11),
    ):
        a, b = left.detach().clone().requires_grad_(), right.detach().clone().requires_grad_()
        out = fn(a, b)
        ramp = torch.arange(out.numel(), device=out.device).view_as(out) % 3
        out.backward(torch.ones_like(out) * 0.5 + ramp)
        outs += [out.detach(), a.grad, b.grad]
    c = cost.detach().clone().requires_grad_()
    out = gwc_ops.soft_argmin(c)
    out.backward(torch.ones_like(out))
    return outs + [out.detach(), c.grad]


def test_volumes_and_soft_argmin_give_the_same_bits_on_one_thread_and_several():
    left, right = make_features((2, 8, 13, 29), torch.float32, "cpu", True)
    cost = make_cost((2, 11, 13, 29), torch.float32, "cpu", True)
    assert_independent_of_thread_count(lambda: run_all(left, right, cost))


@pytest.mark.parametrize("device", DEVICES)
def test_volumes_and_soft_argmin_give_the_same_bits_twice(device):
    left, right = make_features((2, 16, 9, 150), torch.float32, device, True)
    cost = make_cost((2, 60, 9, 150), torch.float32, device, True)
    for a, b in zip(run_all(left, right, cost), run_all(left, right, cost)):
        assert torch.equal(a, b)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=str)
def test_cuda_matches_the_cpu_in_every_dtype(dtype):
    left, right = make_features((2, 40, 7, 70), dtype, "cpu", True)
    cost = make_cost((2, 48, 7, 70), dtype, "cpu", True)
    cpu = run_all(left, right, cost)
    gpu = run_all(left.cuda(), right.cuda(), cost.cuda())
    tol = {torch.float64: 1e-12, torch.float32: 1e-5}.get(dtype, 2e-2)
    for a, b in zip(cpu, gpu):
        torch.testing.assert_close(b.cpu(), a, atol=tol * max(1.0, a.abs().max().item()), rtol=tol)


@pytest.mark.skipif(not CUDA or torch.cuda.device_count() < 2, reason="needs 2 GPUs")
def test_ops_run_on_a_second_gpu_while_the_first_is_current():
    torch.cuda.set_device(0)
    left, right = make_features((1, 8, 5, 40), torch.float32, "cuda:1", True)
    cost = make_cost((1, 7, 5, 40), torch.float32, "cuda:1", True)
    outs = run_all(left, right, cost)
    ref = run_all(left.cpu(), right.cpu(), cost.cpu())
    for a, b in zip(outs, ref):
        assert a.device == torch.device("cuda:1")
        torch.testing.assert_close(a.cpu(), b, atol=1e-4, rtol=1e-5)


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
def test_a_replayed_cuda_graph_gives_the_eager_result():
    left, right = make_features((2, 8, 6, 50), torch.float32, "cuda", True, True)
    cost = make_cost((2, 12, 6, 50), torch.float32, "cuda", True).requires_grad_()

    def step():
        vol = gwc_ops.gwc_volume(left, right, 12, 4) + gwc_ops.concat_volume(left, right, 12)[:, :4]
        out = gwc_ops.soft_argmin(vol.mean(1) + cost)
        out.sum().backward()
        return out

    captured, expected = capture_and_replay(step, (left, right, cost))
    torch.testing.assert_close(captured, expected)
