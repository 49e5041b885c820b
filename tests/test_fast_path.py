"""The fast path (gwcnet.model.layers, gwcnet.model.kernels) against the modules path
(``fast=False``).

The same model computes the same function on both paths: outputs, parameter gradients and
BatchNorm running statistics in train mode, outputs in eval mode (float64 and float32, odd
batch sizes, both model names). The Triton kernels run on the GPU; here they also run on CPU
tensors under Triton's interpreter (``TRITON_INTERPRET=1``), which checks their logic (not their
speed) against torch's BatchNorm, including gradients, residuals and the running statistics.
Eval mode computes the BatchNorm from the live parameters and buffers: checked after
``load_state_dict`` and after an optimizer step. Activation checkpointing gives the same
gradients and updates the running statistics once.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import interpreted_kernels
import pytest
import torch
from torch import nn

import gwcnet
from gwcnet.model import layers
from gwcnet.model.network import disparity_loss

# float64: |fast - modules| <= FP64_RTOL * max |modules| (rounding only): the exactness test.
# float32: each path's error against the float64 modules path, the fast path's at most twice
# the modules' own plus LOW_ATOL x scale (outputs; BUFFER_ATOL for the running statistics, sums
# over thousands of values in another order on the channels-last path); gradients in relative
# L2 norm, over all parameters together (GRAD_RTOL) and per parameter (PARAM_RTOL). The
# gradient bounds are loose because of ReLUs: a few of the ~10^6 BatchNorm outputs of a
# step lie within float32 rounding of 0, and one that rounds to the other side on one path
# moves its whole contribution, a visible share of a layer's gradient on these small maps
# (measured: 0.3-0.6% of all gradients, 10% of one layer's, against 0.003% without a flip),
# while a wrong formula would be off by O(1).
FP64_RTOL = 1e-9
LOW_ATOL = 1e-5
BUFFER_ATOL = 2e-4
GRAD_RTOL = 2e-2
PARAM_RTOL = 0.25
# Eval mode, float32: fast against modules path, px (rounding amplified by the network, well
# inside the fixtures' 2e-2 px; 1.3e-3 seen on an H100 at 64x128).
EVAL_TOL_PX = 5e-3


def _model(name="gwcnet-gc", **kwargs) -> gwcnet.GwcNet:
    torch.manual_seed(0)
    kwargs.setdefault("maxdisp", 48)
    kwargs.setdefault("base_channels", 8)
    model = gwcnet.build_model(name, impl="reference", **kwargs)
    # Running statistics = the first batch's (momentum None, one batch): a freshly initialised
    # network's eval costs are otherwise huge and the softmax flips between near-ties.
    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.momentum = None
    return model


def _pair(batch, height=32, width=64, seed=0, device="cpu", dtype=torch.float32):
    gen = torch.Generator().manual_seed(seed)
    left = torch.randn(batch, 3, height, width, generator=gen, dtype=torch.float64)
    right = torch.roll(left, shifts=-3, dims=3) + 0.1 * torch.randn(left.shape, generator=gen,
                                                                     dtype=torch.float64)
    return left.to(device, dtype), right.to(device, dtype)


def _train_step(model, left, right):
    """Outputs, parameter gradients and buffers after one train-mode forward + backward."""
    model.train()
    preds = model(left, right)
    gt = torch.linspace(1, model.maxdisp - 1, left[:, 0].numel(), dtype=left.dtype,
                        device=left.device).view_as(left[:, 0])
    disparity_loss(preds, gt, model.maxdisp).backward()
    grads = {n: p.grad.detach().clone() for n, p in model.named_parameters()}
    buffers = {n: b.detach().clone() for n, b in model.named_buffers()}
    return [p.detach() for p in preds], grads, buffers


def _flat(step):
    preds, grads, buffers = step
    out = {f"output {i}": p for i, p in enumerate(preds)}
    out.update({f"gradient of {n}": g for n, g in grads.items()})
    out.update({f"buffer {n}": b for n, b in buffers.items() if b.is_floating_point()})
    return out


def check_step(model, left, right):
    """One train step of ``model`` on the fast path against the modules path (see above)."""
    fast_model, slow_model = copy.deepcopy(model), copy.deepcopy(model)
    fast_model.fast, slow_model.fast = True, False
    fast = _flat(_train_step(fast_model, left, right))
    slow = _flat(_train_step(slow_model, left, right))
    assert fast.keys() == slow.keys()
    if left.dtype == torch.float64:
        for key, s in slow.items():
            err = (fast[key] - s).abs().max().item()
            assert err <= FP64_RTOL * s.abs().max().item() + 1e-12, f"{key}: {err}"
        return
    exact_model = copy.deepcopy(model).double()
    exact_model.fast = False
    exact = _flat(_train_step(exact_model, left.double(), right.double()))
    errs = {}
    for key, e in exact.items():
        f, s = fast[key].double(), slow[key].double()
        if key.startswith("gradient"):
            norm = e.norm().item() + 1e-30
            errs[key] = ((f - e).norm().item() / norm, (s - e).norm().item() / norm)
            assert errs[key][0] <= PARAM_RTOL, f"{key}: relative L2 error {errs[key][0]:.3g}"
            continue
        err_fast, err_slow = (f - e).abs().max().item(), (s - e).abs().max().item()
        atol = BUFFER_ATOL if key.startswith("buffer") else LOW_ATOL
        bound = 2 * err_slow + atol * max(1.0, e.abs().max().item())
        assert err_fast <= bound, f"{key}: fast {err_fast:.3g}, modules {err_slow:.3g}"
    keys = sorted(errs)
    e_all = torch.cat([exact[k].flatten() for k in keys])
    f_all = torch.cat([fast[k].double().flatten() for k in keys])
    s_all = torch.cat([slow[k].double().flatten() for k in keys])
    err_fast = ((f_all - e_all).norm() / e_all.norm()).item()
    err_slow = ((s_all - e_all).norm() / e_all.norm()).item()
    assert err_fast <= 2 * err_slow + GRAD_RTOL, f"all gradients: fast {err_fast:.3g}, " \
                                                  f"modules {err_slow:.3g}"


# --- the whole model, CPU -----------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("name", ["gwcnet-g", "gwcnet-gc"])
def test_fast_path_matches_modules_in_train_mode(name, batch, dtype):
    check_step(_model(name).to(dtype), *_pair(batch, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("name", ["gwcnet-g", "gwcnet-gc"])
def test_fast_path_matches_modules_in_eval_mode(name, batch, dtype):
    model = _model(name).to(dtype)
    left, right = _pair(batch, dtype=dtype)
    with torch.no_grad():
        model.train()(left, right)  # running statistics of a real batch
        model.eval()
        fast = model(left, right)[0]
        model.fast = False
        slow = model(left, right)[0]
    assert fast.dtype == slow.dtype == dtype
    # float32: rounding amplified by the network, well inside the fixtures' 2e-2 px.
    assert (fast - slow).abs().max().item() < (1e-9 if dtype == torch.float64 else EVAL_TOL_PX)


def test_eval_mode_with_autograd_matches_modules():
    # Fine-tuning with frozen BatchNorm: eval mode, gradients wanted.
    model = _model().eval()
    slow_model = copy.deepcopy(model)
    slow_model.fast = False
    left, right = _pair(1)
    grads = []
    for m in (model, slow_model):
        m(left, right)[0].sum().backward()
        grads.append({n: p.grad for n, p in m.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and grads[0]
    for n, g in grads[1].items():
        torch.testing.assert_close(grads[0][n], g, rtol=1e-3, atol=1e-6, msg=n)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_eval_mode_follows_load_state_dict_and_optimizer_steps(dtype):
    # Eval mode folds the BatchNorms from the live parameters and buffers at every call: after
    # new weights arrive in place, both paths must give the new model's output.
    tol = 1e-9 if dtype == torch.float64 else 2e-3
    model = _model().to(dtype).eval()
    other = _model().to(dtype)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.05 * torch.randn_like(p))
        for b in other.buffers():
            if b.is_floating_point():
                b.uniform_(0.5, 1.5)
    left, right = _pair(1, dtype=dtype)

    def both(m):
        with torch.no_grad():
            fast = m(left, right)[0]
            m.fast = False
            slow = m(left, right)[0]
            m.fast = True
        assert (fast - slow).abs().max().item() < tol
        return fast

    before = both(model)
    model.load_state_dict(other.state_dict())
    loaded = both(model)
    assert (loaded - before).abs().max() > 1.0
    # A training step changes weights (Adam) and running statistics in place.
    optimizer = torch.optim.Adam(model.parameters(), lr=0.05)
    disparity_loss(model.train()(left, right), torch.full_like(left[:, 0], 5.0),
                   model.maxdisp).backward()
    optimizer.step()
    stepped = both(model.eval())
    assert (stepped - loaded).abs().max() > 1.0


def test_state_dict_keys_and_structure_unchanged():
    fast, slow = gwcnet.build_model("gwcnet-gc"), gwcnet.build_model("gwcnet-gc", fast=False)
    assert {k: v.shape for k, v in fast.state_dict().items()} == {
        k: v.shape for k, v in slow.state_dict().items()
    }
    assert [type(m) for m in fast.modules()] == [type(m) for m in slow.modules()]
    # Parameters keep their default layout: the fast path converts activations only.
    assert all(p.is_contiguous() for p in fast.parameters())


def test_fast_and_checkpoint_flags():
    model = _model()
    assert model.fast and not model.activation_checkpointing and "fast=True" in repr(model)
    model.activation_checkpointing = True
    assert "activation_checkpointing=True" in repr(model)
    model.fast = False
    with pytest.raises(ValueError, match="activation_checkpointing=True needs fast=True"):
        model(*_pair(1))
    with pytest.raises(ValueError, match="activation_checkpointing=True needs fast=True"):
        gwcnet.build_model("gwcnet-g", fast=False, activation_checkpointing=True)
    with pytest.raises(ValueError, match="fast must be True or False; got 1"):
        model.fast = 1
    clone = copy.deepcopy(model)
    assert clone.activation_checkpointing and not clone.fast


@pytest.mark.parametrize("batch", [1, 2])
def test_checkpointing_gives_the_same_step_and_updates_statistics_once(batch):
    plain = _model()
    for m in plain.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.momentum = 0.1  # the exponential average: a second update would show
    ckpt = copy.deepcopy(plain)
    ckpt.activation_checkpointing = True
    left, right = (t.double() for t in _pair(batch))
    plain.double()
    ckpt.double()
    # float64: the recomputation reproduces the forward, so the two steps agree to rounding.
    got, want = _flat(_train_step(ckpt, left, right)), _flat(_train_step(plain, left, right))
    for key, w in want.items():
        assert (got[key] - w).abs().max().item() <= FP64_RTOL * w.abs().max().item(), key
    assert int(ckpt.dres2.conv1[0][1].num_batches_tracked) == 1


@pytest.mark.parametrize("training", [False, True])
def test_conv_bn_takes_any_layout(training):
    block = _model().dres2.conv2[0].train(training)
    x = torch.randn(2, 16, 4, 4, 8)
    outs = []
    for fmt in (torch.contiguous_format, torch.channels_last_3d):
        with torch.no_grad():
            y = layers.conv_bn(copy.deepcopy(block), x.contiguous(memory_format=fmt), relu=True)
        # Channels-last, except training on the CPU (ATen's channels-last CPU BatchNorm
        # statistics are less accurate; see layers._layout).
        assert y.is_contiguous(memory_format=torch.contiguous_format if training
                               else torch.channels_last_3d)
        outs.append(y)
    with torch.no_grad():
        ref = torch.relu(block(x))
    torch.testing.assert_close(outs[0], outs[1])
    torch.testing.assert_close(outs[0], ref, rtol=1e-5, atol=1e-5)


def test_cpu_training_keeps_the_batch_norm_statistics_accurate():
    # A conv output whose mean is 30x its deviation: the CPU's channels-last BatchNorm would
    # lose two digits of the normalised output; the fast path trains contiguous there.
    block = nn.Sequential(nn.Conv3d(4, 8, 1, bias=False), nn.BatchNorm3d(8))
    with torch.no_grad():
        block[0].weight.fill_(0.25)
    x = (3.0 + 0.1 * torch.randn(1, 4, 24, 32, 64, dtype=torch.float64))
    exact = block.double()(x)
    y = layers.conv_bn(block.float(), x.float())
    assert (y.double() - exact).abs().max().item() < 2e-5


# --- the Triton kernels, under the interpreter on CPU tensors ------------------------------------


@pytest.fixture(scope="module")
def interpreted():
    """{check name: "ok" or its failure} from one run of tests/interpreted_kernels.py.

    TRITON_INTERPRET must be set before Triton is first imported, and other tests import it
    (through torch._dynamo) without: the checks run in a fresh process.
    """
    pytest.importorskip("triton")
    env = dict(os.environ, TRITON_INTERPRET="1",
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.run([sys.executable, str(Path(__file__).with_name("interpreted_kernels.py"))],
                          env=env, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("check", interpreted_kernels.CHECKS)
def test_triton_kernels_under_the_interpreter(interpreted, check):
    assert interpreted[check] == "ok", interpreted[check]


def _sm90_specializations():
    """(kernel name, signature, constexprs): each kernel as the model launches it, bf16."""
    p16, p32 = "*bf16", "*fp32"
    rows = {"M": "i32", "C": "i32"}
    blocks = {"BLOCK_M": 256, "BLOCK_C": 32}
    return [
        ("_stats_partial_kernel", {"x_ptr": p16, "mean_ptr": p32, "m2_ptr": p32, **rows,
                                   "ROWS": "i32"}, blocks),
        ("_stats_finalize_kernel", {"pmean_ptr": p32, "pm2_ptr": p32, "P": "i32", **rows,
                                    "ROWS": "i32", "w_ptr": p32, "b_ptr": p32, "rmean_ptr": p32,
                                    "rvar_ptr": p32, "mean_ptr": p32, "invstd_ptr": p32,
                                    "scale_ptr": p32, "shift_ptr": p32, "eps": "fp32",
                                    "factor": "fp32"},
         {"UPDATE": True, "BLOCK_P": 128, "BLOCK_C": 32}),
        ("_apply_kernel", {"z_ptr": p16, "r_ptr": p16, "y_ptr": p16, "scale_ptr": p32,
                           "shift_ptr": p32, "w_ptr": p32, "b_ptr": p32, "rmean_ptr": p32,
                           "rvar_ptr": p32, "eps": "fp32", **rows},
         {"FROM_RUNNING": True, "HAS_RES": True, "RELU": True, **blocks}),
        ("_bwd_partial_kernel", {"dy_ptr": p16, "y_ptr": p16, "z_ptr": p16, "mean_ptr": p32,
                                 "sg_ptr": p32, "sgx_ptr": p32, **rows, "ROWS": "i32"},
         {"RELU": True, **blocks}),
        ("_bwd_finalize_kernel", {"sg_ptr": p32, "sgx_ptr": p32, "P": "i32", **rows,
                                  "w_ptr": p32, "invstd_ptr": p32, "dw_ptr": p32, "db_ptr": p32,
                                  "coef_ptr": p32}, {"BLOCK_P": 128, "BLOCK_C": 32}),
        ("_bwd_elemt_kernel", {"dy_ptr": p16, "y_ptr": p16, "z_ptr": p16, "mean_ptr": p32,
                               "coef_ptr": p32, "dz_ptr": p16, "dr_ptr": p16, **rows},
         {"RELU": True, "HAS_RES": True, **blocks}),
    ]


@pytest.mark.parametrize("kernel, signature, constexprs", _sm90_specializations(),
                         ids=[k[0] for k in _sm90_specializations()])
def test_triton_kernels_compile_for_sm90(kernel, signature, constexprs):
    # The whole Triton pipeline down to a cubin, no GPU needed: catches what the interpreter
    # does not check (types of loop-carried values, layouts, the PTX assembler).
    triton = pytest.importorskip("triton")
    try:
        from triton.backends.compiler import GPUTarget
        from triton.compiler import ASTSource
    except ImportError:
        pytest.skip("this Triton has no ASTSource / GPUTarget")
    from gwcnet.model import kernels

    signature = {**signature, **{name: "constexpr" for name in constexprs}}
    try:
        source = ASTSource(getattr(kernels, kernel), signature, constexprs=constexprs)
    except TypeError as exc:  # an older Triton's ASTSource takes other arguments
        pytest.skip(f"this Triton's ASTSource differs: {exc}")
    compiled = triton.compile(source, target=GPUTarget("cuda", 90, 32),
                              options={"num_warps": 4})
    assert compiled.asm["cubin"]


# --- CUDA ----------------------------------------------------------------------------------------


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA is not available")
@pytest.mark.parametrize("batch", [1, 3])
def test_fast_path_matches_modules_on_cuda(batch):
    model = _model().cuda()
    left, right = _pair(batch, 64, 128, device="cuda")
    # Deterministic full-precision convolutions: the paths differ in the BatchNorm kernels.
    with torch.backends.cudnn.flags(enabled=True, benchmark=False, deterministic=True,
                                    allow_tf32=False):
        check_step(model, left, right)
        with torch.no_grad():
            model.train()(left, right)
            model.eval()
            fast = model(left, right)[0]
            with torch.autocast("cuda", dtype=torch.bfloat16):
                fast16 = model(left, right)[0]
            model.fast = False
            slow = model(left, right)[0]
            with torch.autocast("cuda", dtype=torch.bfloat16):
                slow16 = model(left, right)[0]
    assert (fast - slow).abs().max().item() < EVAL_TOL_PX
    assert fast16.dtype == slow16.dtype == torch.float32
    # bfloat16 storage rounds differently on the two paths: each against the float32 answer.
    err_fast = (fast16 - slow).abs().mean().item()
    err_slow = (slow16 - slow).abs().mean().item()
    assert err_fast <= 2 * err_slow + 0.05, (err_fast, err_slow)


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA is not available")
@pytest.mark.parametrize("amp", [False, True], ids=["fp32", "bf16"])
def test_cuda_graphs_replay_the_eager_forward_and_follow_new_weights(amp):
    model = _model().cuda().eval()
    other = _model()
    with torch.no_grad():
        for p in other.parameters():
            p.add_(0.05 * torch.randn_like(p))

    def run(left, right, graphed):
        model.cuda_graphs = graphed
        # An autocast region per call: autocast keeps its bfloat16 casts of the parameters
        # until the region ends, so an eager call in the same region after load_state_dict
        # would read the old weights (the graph's capture keeps no such cache).
        with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            out = model(left, right)[0]
        model.cuda_graphs = False
        return out

    for h, w in [(64, 128), (32, 64)]:
        left, right = _pair(1, h, w, device="cuda")
        eager = run(left, right, False)
        for _ in range(3):
            torch.testing.assert_close(run(left, right, True), eager, rtol=1e-5, atol=1e-4)
    # New weights, copied in place: the captured graph reads them.
    model.load_state_dict(other.state_dict())
    eager = run(left, right, False)
    torch.testing.assert_close(run(left, right, True), eager, rtol=1e-5, atol=1e-4)


def test_command_line_switches_reach_the_model():
    from gwcnet.cli import build_parser
    from gwcnet.cli.options import configure_model

    model = gwcnet.build_model("gwcnet-g", maxdisp=16, impl="reference", base_channels=2)
    args = build_parser("predict").parse_args(
        ["predict", "--left", "l.png", "--right", "r.png", "--no-fast", "--cuda-graphs"])
    configure_model(model, args)
    assert model.fast is False and model.cuda_graphs is True
    configure_model(model, build_parser("demo").parse_args(["demo"]))
    assert model.fast is True and model.cuda_graphs is False
    train = build_parser("train").parse_args(["train", "--logdir", "runs/x", "--activation-checkpointing", "--no-fast"])
    assert train.activation_checkpointing is True and train.no_fast is True
