"""GwcNet model: architecture-exactness with the authors' code, fused vs reference operators,
variants and argument checking."""

from __future__ import annotations

import copy
import math
import os
import pickle
import re
import subprocess
import sys

import pytest
import torch
from authors_fixtures import NAMES, authors_checkpoint, load_io, needs_fixtures, state_dict_keys  # noqa: F401
from conftest import DEVICES

import gwcnet
from gwcnet.inference.export import untrained_model
from gwcnet.model.network import disparity_loss
from gwcnet.model.ops import IMPLS, get_ops

# Largest |error| against the authors' float64 outputs: float64 rounding (about 1e-10 px), and
# float32 rounding amplified by the network (about 1e-2 px in train mode, where BatchNorm
# normalises by batch statistics).
FIXTURE_TOL_PX = {torch.float64: 1e-8, torch.float32: 2e-2}


def _impl_available(impl: str) -> bool:
    try:
        get_ops(impl)
    except ImportError:
        return False
    return True


def _impl_param(impl: str):
    return pytest.param(
        impl,
        marks=pytest.mark.skipif(
            not _impl_available(impl),
            reason=f"impl={impl!r}: gwc_ops (with its compiled extension gwc_ops/_C) is not "
            f"importable; build it with `pip install -e .`",
        ),
    )


ALL_IMPLS = [_impl_param(impl) for impl in IMPLS]
needs_both_impls = pytest.mark.skipif(
    not all(map(_impl_available, IMPLS)),
    reason="needs both impls: gwc_ops with its compiled extension is not importable",
)


def _small_model(name: str, impl: str = "reference", **kwargs) -> gwcnet.GwcNet:
    kwargs.setdefault("maxdisp", 48)
    kwargs.setdefault("base_channels", 8)
    return gwcnet.build_model(name, impl=impl, **kwargs)


def _stereo_pair(batch: int, height: int, width: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    left = torch.randn(batch, 3, height, width, generator=gen)
    # A shifted copy plus noise, so the correlation volume has a real match to find.
    right = torch.roll(left, shifts=-3, dims=3) + 0.1 * torch.randn(left.shape, generator=gen)
    return left, right


# --- the authors' fixtures -----------------------------------------------------------------


@needs_fixtures
@pytest.mark.parametrize("name", NAMES)
def test_state_dict_matches_authors_keys_and_shapes(name):
    expected = state_dict_keys(name)
    model = gwcnet.build_model(name, impl="reference")
    got = {f"module.{k}": list(v.shape) for k, v in model.state_dict().items()}
    assert sorted(set(got) - set(expected)) == []
    assert sorted(set(expected) - set(got)) == []
    assert got == expected


@pytest.mark.slow
@needs_fixtures
@pytest.mark.filterwarnings("ignore:TF32 acceleration on top of oneDNN")
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("mode", ["eval", "train"])
@pytest.mark.parametrize("impl", ALL_IMPLS)
@pytest.mark.parametrize("name", NAMES)
def test_reproduces_authors_outputs(name, impl, mode, dtype, authors_checkpoint):
    model = gwcnet.load_model(authors_checkpoint(name), impl=impl).to(dtype)
    io = load_io(name)
    # Training mode on the freshly loaded model: BatchNorm uses the batch statistics.
    model.train(mode == "train")
    # ATen's own convolutions, not oneDNN's: oneDNN's float32 algorithms round more coarsely
    # (gwcnet-g, train mode: 2.2e-2 px at 6 of 32768 pixels with them, 7.6e-3 px without, on a
    # 2-core x86 CI machine), and the bound judges this model, not a convolution library.
    with torch.no_grad(), torch.backends.mkldnn.flags(enabled=False):
        preds = model(io["left"].to(dtype), io["right"].to(dtype))
    expected = io[mode]
    assert len(preds) == len(expected) == (4 if mode == "train" else 1)
    for pred, exp in zip(preds, expected):
        assert pred.shape == exp.shape and pred.dtype == dtype
    errors = [(p.double() - e.double()).abs().max().item() for p, e in zip(preds, expected)]
    assert max(errors) < FIXTURE_TOL_PX[dtype], (
        f"{name} {impl} {mode} {dtype}: max |error| per output {errors}"
    )


# --- fused vs reference --------------------------------------------------------------------


@pytest.mark.slow
@needs_both_impls
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", NAMES)
def test_fused_matches_reference_forward_and_parameter_gradients(name, device):
    initial = _small_model(name)
    # Running statistics = the training pass's batch statistics (a cumulative average over one
    # pass), so the eval pass is well conditioned; with the default momentum a freshly
    # initialised network's eval costs are huge and the softmax flips between near-ties.
    for m in initial.modules():
        if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            m.momentum = None
    left, right = (t.to(device) for t in _stereo_pair(1, 64, 128))
    gt = torch.rand(1, 64, 128, device=device) * initial.maxdisp

    results = {}
    # Deterministic full-precision convolutions, so the two runs differ only in the operators.
    with torch.backends.cudnn.flags(enabled=True, benchmark=False, deterministic=True,
                                    allow_tf32=False):
        for impl in IMPLS:
            # A fresh copy per impl: the training pass updates the BatchNorm running statistics
            # that the eval pass then uses.
            model = copy.deepcopy(initial).to(device).set_impl(impl).train()
            preds = model(left, right)
            disparity_loss(preds, gt, model.maxdisp).backward()
            grads = {n: p.grad for n, p in model.named_parameters()}
            with torch.no_grad():
                eval_pred = model.eval()(left, right)[0]
            results[impl] = ([p.detach() for p in preds], grads, eval_pred)

    (ref_preds, ref_grads, ref_eval), (fu_preds, fu_grads, fu_eval) = (
        results["reference"],
        results["fused"],
    )
    assert (fu_eval - ref_eval).abs().max().item() < 1e-3
    for fu, ref in zip(fu_preds, ref_preds):
        assert (fu - ref).abs().max().item() < 1e-3
    assert fu_grads.keys() == ref_grads.keys()
    # The ops' float32 rounding, amplified by the backward through the network: largest at
    # the first layers (1.6e-3 of the largest value, elementwise, for gwcnet-g on an H100;
    # relative L2 2.1e-3 for gwcnet-gc's first BatchNorm bias on an H200).  A wrong gradient
    # is off by order 1.
    for n, ref in ref_grads.items():
        diff = fu_grads[n] - ref
        rel = (diff.norm() / ref.norm().clamp_min(1e-30)).item()
        scale, err = ref.abs().max().item(), diff.abs().max().item()
        assert rel <= 5e-3 and err <= 1e-2 * scale + 1e-7, (
            f"gradient of {n}: relative L2 {rel:.3g}, max |diff| {err:.3g}, max |ref| {scale:.3g}"
        )


@needs_both_impls
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", NAMES)
def test_fused_matches_reference_in_eval_mode_with_fixed_statistics(name, device):
    """Eval mode with fixed running statistics and costs of order 1 (the weights of
    export.untrained_model): unlike train mode, where BatchNorm normalises any scale of the
    cost volume away, every layer here sees the volume's values, so a fused volume off by a
    factor (x4: 15-22 px) or a wrong head fails.  Measured on a 2-core x86 CPU: at most
    5e-5 px apart, parameter gradients at most 2.6e-6 apart (relative L2)."""
    left, right = (t.to(device) for t in _stereo_pair(1, 64, 128))
    gt = torch.rand(1, 64, 128, generator=torch.Generator().manual_seed(1)).to(device) * 48
    results = {}
    with torch.backends.cudnn.flags(enabled=True, benchmark=False, deterministic=True,
                                    allow_tf32=False):
        for impl in IMPLS:
            model = untrained_model(name, 48, impl, base_channels=8).to(device)
            (pred,) = model(left, right)
            torch.nn.functional.smooth_l1_loss(pred, gt).backward()
            results[impl] = (pred.detach(), {n: p.grad for n, p in model.named_parameters()
                                             if p.grad is not None})
    (ref, ref_grads), (fused, fused_grads) = results["reference"], results["fused"]
    assert (fused - ref).abs().max().item() < 2e-4
    assert fused_grads.keys() == ref_grads.keys() and len(ref_grads) > 200
    for n, g in ref_grads.items():
        rel = ((fused_grads[n] - g).norm() / g.norm().clamp_min(1e-30)).item()
        assert rel < 5e-5, f"gradient of {n}: relative L2 {rel:.3g}"


# --- structure, variants, init ---------------------------------------------------------------


@pytest.mark.parametrize(
    "base, groups, concat", [(32, 40, 12), (16, 20, 6), (8, 10, 3), (4, 5, 1), (2, 2, 1)]
)
def test_reduced_variants_scale_volume_and_3d_network(base, groups, concat):
    model = gwcnet.build_model("gwcnet-gc", maxdisp=16, impl="reference", base_channels=base)
    assert model.variant == {"base_channels": base, "num_groups": groups, "concat_channels": concat}
    assert model.dres0[0][0].weight.shape == (base, groups + 2 * concat, 3, 3, 3)
    assert model.dres2.conv3[0][0].weight.shape[0] == 4 * base
    assert model.classif3[2].weight.shape == (1, base, 3, 3, 3)
    assert model.feature_extraction.lastconv[2].weight.shape[0] == concat
    left, right = _stereo_pair(1, 32, 64)
    model.eval()
    with torch.no_grad():
        (pred,) = model(left, right)
    assert pred.shape == (1, 32, 64)
    assert torch.isfinite(pred).all() and pred.min() >= 0 and pred.max() <= 15


def test_gwcnet_g_variant_has_no_concat_volume():
    model = _small_model("gwcnet-g", base_channels=16)
    assert model.variant == {"base_channels": 16, "num_groups": 20, "concat_channels": 0}
    assert model.feature_extraction.lastconv is None
    assert not any("lastconv" in k for k in model.state_dict())


def test_explicit_groups_and_concat_channels():
    model = _small_model("gwcnet-gc", num_groups=16, concat_channels=4)
    assert model.dres0[0][0].weight.shape[1] == 16 + 8


def test_train_mode_returns_four_outputs_eval_one():
    model = _small_model("gwcnet-gc")
    left, right = _stereo_pair(2, 32, 64)
    with torch.no_grad():
        train_preds = model.train()(left, right)
        eval_preds = model.eval()(left, right)
    assert isinstance(train_preds, list) and len(train_preds) == 4
    assert isinstance(eval_preds, list) and len(eval_preds) == 1
    assert all(p.shape == (2, 32, 64) for p in train_preds + eval_preds)


def test_eval_batches_both_images_like_separate_passes():
    model = _small_model("gwcnet-gc").eval()
    left, right = _stereo_pair(2, 32, 64)
    with torch.no_grad():
        (gwc_l, cat_l), (gwc_r, cat_r) = model._features(left, right)
        sep_l, sep_r = model.feature_extraction(left), model.feature_extraction(right)
    for got, want in [(gwc_l, sep_l[0]), (cat_l, sep_l[1]), (gwc_r, sep_r[0]), (cat_r, sep_r[1])]:
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_bf16_autocast_gives_float32_disparity():
    model = _small_model("gwcnet-gc").eval()
    left, right = _stereo_pair(1, 32, 64)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        (pred,) = model(left, right)
    assert pred.dtype == torch.float32 and torch.isfinite(pred).all()


@pytest.mark.parametrize("impl", ALL_IMPLS)
@pytest.mark.parametrize(
    "dtype, out_dtype",
    [(torch.float64, torch.float64), (torch.float32, torch.float32),
     (torch.bfloat16, torch.float32), (torch.float16, torch.float32)],
)
def test_disparity_head_keeps_full_precision_and_upcasts_half_types(impl, dtype, out_dtype):
    """The head computes in float32 (float64 for float64) whatever the cost's type: judged
    against float64 on the same (rounded) cost, over maxdisp 192's planes.  float32 gives at
    most 1.0e-4 px here (both impls, 5 seeds); a head computed in bfloat16 is 0.35 px off, so
    the bound 5e-4 px tells them apart."""
    gen = torch.Generator().manual_seed(0)
    cost = (2 * torch.randn(1, 1, 48, 4, 8, dtype=torch.float64, generator=gen)).to(dtype)
    pred = get_ops(impl).disparity_head(cost, 192, (16, 32))
    assert pred.dtype == out_dtype and pred.shape == (1, 16, 32)
    exact = get_ops("reference").disparity_head(cost.double(), 192, (16, 32))
    tol = 1e-12 if dtype == torch.float64 else 5e-4
    assert (pred.double() - exact).abs().max().item() < tol


def test_weight_init_follows_authors():
    torch.manual_seed(0)
    model = gwcnet.build_model("gwcnet-g", impl="reference")
    conv = model.dres2.conv4[0][0]  # 128 -> 128, 3x3x3
    expected_std = math.sqrt(2.0 / (27 * conv.out_channels))
    assert abs(conv.weight.std().item() / expected_std - 1) < 0.02
    assert abs(conv.weight.mean().item()) < 0.1 * expected_std
    conv2d = model.feature_extraction.layer3[0].downsample[0]  # 1x1
    assert abs(conv2d.weight.std().item() / math.sqrt(2.0 / conv2d.out_channels) - 1) < 0.05
    for m in model.modules():
        if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            assert torch.all(m.weight == 1) and torch.all(m.bias == 0)


# --- impl switching ----------------------------------------------------------------------------


def test_impl_can_be_changed_on_a_built_model():
    model = _small_model("gwcnet-g")
    assert model.impl == "reference"
    assert model.set_impl("reference") is model
    with pytest.raises(ValueError, match="impl must be one of 'fused', 'reference'; got 'cuda'"):
        model.impl = "cuda"
    assert model.impl == "reference"
    assert "impl='reference'" in repr(model)


def test_model_copies_and_pickles_with_its_impl():
    model = _small_model("gwcnet-gc")
    for clone in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        assert clone.impl == model.impl and clone.name == "gwcnet-gc"
        assert clone.variant == model.variant and clone.maxdisp == 48


# --- argument errors ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"name": "gwcnet"}, "name must be one of 'gwcnet-g', 'gwcnet-gc'; got 'gwcnet'"),
        ({"name": "gwcnet-g", "impl": "cuda"}, "impl must be one of 'fused', 'reference'"),
        ({"name": "gwcnet-g", "maxdisp": 100}, "maxdisp must be a positive multiple of 16"),
        ({"name": "gwcnet-g", "maxdisp": 0}, "maxdisp must be a positive multiple of 16"),
        ({"name": "gwcnet-g", "base_channels": 0}, "base_channels must be a positive int"),
        ({"name": "gwcnet-g", "num_groups": 7}, "num_groups must be a positive divisor of the 320"),
        # The default num_groups of base_channels 3 does not divide: say which argument chose it.
        ({"name": "gwcnet-gc", "base_channels": 3},
         "base_channels 3 gives num_groups 3 (max(1, 40 * base_channels // 32)), which does not "
         "divide the 320 feature channels"),
        ({"name": "gwcnet-g", "concat_channels": 12}, "concat_channels must be 0 or None"),
        ({"name": "gwcnet-gc", "concat_channels": -1}, "concat_channels must be a positive int"),
    ],
)
def test_build_model_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        gwcnet.build_model(**kwargs)


@pytest.mark.parametrize(
    "left_shape, right_shape, message",
    [
        ((1, 3, 50, 64), (1, 3, 50, 64), "multiples of 16; got H=50, W=64"),
        ((1, 3, 32, 72), (1, 3, 32, 72), "multiples of 16; got H=32, W=72"),
        ((1, 1, 16, 16), (1, 1, 16, 16), r"must be \[B, 3, H, W\]; got shape \[1, 1, 16, 16\]"),
        ((1, 3, 32, 64), (1, 3, 32, 48), "left and right must have the same shape"),
    ],
)
def test_forward_rejects_bad_input_sizes(left_shape, right_shape, message):
    model = _small_model("gwcnet-g")
    with pytest.raises(ValueError, match=message):
        model(torch.zeros(left_shape), torch.zeros(right_shape))


# --- the training loss -------------------------------------------------------------------------


def test_disparity_loss_masks_invalid_pixels():
    gt = torch.tensor([[[0.0, 5.0, 47.0, 48.0, float("inf")]]])
    preds = [torch.full_like(gt, 6.0, requires_grad=True) for _ in range(4)]
    loss = disparity_loss(preds, gt, maxdisp=48)
    # valid pixels: 5 (|err| 1 -> smooth-L1 0.5) and 47 (|err| 41 -> 40.5); mean 20.5
    assert loss.item() == pytest.approx(20.5 * (0.5 + 0.5 + 0.7 + 1.0))
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in preds)
    assert preds[3].grad[0, 0, [0, 3, 4]].eq(0).all()
    empty = disparity_loss([torch.ones(1, 2, 2)] * 4, torch.zeros(1, 2, 2), maxdisp=48)
    assert empty.item() == 0.0


# --- lazy gwcnet.predict -----------------------------------------------------------------------


def _run_python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )


def test_import_gwcnet_does_not_import_predict_or_the_cli():
    code = ("import sys, gwcnet; "
            "print(sorted(m for m in sys.modules if m.startswith(('gwcnet.inference', "
            "'gwcnet.cli', 'gwcnet.training', 'gwcnet.data'))))")
    proc = _run_python(code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "first", ["gwcnet.predict", "importlib.import_module('gwcnet.inference.predict')"]
)
def test_gwcnet_predict_is_the_function_in_either_import_order(first):
    code = (
        "import importlib, types, gwcnet\n"
        f"x = {first}\n"
        "import gwcnet.inference.predict\n"
        "mod = importlib.import_module('gwcnet.inference.predict')\n"
        "assert gwcnet.predict is mod.predict, gwcnet.predict\n"
        "assert callable(gwcnet.predict) and not isinstance(gwcnet.predict, types.ModuleType)\n"
    )
    proc = _run_python(code)
    assert proc.returncode == 0, proc.stderr
