"""Checks of gwcnet.model.kernels (the fast path's Triton kernels) on CPU tensors, run by
tests/test_fast_path.py in a subprocess with ``TRITON_INTERPRET=1`` (Triton's interpreter must
be chosen before Triton is first imported).

Run as a script, it prints one JSON line: {check name: "ok" or the failure}. Importing it (as
the test module does, for the names) imports neither Triton nor the kernels.
"""

from __future__ import annotations

import copy
import json
import sys
import traceback
from pathlib import Path
from typing import Callable, Dict

import torch
from torch import nn

CHECKS: Dict[str, Callable[[], None]] = {}


def check(fn: Callable[[], None]) -> Callable[[], None]:
    CHECKS[fn.__name__] = fn
    return fn


def _block(dims, cin, cout, transposed=False):
    if dims == 3:
        conv = (nn.ConvTranspose3d(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=False)
                if transposed else nn.Conv3d(cin, cout, 3, padding=1, bias=False))
        bn = nn.BatchNorm3d(cout)
    else:
        conv, bn = nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout)
    with torch.no_grad():
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.5, 0.5)
        bn.running_mean.uniform_(-0.2, 0.2)
        bn.running_var.uniform_(0.5, 2.0)
    return nn.Sequential(conv, bn)


def _train_case(dims, shape, cout, relu, residual, transposed, momentum):
    from gwcnet.model import layers

    torch.manual_seed(0)
    block = _block(dims, shape[1], cout, transposed)
    block[1].momentum = momentum
    ref_block = copy.deepcopy(block)
    x = torch.randn(shape, dtype=torch.float64).float().requires_grad_()
    with torch.no_grad():
        out_shape = block[0](x).shape
    r = torch.randn(out_shape).requires_grad_() if residual else None
    y = layers.conv_bn(block, x, relu=relu, residual=r)
    assert type(y.grad_fn).__name__ == "_BatchNormActBackward", "the kernels did not run"
    ref = ref_block[1](ref_block[0](x))
    if residual:
        ref = ref + r
    ref = torch.relu(ref) if relu else ref
    assert y.is_contiguous(memory_format=layers._memory_format(y))
    torch.testing.assert_close(y, ref, rtol=1e-5, atol=1e-5)
    grad = torch.randn(out_shape)
    extra = [r] if residual else []
    got = torch.autograd.grad(y, [x, block[0].weight, block[1].weight, block[1].bias] + extra,
                              grad)
    want = torch.autograd.grad(
        ref, [x, ref_block[0].weight, ref_block[1].weight, ref_block[1].bias] + extra, grad
    )
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-4)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(block[1], name), getattr(ref_block[1], name))


_TRAIN_CASES = {
    "conv3d_relu": (3, (2, 5, 3, 4, 6), 8, True, False, False),
    "conv3d_residual_relu_24_channels": (3, (1, 4, 2, 3, 5), 24, True, True, False),
    "deconv3d_residual_odd_batch": (3, (3, 6, 2, 2, 3), 8, False, True, True),
    "conv2d_residual": (2, (2, 3, 9, 7), 16, False, True, False),
    "conv2d_relu_many_tiles_40_channels": (2, (1, 5, 6, 33), 40, True, False, False),
}
for _name, _case in _TRAIN_CASES.items():
    for _momentum in (0.1, None):
        def _run(case=_case, momentum=_momentum):
            _train_case(*case, momentum)
        CHECKS[f"train_{_name}_momentum_{_momentum}"] = _run


@check
def statistics_survive_a_large_mean():
    from gwcnet.model import kernels

    # Mean 1000 x the deviation: E[x^2] - E[x]^2 in float32 would lose every digit.
    z = (1000.0 + torch.randn(3000, 8, dtype=torch.float64)).float()
    ones, zeros = torch.ones(8), torch.zeros(8)
    mean, invstd, _, _ = kernels.bn_stats(z, ones, zeros, None, None, 1e-5, 0.0)
    var = z.double().var(0, unbiased=False)
    torch.testing.assert_close(mean.double(), z.double().mean(0), rtol=1e-6, atol=0)
    torch.testing.assert_close(invstd.double(), (var + 1e-5).rsqrt(), rtol=1e-4, atol=0)


def _eval_case(relu, residual):
    from gwcnet.model import kernels
    from gwcnet.model import layers

    bn = _block(3, 4, 24)[1].eval()
    z = torch.randn(3, 24, 2, 3, 5)
    r = torch.randn_like(z) if residual else None
    y = kernels.bn_eval_apply(
        layers._rows(z), bn.weight, bn.bias, bn.running_mean, bn.running_var, bn.eps,
        None if r is None else layers._rows(r), relu, torch.float32,
    )
    with torch.no_grad():
        ref = bn(z) + (r if residual else 0)
    ref = torch.relu(ref) if relu else ref
    torch.testing.assert_close(layers._unrows(y, z.shape), ref, rtol=1e-5, atol=1e-5)


for _relu, _res in ((True, False), (True, True), (False, True)):
    CHECKS[f"eval_apply_relu_{_relu}_residual_{_res}"] = (
        lambda relu=_relu, res=_res: _eval_case(relu, res)
    )


@check
def bfloat16_storage_float32_statistics():
    from gwcnet.model import layers

    block = _block(3, 4, 8)
    ref_block = copy.deepcopy(block)
    x = torch.randn(2, 4, 3, 4, 6)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = layers.conv_bn(block, x, relu=True)
        ref = torch.relu(ref_block(x))
    assert y.dtype == ref.dtype == torch.bfloat16
    torch.testing.assert_close(y.float(), ref.float(), rtol=0.05, atol=0.05)
    torch.testing.assert_close(block[1].running_var, ref_block[1].running_var, rtol=1e-2,
                               atol=1e-3)


@check
def one_value_per_channel_is_rejected():
    from gwcnet.model import layers

    try:
        layers.conv_bn(_block(3, 2, 8), torch.randn(1, 2, 1, 1, 1))
    except ValueError as exc:
        assert "Expected more than 1 value per channel" in str(exc), exc
    else:
        raise AssertionError("no ValueError")


@check
def whole_model_train_step_matches_modules():
    sys.path.insert(0, str(Path(__file__).parent))
    from test_fast_path import _model, _pair, check_step

    check_step(_model(), *_pair(2))


def main() -> int:
    # The checkout this file belongs to, whatever else is installed.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from gwcnet.model import kernels
    from gwcnet.model import layers

    layers._cpu_kernels = kernels
    results = {}
    for name, fn in CHECKS.items():
        try:
            fn()
        except Exception:  # noqa: BLE001  (every failure is reported, by name, to the test)
            results[name] = traceback.format_exc(limit=6)
        else:
            results[name] = "ok"
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
