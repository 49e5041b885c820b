"""Deployment: the ONNX translations of gwc_ops (each op in ONNX Runtime against the eager op),
GwcNet as an ONNX file, a torch.export .pt2, an AOTInductor package and a TorchScript trace,
and ``gwcnet export``.

The pt2 / AOTInductor / TorchScript tests use a reduced GwcNet-gc (base_channels=2) at a few
dozen pixels; the ONNX model test exports the paper's GwcNet-gc at maxdisp 192 once (its 3D
network runs at 1/4 resolution, so 64x128 and 96x160 images stay cheap).  Exported files
are loaded in a fresh process that imports torch and gwc_ops only, as a deployment would.
"""

from __future__ import annotations

import collections
import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from torch import nn

import gwc_ops
import gwcnet
from dtype_probe import ConvolutionDtypes
from gwcnet import cli
from gwcnet.inference.export import InferenceModule, export_program, export_pt2, untrained_model

ROOT = Path(__file__).resolve().parents[1]
_ONNX_MODULES = ("onnx", "onnxruntime", "onnxscript")
_MISSING = [m for m in _ONNX_MODULES if importlib.util.find_spec(m) is None]
needs_onnx = pytest.mark.skipif(
    bool(_MISSING),
    reason=f"ONNX export needs {', '.join(_MISSING)} (pip install onnx onnxruntime onnxscript, "
    f"or the package's [test] extra)",
)
# The exporter's note on axis names shared by left and right.
pytestmark = pytest.mark.filterwarnings("ignore:.*axis name:UserWarning")

# Largest |ONNX Runtime - eager| of the whole network, in pixels (float32 rounding of two
# convolution libraries, amplified by the network: about 5e-4 px measured).
MODEL_TOL_PX = 1e-3
# A captured graph (torch.export, torch.jit.trace) runs BatchNorm after each convolution where
# eager inference folds it into the convolution's weights (gwcnet.model.layers): the same function,
# rounded differently (up to 5e-5 px seen on the tiny model, outputs up to 32 px).
GRAPH_TOL = dict(atol=1e-5, rtol=1e-5)


# ------------------------------------------------------------------------------ helpers


def _stereo_pair(batch, height, width, seed=1):
    gen = torch.Generator().manual_seed(seed)
    left = torch.randn(batch, 3, height, width, generator=gen)
    right = torch.roll(left, shifts=-5, dims=3) + 0.1 * torch.randn(left.shape, generator=gen)
    return left, right


@pytest.fixture(scope="module")
def tiny_model():
    return untrained_model(maxdisp=32, base_channels=2)


@pytest.fixture(scope="module")
def tiny_checkpoint(tiny_model, tmp_path_factory):
    """tiny_model saved, for ``gwcnet export --loadckpt``."""
    return gwcnet.save_model(tiny_model, tmp_path_factory.mktemp("tiny") / "tiny.ckpt")


def _cli_export(capsys, *argv):
    """Runs ``gwcnet export ARGV`` in this process; (stdout, stderr), after checking that it
    succeeded."""
    capsys.readouterr()
    code = cli.main(["export", *map(str, argv)])
    out, err = capsys.readouterr()
    assert code == 0, err[-3000:]
    return out, err


# Runs in a fresh interpreter: loads an exported file with torch and gwc_ops alone, runs it
# on the saved inputs and saves the outputs (and what was imported).
_LOADER = textwrap.dedent("""
    import sys, torch, gwc_ops
    kind, artifact, inputs_path, outputs_path = sys.argv[1:]
    if kind == "pt2":
        run = torch.export.load(artifact).module()
        metadata = {}
    else:
        runner = torch._inductor.aoti_load_package(artifact)
        run, metadata = runner, runner.get_metadata()
    with torch.no_grad():
        outputs = [run(left, right) for left, right in torch.load(inputs_path)]
    torch.save({"outputs": outputs, "metadata": dict(metadata),
                "gwcnet_imported": "gwcnet" in sys.modules}, outputs_path)
""")


def _run_in_fresh_process(kind, artifact, pairs, tmp_path):
    inputs, outputs = tmp_path / "inputs.pt", tmp_path / "outputs.pt"
    torch.save(pairs, inputs)
    result = subprocess.run(
        [sys.executable, "-c", _LOADER, kind, str(artifact), str(inputs), str(outputs)],
        cwd=ROOT, capture_output=True, text=True,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return torch.load(outputs, weights_only=True)


def _eager(model, pairs):
    with torch.no_grad():
        return [model(left, right)[-1] for left, right in pairs]


# ------------------------------------------------------------------- import side effects


def test_importing_gwc_ops_and_the_export_modules_imports_no_onnx():
    code = ("import sys, gwc_ops, gwc_ops.onnx, gwcnet.inference.export; "
            "print([m for m in ('onnx', 'onnxscript', 'onnx_ir', 'onnxruntime') "
            "if m in sys.modules])")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


# ------------------------------------------------------------------ ONNX translations


def _gwc_ops_forward_ops():
    """Names of the registered gwc_ops ops that take a tensor, but for the backwards."""
    names = [n.split("::")[1] for n in torch._C._dispatch_get_all_op_names()
             if n.startswith("gwc_ops::")]
    schemas = {n: getattr(torch.ops.gwc_ops, n).default._schema for n in names}
    return {n for n, schema in schemas.items() if not n.endswith("_backward")
            and any(str(a.type).startswith("Tensor") for a in schema.arguments)}


@needs_onnx
def test_translation_table_covers_every_forward_op():
    table = gwc_ops.onnx.translation_table()
    assert {op.name().split("::")[1] for op in table} == _gwc_ops_forward_ops()
    assert all(isinstance(op, torch._ops.OpOverload) for op in table)


class _Call(nn.Module):
    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, *args):
        return self.fn(*args)


def _export_op(fn, example, dynamic):
    """(ONNX model proto, onnxruntime session) of fn(*example) with the dims ``dynamic``
    (one tuple of axes per argument) dynamic."""
    import onnxruntime

    dims = tuple({axis: torch.export.Dim.DYNAMIC for axis in axes} for axes in dynamic)
    program = torch.onnx.export(
        _Call(fn).eval(), tuple(example), dynamo=True, verbose=False, dynamic_shapes=(dims,),
        custom_translation_table=gwc_ops.onnx.translation_table(),
    )
    proto = program.model_proto
    session = onnxruntime.InferenceSession(proto.SerializeToString(),
                                           providers=["CPUExecutionProvider"])
    return proto, session


def _assert_matches_eager(fn, session, args, atol=1e-5, rtol=1.3e-6):
    expected = fn(*args)
    expected = expected if isinstance(expected, tuple) else (expected,)
    feeds = {i.name: a.numpy() for i, a in zip(session.get_inputs(), args)}
    got = session.run(None, feeds)
    assert len(got) == len(expected)
    for e, g in zip(expected, got):
        torch.testing.assert_close(torch.from_numpy(g), e, atol=atol, rtol=rtol,
                                   msg=lambda m: f"shapes {[list(a.shape) for a in args]}: {m}")


def _features(*shapes):
    return [torch.randn(s, dtype=torch.float64).float() for s in shapes]


# (C, G, D): D > W for the narrow shapes, G = 1, C = G, D = 1.
GWC_CASES = [(8, 4, 9), (6, 1, 4), (5, 5, 3), (12, 3, 1)]
# (B, H, W): odd sizes, a single pixel, W < D, W larger than a few tiles of D.
FEATURE_SIZES = [(1, 3, 5), (2, 7, 13), (1, 1, 1), (3, 4, 29)]


@needs_onnx
@pytest.mark.parametrize("channels,groups,max_disp", GWC_CASES, ids=lambda v: str(v))
def test_onnx_gwc_volume(channels, groups, max_disp):
    def fn(left, right):
        return gwc_ops.gwc_volume(left, right, max_disp, groups)

    _, session = _export_op(fn, _features((2, channels, 5, 7), (2, channels, 5, 7)),
                            [(0, 2, 3)] * 2)
    for b, h, w in FEATURE_SIZES:
        _assert_matches_eager(fn, session, _features(*[(b, channels, h, w)] * 2))


@needs_onnx
@pytest.mark.parametrize("channels,max_disp", [(3, 9), (1, 1)])
def test_onnx_concat_volume(channels, max_disp):
    def fn(left, right):
        return gwc_ops.concat_volume(left, right, max_disp)

    _, session = _export_op(fn, _features((2, channels, 5, 7), (2, channels, 5, 7)),
                            [(0, 2, 3)] * 2)
    for b, h, w in FEATURE_SIZES:
        _assert_matches_eager(fn, session, _features(*[(b, channels, h, w)] * 2), atol=0, rtol=0)


@needs_onnx
@pytest.mark.parametrize("channels,groups,concat,max_disp", [(8, 4, 3, 9), (4, 4, 1, 2)])
def test_onnx_cost_volume(channels, groups, concat, max_disp):
    def fn(gl, gr, cl, cr):
        return gwc_ops.cost_volume(gl, gr, cl, cr, max_disp, groups)

    example = _features(*[(2, channels, 5, 7)] * 2, *[(2, concat, 5, 7)] * 2)
    _, session = _export_op(fn, example, [(0, 2, 3)] * 4)
    for b, h, w in FEATURE_SIZES:
        args = _features(*[(b, channels, h, w)] * 2, *[(b, concat, h, w)] * 2)
        _assert_matches_eager(fn, session, args)


def _op_types(proto):
    return collections.Counter(node.op_type for node in proto.graph.node)


@needs_onnx
def test_onnx_volumes_do_not_grow_with_max_disp():
    """The same nodes for 4 and 48 disparities, and no index table among the constants."""
    from onnx import numpy_helper

    graphs = []
    for max_disp in (4, 48):
        def fn(gl, gr, cl, cr, max_disp=max_disp):
            return gwc_ops.cost_volume(gl, gr, cl, cr, max_disp, 4)

        proto, _ = _export_op(fn, _features(*[(2, 8, 5, 7)] * 2, *[(2, 3, 5, 7)] * 2),
                              [(0, 2, 3)] * 4)
        graphs.append(proto)
        constants = [numpy_helper.to_array(t) for t in proto.graph.initializer]
        constants += [numpy_helper.to_array(a.t) for n in proto.graph.node
                      if n.op_type == "Constant" for a in n.attribute if a.name == "value"]
        # Only the range of disparities itself may be folded into a constant: no index table.
        assert max((c.size for c in constants), default=0) <= max_disp
    assert _op_types(graphs[0]) == _op_types(graphs[1])


def _costs(*shapes, scale=4.0):
    return [scale * c for c in _features(*shapes)]


@needs_onnx
def test_onnx_soft_argmin_and_its_forward():
    for fn, atol in ((gwc_ops.soft_argmin, 1e-5), (torch.ops.gwc_ops._soft_argmin_forward, 1e-5)):
        _, session = _export_op(fn, _costs((2, 8, 5, 7)), [(0, 1, 2, 3)])
        for shape in [(1, 1, 1, 1), (1, 3, 3, 5), (2, 9, 7, 13), (1, 48, 2, 3)]:
            _assert_matches_eager(fn, session, _costs(shape), atol=atol)


# Low-resolution cost [B, 1, D', H', W'] -> output (H, W), max_disp 20: integer and fractional
# upsampling factors, one plane, one pixel, an output of one row and column.
HEAD_CASES = [((1, 1, 5, 3, 4), (12, 16)), ((2, 1, 3, 3, 5), (11, 17)), ((1, 1, 1, 1, 1), (1, 1)),
              ((1, 1, 4, 2, 2), (1, 7))]


def _head_case(cost_shape, size, four_d):
    cost = _costs(cost_shape)[0]
    return (cost[:, 0] if four_d else cost), torch.empty(size)


@needs_onnx
@pytest.mark.parametrize("variant", ["disparity", "entropy", "forward", "forward_entropy"])
@pytest.mark.parametrize("four_d", [False, True], ids=["5d", "4d"])
def test_onnx_upsample_soft_argmin(variant, four_d):
    def fn(cost, like):
        # The output size follows `like`, so that it is dynamic in the exported graph.
        size = like.shape
        if variant == "disparity":
            return gwc_ops.upsample_soft_argmin(cost, 20, size)
        if variant == "entropy":
            return gwc_ops.upsample_soft_argmin(cost, 20, size, return_entropy=True)
        return torch.ops.gwc_ops._upsample_soft_argmin_forward(
            cost, 20, list(size), variant == "forward_entropy")

    example = _head_case((2, 1, 5, 3, 4), (12, 16), four_d)
    cost_axes = (0, 1, 2, 3) if four_d else (0, 2, 3, 4)  # not the size-1 channel dim
    _, session = _export_op(fn, example, [cost_axes, (0, 1)])
    for cost_shape, size in HEAD_CASES:
        # Disparities up to 20 px: float32 rounding of the softmax-weighted sum.
        _assert_matches_eager(fn, session, _head_case(cost_shape, size, four_d), atol=1e-4)


# ------------------------------------------------------------------------ GwcNet as ONNX


# The opset the ONNX model test asks for: one above the default (the lowest the translations
# support), so that the one export of the paper's network (half a minute) also shows that
# ``--opset`` reaches the file.
ONNX_TEST_OPSET = gwc_ops.onnx.MIN_OPSET + 1


@pytest.fixture(scope="module")
def onnx_export(tmp_path_factory):
    """The paper's GwcNet-gc (maxdisp 192) exported by ``gwcnet export --format onnx --opset
    ONNX_TEST_OPSET``, with a dynamic batch, height and width: (model, path of the .onnx, the
    command's stdout)."""
    folder = tmp_path_factory.mktemp("onnx_export")
    model = untrained_model("gwcnet-gc", 192)
    checkpoint = gwcnet.save_model(model, folder / "gwcnet-gc.ckpt")
    out = folder / "gwcnet-gc.onnx"
    result = subprocess.run(
        [sys.executable, "-m", "gwcnet", "export", "--format", "onnx", "--loadckpt",
         str(checkpoint), "--opset", str(ONNX_TEST_OPSET), "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return model, out, result.stdout


@pytest.mark.slow
@needs_onnx
def test_onnx_model_graph_is_standard_compact_at_the_opset_asked_with_named_axes(onnx_export):
    import onnx

    model, path, stdout = onnx_export
    assert f"wrote {path}" in stdout and "onnxruntime.InferenceSession" in stdout
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto, full_check=True)
    assert {node.domain for node in proto.graph.node} <= {"", "ai.onnx"}
    assert [(o.domain, o.version) for o in proto.opset_import] == [("", ONNX_TEST_OPSET)]
    assert len(proto.graph.node) <= 400, _op_types(proto)
    weights = sum(t.numel() * t.element_size() for t in model.state_dict().values()
                  if t.is_floating_point())
    assert abs(path.stat().st_size / weights - 1) < 0.05
    shapes = {v.name: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in [*proto.graph.input, *proto.graph.output]}
    assert shapes == {"left": ["batch", 3, "height", "width"],
                      "right": ["batch", 3, "height", "width"],
                      "disparity": ["batch", "height", "width"]}
    metadata = {p.key: p.value for p in proto.metadata_props}
    assert metadata["gwcnet.name"] == "gwcnet-gc" and metadata["gwcnet.maxdisp"] == "192"


@pytest.mark.slow
@needs_onnx
def test_onnx_model_matches_eager_at_two_sizes(onnx_export):
    import onnxruntime

    model, path, _ = onnx_export
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    pairs = [_stereo_pair(1, 64, 128), _stereo_pair(2, 96, 160)]
    for (left, right), expected in zip(pairs, _eager(model, pairs)):
        (got,) = session.run(None, {"left": left.numpy(), "right": right.numpy()})
        error = (torch.from_numpy(got) - expected).abs().max().item()
        assert got.shape == tuple(expected.shape) and error < MODEL_TOL_PX, error


# ------------------------------------------------------- torch.export, AOTInductor, trace


def test_cli_export_pt2_with_dynamic_batch_and_size_matches_eager(tiny_model, tiny_checkpoint,
                                                                  tmp_path, capsys):
    """``gwcnet export --format pt2`` of a checkpoint, loaded where only torch and gwc_ops are
    imported, gives the eager network's disparities at two batch sizes and image sizes."""
    path = tmp_path / "gwcnet.pt2"
    stdout, _ = _cli_export(capsys, "--format", "pt2", "--loadckpt", tiny_checkpoint,
                            "--out", path)
    assert "inputs B x 3 x H x W (dynamic)" in stdout and f"wrote {path}" in stdout
    pairs = [_stereo_pair(1, 32, 48), _stereo_pair(3, 48, 80)]
    loaded = _run_in_fresh_process("pt2", path, pairs, tmp_path)
    assert loaded["gwcnet_imported"] is False
    for got, expected in zip(loaded["outputs"], _eager(tiny_model, pairs)):
        torch.testing.assert_close(got, expected, **GRAPH_TOL)


def test_export_program_fixed_size_rejects_other_sizes(tiny_model):
    tiny_model.train()
    program = export_program(tiny_model, batch=1, size=(32, 64))
    assert tiny_model.training  # exported in eval mode, left in its own mode
    tiny_model.eval()
    left, right = _stereo_pair(1, 32, 64)
    with torch.no_grad():
        torch.testing.assert_close(program.module()(left, right), tiny_model(left, right)[0],
                                   **GRAPH_TOL)
    with pytest.raises(Exception, match="shape|size|Guard"):
        program.module()(*_stereo_pair(1, 48, 64))


@pytest.mark.skipif(not torch.backends.cuda.is_built(), reason="torch is a CPU build")
def test_export_program_of_a_cuda_model_keeps_batch_and_size_dynamic():
    # No GPU needed: the model's CUDA tensors are fake. On CUDA, aten.batch_norm's choice of
    # cuDNN tests the batch size, which bounded the dynamic batch (float32 export failed).
    from torch._subclasses.fake_tensor import FakeTensorMode

    model = untrained_model(maxdisp=32, base_channels=2)
    with FakeTensorMode(allow_non_fake_inputs=True):
        program = export_program(model.to_empty(device="cuda"))
    left = next(n for n in program.graph.nodes if n.op == "placeholder" and n.name == "left")
    shape = left.meta["val"].shape
    assert left.meta["val"].device.type == "cuda"
    assert [isinstance(d, torch.SymInt) for d in shape] == [True, False, True, True]


def test_export_arguments_are_checked(tiny_model, tmp_path):
    with pytest.raises(ValueError, match="size must be"):
        export_program(tiny_model, size=(40, 64))
    with pytest.raises(ValueError, match="batch must be"):
        export_program(tiny_model, batch=0)
    with pytest.raises(ValueError, match="must end in .pt2"):
        export_pt2(tiny_model, tmp_path / "model.onnx")
    with pytest.raises(TypeError, match="GwcNet"):
        export_program(nn.Linear(2, 2))


@pytest.mark.slow
def test_cli_export_aoti_package_matches_eager(tiny_model, tiny_checkpoint, tmp_path, capsys):
    """``gwcnet export --format aoti`` (the one AOTInductor compilation of the tests, ~45 s)."""
    path = tmp_path / "gwcnet_aoti.pt2"
    stdout, _ = _cli_export(capsys, "--format", "aoti", "--loadckpt", tiny_checkpoint,
                            "--device", "cpu", "--out", path)
    assert f"wrote {path}" in stdout and "aoti_load_package" in stdout
    pairs = [_stereo_pair(1, 32, 48), _stereo_pair(2, 48, 80)]
    loaded = _run_in_fresh_process("aoti", path, pairs, tmp_path)
    assert loaded["gwcnet_imported"] is False
    assert loaded["metadata"]["gwcnet.name"] == "gwcnet-gc"
    assert loaded["metadata"]["gwcnet.maxdisp"] == "32"
    for got, expected in zip(loaded["outputs"], _eager(tiny_model, pairs)):
        assert got.shape == expected.shape
        assert (got - expected).abs().max().item() < MODEL_TOL_PX


@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")
def test_torchscript_trace_follows_batch_and_size(tiny_model, tmp_path):
    module = InferenceModule(tiny_model).eval()
    with torch.no_grad():
        traced = torch.jit.trace(module, _stereo_pair(2, 32, 64), check_trace=False)
    traced.save(str(tmp_path / "traced.pt"))
    loaded = torch.jit.load(str(tmp_path / "traced.pt"))
    pairs = [_stereo_pair(1, 32, 48), _stereo_pair(3, 48, 80)]
    with torch.no_grad():
        for (left, right), expected in zip(pairs, _eager(tiny_model, pairs)):
            torch.testing.assert_close(loaded(left, right), expected, **GRAPH_TOL)


@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")
def test_torchscript_trace_of_the_head_with_entropy():
    def head(cost, like):
        return gwc_ops.upsample_soft_argmin(cost, 16, like.shape[-2:], return_entropy=True)

    traced = torch.jit.trace(head, (torch.randn(1, 1, 4, 2, 3), torch.empty(8, 12)))
    cost = torch.randn(2, 1, 4, 3, 5)
    for got, expected in zip(traced(cost, torch.empty(12, 20)), head(cost, torch.empty(12, 20))):
        assert torch.equal(got, expected)


def test_untrained_model_is_seeded_and_well_conditioned():
    state = torch.random.get_rng_state()
    a, b = (untrained_model(maxdisp=32, base_channels=2) for _ in range(2))
    assert torch.equal(torch.random.get_rng_state(), state)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert a.training is False
    # Well conditioned: the two operator implementations, which round differently, agree to
    # float32 rounding rather than by whole pixels.
    pair = _stereo_pair(1, 64, 128)
    fused, reference = _eager(a, [pair])[0], _eager(b.set_impl("reference"), [pair])[0]
    assert (fused - reference).abs().max().item() < 1e-3
    assert fused.std().item() > 0.1  # and not a constant map


# --------------------------------------------------------------------------- gwcnet export


# Largest |bf16 program - float32 eager| of the untrained GwcNet-G (maxdisp 16, outputs of 3 to
# 8 px) on the test's pair: 0.11 px measured (mean 0.025).  bfloat16 keeps 8 significant bits
# (a rounding error of up to 2^-8 of each value), and the errors of the 2D and 3D networks add
# up in the matching costs that the soft-argmin averages.
BF16_EXPORT_TOL_PX = 0.2


def test_cli_export_pt2_untrained_bf16_runs_in_bfloat16_close_to_float32(tmp_path, capsys,
                                                                         monkeypatch):
    """``--untrained --amp bf16`` at a fixed size: the program's convolutions run in bfloat16,
    its float32 disparities are those of the seeded untrained network to bfloat16 precision,
    and another size is refused."""
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    out = tmp_path / "untrained.pt2"
    stdout, stderr = _cli_export(capsys, "--format", "pt2", "--untrained", "--model",
                                 "gwcnet-g", "--maxdisp", "16", "--height", "32", "--width",
                                 "48", "--amp", "bf16", "--out", out)
    assert "inputs B x 3 x 32 x 48" in stdout and "UNTRAINED" in stderr
    program = torch.export.load(str(out)).module()
    pair = _stereo_pair(2, 32, 48)
    (expected,) = _eager(untrained_model("gwcnet-g", 16), [pair])
    with torch.no_grad(), ConvolutionDtypes() as convolutions:
        got = program(*pair)
    assert convolutions.dtypes == {torch.bfloat16}
    assert got.dtype == torch.float32 and got.shape == expected.shape
    error = (got - expected).abs().max().item()
    assert error < BF16_EXPORT_TOL_PX, error
    with pytest.raises(Exception, match="shape|size|Guard"), torch.no_grad():
        program(*_stereo_pair(2, 48, 48))


def test_cli_export_refuses_bad_options_in_one_line_and_writes_nothing(tmp_path, capsys,
                                                                         monkeypatch):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    existing = tmp_path / "existing.pt2"
    existing.write_bytes(b"keep me")
    cases = [
        ([], "give --loadckpt"),
        (["--untrained", "--out", str(tmp_path / "m.onnx")], "must end in .pt2"),
        (["--untrained", "--out", str(existing)], "exists; pass --force"),
        (["--untrained", "--height", "64"], "give both --height and --width"),
        (["--loadckpt", str(tmp_path / "none.ckpt")], "none.ckpt"),
        (["--untrained", "--device", "gpu0"], "is not a torch device"),
    ]
    for extra, message in cases:
        argv = ["export", "--format", "pt2", *extra]
        if "--out" not in extra:
            argv += ["--out", str(tmp_path / "out.pt2")]
        assert cli.main(argv) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("gwcnet export: error:") and message in err, (extra, err)
    assert cli.main(["export", "--format", "onnx", "--untrained", "--amp", "bf16", "--out",
                     str(tmp_path / "m.onnx")]) == 2
    assert "--amp bf16 applies to pt2 / aoti" in capsys.readouterr().err
    # The default opset is the lowest the translations support; a lower one is refused.
    args = cli.build_parser("export").parse_args(["export", "--format", "onnx", "--out", "m.onnx"])
    assert args.opset == gwc_ops.onnx.MIN_OPSET
    assert cli.main(["export", "--format", "onnx", "--untrained", "--model", "gwcnet-g",
                     "--opset", str(gwc_ops.onnx.MIN_OPSET - 1), "--out",
                     str(tmp_path / "m.onnx")]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"gwcnet export: error: opset_version must be >= {gwc_ops.onnx.MIN_OPSET}"), lines
    assert existing.read_bytes() == b"keep me"
    assert not (tmp_path / "out.pt2").exists() and not (tmp_path / "m.onnx").exists()
