"""Deployment: GwcNet as an ONNX file, an ExportedProgram (.pt2) or an AOTInductor package.

Every format holds the same function, the eval-mode network::

    (left, right) [B, 3, H, W] float32, ImageNet-normalised  ->  disparity [B, H, W] float32

with H and W multiples of 16 (pad as :func:`gwcnet.predict` does: normalise, then zero-pad at
the top and on the right).  By default the batch size, height and width are all dynamic (B >= 1,
H, W >= 32); ``size=(H, W)`` fixes the image size and ``batch=N`` the batch size.

``export_program(model)``
    the ``torch.export.ExportedProgram``;
``export_pt2(model, path)``
    that program saved with ``torch.export.save``; load it with ``torch.export.load(path)``
    after ``import gwc_ops`` (the custom ops and their fake kernels);
``export_aoti(model, path)``
    the program compiled ahead of time by AOTInductor for the model's device; load it with
    ``torch._inductor.aoti_load_package(path)`` after ``import gwc_ops`` (the compiled code
    calls the gwc_ops kernels through the dispatcher), no gwcnet needed;
``export_onnx(model, path)``
    an ONNX file in standard operators (the gwc_ops translations of :mod:`gwc_ops.onnx`), for
    ONNX Runtime and other runtimes, no custom-op library needed;
``untrained_model()``
    random weights that keep the network's output well conditioned, for testing a
    deployment pipeline without a checkpoint.

The ``gwcnet export`` command wraps the three files (``--format onnx|pt2|aoti``).
See docs/export.md for loading them, TorchScript and TensorRT.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import uuid
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Dict, Iterator, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..files import atomic_write, writing
from ..model.checkpoint import _unwrap
from ..model.network import DEFAULT_MAXDISP, SIZE_MULTIPLE, GwcNet, build_model

__all__ = [
    "AMP_MODES",
    "FORMATS",
    "ONNX_OPSET",
    "InferenceModule",
    "untrained_model",
    "export_program",
    "export_pt2",
    "export_aoti",
    "export_onnx",
]

FORMATS = ("onnx", "pt2", "aoti")
AMP_MODES = ("none", "bf16")
# The lowest opset the gwc_ops translations support (gwc_ops.onnx.MIN_OPSET), written out
# here so that importing this module does not import gwc_ops.
ONNX_OPSET = 18
SUFFIXES = {"onnx": ".onnx", "pt2": ".pt2", "aoti": ".pt2"}
# Example size of the trace when H and W are dynamic: small (the trace's cost does not depend
# on it) and not 1 in any dimension of any intermediate, so that nothing specialises.
_EXAMPLE_SIZE = (64, 128)
_EXAMPLE_BATCH = 2
# The smallest dynamic height / width, in units of SIZE_MULTIPLE: the traced program asks
# for more than one cell at 1/16 resolution.
_MIN_CELLS = 2

PathLike = Union[str, os.PathLike]


class InferenceModule(nn.Module):
    """What every exported format holds: the disparity of an eval-mode GwcNet.

    forward(left, right): [B, 3, H, W] ImageNet-normalised images, H and W multiples of 16 ->
    [B, H, W] float32 disparity (the last output of the network).  ``amp="bf16"`` runs the
    network under bfloat16 autocast (the disparity head stays float32).
    """

    def __init__(self, model: GwcNet, amp: str = "none"):
        super().__init__()
        if amp not in AMP_MODES:
            raise ValueError(f"amp must be one of {', '.join(map(repr, AMP_MODES))}; got {amp!r}")
        self.model = model
        self.amp = amp

    def forward(self, left: Tensor, right: Tensor) -> Tensor:
        with torch.autocast(left.device.type, dtype=torch.bfloat16, enabled=self.amp == "bf16"):
            return self.model(left, right)[-1]


def untrained_model(name: str = "gwcnet-gc", maxdisp: int = DEFAULT_MAXDISP,
                    impl: str = "fused", seed: int = 0, **variant) -> GwcNet:
    """A seeded, randomly initialised GwcNet (eval mode) for testing a deployment pipeline.

    Its disparities are meaningless, but they are smooth functions of the weights: the
    BatchNorm layers scale by 0.5 to 0.7 instead of 1 and the classifiers' last convolutions
    are doubled (as in the authors' equivalence fixtures), so that the matching costs are of
    order 1 and the softmax over disparity is not saturated.  With the default
    initialisation the costs are large, the soft-argmin is close to an argmax, and two
    runtimes' rounding differences flip near-ties into differences of many pixels.  The
    caller's random state is left untouched.

    Args:
        name, maxdisp, impl, **variant: as for :func:`gwcnet.build_model`.
        seed: seed of the weights.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = build_model(name, maxdisp, impl, **variant).eval()
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
                n = m.num_features
                m.weight.copy_(0.5 + 0.2 * torch.rand(n, generator=gen))
                m.bias.copy_(0.1 * torch.randn(n, generator=gen))
                m.running_mean.copy_(0.1 * torch.randn(n, generator=gen))
                m.running_var.copy_(0.75 + 0.5 * torch.rand(n, generator=gen))
        for classif in (model.classif0, model.classif1, model.classif2, model.classif3):
            classif[-1].weight.mul_(2.0)
    return model


def _check_shape_args(batch: Optional[int],
                      size: Optional[Sequence[int]]) -> Optional[Tuple[int, int]]:
    """Validated (batch, size); returns size as a tuple (or None)."""
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int) or batch < 1):
        raise ValueError(f"batch must be a positive int or None (dynamic); got {batch!r}")
    if size is None:
        return None
    size = tuple(size)
    if len(size) != 2 or not all(isinstance(s, int) and s >= SIZE_MULTIPLE
                                 and s % SIZE_MULTIPLE == 0 for s in size):
        raise ValueError(f"size must be (height, width), positive multiples of "
                         f"{SIZE_MULTIPLE}, or None (dynamic); got {size!r}")
    return size


def _example_inputs(batch: Optional[int], size: Optional[Tuple[int, int]],
                    device: torch.device) -> Tuple[Tensor, Tensor]:
    b = _EXAMPLE_BATCH if batch is None else batch
    h, w = _EXAMPLE_SIZE if size is None else size
    gen = torch.Generator().manual_seed(0)
    left = torch.randn(b, 3, h, w, generator=gen)
    return left.to(device), torch.roll(left, shifts=-4, dims=3).to(device)


def _dims(batch: Optional[int], size: Optional[Tuple[int, int]]) -> Dict[int, object]:
    """torch.export dynamic dims of one image [B, 3, H, W]."""
    Dim = torch.export.Dim
    dims: Dict[int, object] = {}
    if batch is None:
        dims[0] = Dim("batch", min=1)
    if size is None:
        # H and W are multiples of 16: the network's own check, which the trace records.
        dims[2] = SIZE_MULTIPLE * Dim("height_cells", min=_MIN_CELLS)
        dims[3] = SIZE_MULTIPLE * Dim("width_cells", min=_MIN_CELLS)
    return dims


@contextmanager
def _eval_mode(model: nn.Module) -> Iterator[None]:
    """model in eval mode for the block, its own mode afterwards."""
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def _device_of(model: nn.Module) -> torch.device:
    return next(model.parameters()).device


def export_program(model: nn.Module, *, batch: Optional[int] = None,
                   size: Optional[Sequence[int]] = None,
                   amp: str = "none") -> torch.export.ExportedProgram:
    """``torch.export`` of :class:`InferenceModule` (see the module doc) on the model's device.

    Args:
        model: a GwcNet (optionally wrapped as :func:`gwcnet.save_model` accepts); exported in
            eval mode, and left in its own mode.
        batch: fixed batch size, or None for a dynamic one (>= 1).
        size: fixed (H, W), multiples of 16, or None for a dynamic size (multiples of 16, >= 32).
        amp: "none" (float32) or "bf16" (bfloat16 autocast recorded in the program).

    Returns:
        the program: inputs ``left``, ``right``; output the [B, H, W] disparity.
    """
    net = _unwrap(model)
    size = _check_shape_args(batch, size)
    dims = _dims(batch, size)
    with _eval_mode(net), torch.no_grad():
        return torch.export.export(
            InferenceModule(net, amp).eval(), _example_inputs(batch, size, _device_of(net)),
            dynamic_shapes={"left": dims, "right": dims},
        )


def _metadata(model: GwcNet, amp: str) -> Dict[str, str]:
    """What a deployment needs to know about the network, as strings."""
    return {
        "gwcnet.name": model.name,
        "gwcnet.maxdisp": str(model.maxdisp),
        "gwcnet.variant": ",".join(f"{k}={v}" for k, v in model.variant.items()),
        "gwcnet.amp": amp,
        "gwcnet.inputs": "left, right: [B, 3, H, W] float32 RGB, ImageNet-normalised "
                         "(mean 0.485, 0.456, 0.406; std 0.229, 0.224, 0.225), H and W "
                         f"multiples of {SIZE_MULTIPLE}",
        "gwcnet.outputs": "disparity: [B, H, W] float32, in pixels of the left image",
    }


def _output_path(path: PathLike, suffix: str) -> Path:
    """``path`` as a Path, checked (before any slow work) to end in ``suffix``."""
    path = Path(path)
    if path.suffix != suffix:
        raise ValueError(f"the output file must end in {suffix}; got {str(path)!r}")
    return path


@contextmanager
def _atomic_output(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) that becomes ``path`` on success: a
    failed export leaves no partial file and keeps whatever was there; a write that fails
    (a full disk, a read-only folder, ...) is a WriteError naming ``path``."""
    suffix = path.suffix
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp{suffix}")
    try:
        with writing(path):
            yield tmp
            os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):  # where the folder became read-only meanwhile
            tmp.unlink(missing_ok=True)


def _write_archive(path: Path, write: Callable[[io.BytesIO], object]) -> Path:
    """The .pt2 archive that ``write(buffer)`` makes, written to ``path`` atomically.

    Made in memory first: torch's archive writer, meeting a failed write (a full disk),
    raises and then throws again from its destructor, which aborts the whole process
    (SIGABRT, no message).  The file itself is written by Python (a WriteError, the file at
    ``path`` intact)."""
    buffer = io.BytesIO()
    write(buffer)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda f: f.write(buffer.getbuffer()))


def export_pt2(model: nn.Module, path: PathLike, *, batch: Optional[int] = None,
               size: Optional[Sequence[int]] = None, amp: str = "none") -> Path:
    """:func:`export_program` saved to ``path`` (a .pt2 file) with ``torch.export.save``.

    Load with ``import gwc_ops; program = torch.export.load(path)``, then
    ``program.module()(left, right)``.  Returns ``path`` as a Path.
    """
    path = _output_path(path, ".pt2")
    program = export_program(model, batch=batch, size=size, amp=amp)
    return _write_archive(path, lambda buffer: torch.export.save(program, buffer))


def export_aoti(model: nn.Module, path: PathLike, *, batch: Optional[int] = None,
                size: Optional[Sequence[int]] = None, amp: str = "none") -> Path:
    """:func:`export_program` compiled by AOTInductor for the model's device, packaged at
    ``path`` (a .pt2 file).  Takes minutes (C++/CUDA compilation).

    Load with ``import gwc_ops; runner = torch._inductor.aoti_load_package(path)``, then
    ``runner(left, right)`` with inputs on the same device; ``runner.get_metadata()`` holds
    the network's description ("gwcnet.*" keys).  Returns ``path`` as a Path.
    """
    path = _output_path(path, ".pt2")
    net = _unwrap(model)
    program = export_program(net, batch=batch, size=size, amp=amp)
    return _write_archive(path, lambda buffer: torch._inductor.aoti_compile_and_package(
        program, package_path=buffer,
        inductor_configs={"aot_inductor.metadata": _metadata(net, amp)}))


@contextmanager
def _quiet_onnx_exporter() -> Iterator[None]:
    """Silence what the exporter says about nothing this export uses: the torchvision ops it
    skips, and that left and right share their axis names (they do, by design)."""
    registry_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry_log.level
    registry_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"# The axis name: \w+ will not be used")
            yield
    finally:
        registry_log.setLevel(level)


def export_onnx(model: nn.Module, path: PathLike, *, batch: Optional[int] = None,
                size: Optional[Sequence[int]] = None, opset_version: int = ONNX_OPSET) -> Path:
    """An ONNX file at ``path`` (weights inside, no external data) in standard operators.

    Inputs ``left``, ``right`` [B, 3, H, W] and output ``disparity`` [B, H, W], float32, with
    the dynamic dimensions named "batch", "height" and "width"; the model's description is in
    the metadata ("gwcnet.*" keys).  The graph has a fixed number of nodes whatever maxdisp
    is (see :mod:`gwc_ops.onnx`).  Returns ``path`` as a Path.

    Raises:
        ImportError: onnx / onnxscript are not installed (``pip install onnx onnxscript``).
    """
    path = _output_path(path, ".onnx")
    net = _unwrap(model)
    size = _check_shape_args(batch, size)
    if opset_version < ONNX_OPSET:
        raise ValueError(f"opset_version must be >= {ONNX_OPSET} (the gwc_ops translations use "
                         f"opset {ONNX_OPSET} operators); got {opset_version}")
    import gwc_ops.onnx  # imports nothing from onnx until the table is built

    table = gwc_ops.onnx.translation_table()
    names = {}
    if batch is None:
        names[0] = "batch"
    if size is None:
        names.update({2: "height", 3: "width"})
    with _eval_mode(net), torch.no_grad(), _quiet_onnx_exporter():
        program = torch.onnx.export(
            InferenceModule(net).eval(), _example_inputs(batch, size, _device_of(net)),
            dynamo=True, custom_translation_table=table,
            dynamic_shapes={"left": names, "right": names},
            input_names=["left", "right"], output_names=["disparity"],
            opset_version=opset_version, verbose=False,
        )
    program.model.metadata_props.update(_metadata(net, "none"))
    with _atomic_output(path) as tmp:
        program.save(str(tmp), external_data=False)
    return path
