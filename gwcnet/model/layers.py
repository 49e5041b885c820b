"""The fast path's building blocks: convolution + BatchNorm (+ residual) (+ ReLU) as one step.

GwcNet is a stack of ``Sequential(conv, bn)`` blocks followed by a ReLU and/or a residual
addition. :func:`conv_bn` computes ``act(bn(conv(x)) + residual)`` for such a block without
changing its modules (so state_dict keys and checkpoints are untouched) and without changing
what it computes (up to rounding):

* activations are channels-last (``torch.channels_last`` / ``channels_last_3d``), the layout
  cuDNN's tensor-core convolutions and oneDNN's CPU convolutions work in, so no layout
  conversion runs between layers (CPU training excepted: see :func:`_layout`);
* training mode, CUDA (float32 / bfloat16 / float16, Triton installed): the batch statistics,
  the normalisation, the residual and the ReLU are the Triton kernels of
  :mod:`gwcnet.model.kernels` (three passes forward, three backward, float32 accumulation), wrapped
  in one autograd function; the running statistics are updated as nn.BatchNorm does;
* eval mode without autograd: the running statistics' affine is applied in one pass fused with
  the residual and the ReLU (CUDA), or folded into the convolution's weights and bias with the
  ReLU and residual as oneDNN post-ops (CPU, float32). Both are computed from the current
  parameters and buffers at every call, so nothing can go stale after ``load_state_dict``, an
  optimizer step or a device move;
* everything else (float64, no Triton, eval mode with autograd, SyncBatchNorm or other norm
  modules) runs the modules themselves, channels-last; so does a graph being captured
  (``torch.compile`` / ``torch.export`` / ``torch.jit.trace``), except that its eval-mode
  BatchNorm on CUDA is the core op nn.BatchNorm decomposes to (see
  :func:`_bn_eval_captured`).

:func:`checkpoint` runs a part of the network under activation checkpointing with the
BatchNorm running statistics updated once, by the forward, not again by the recomputation.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import os
from types import ModuleType
from typing import Callable, Iterator, Optional, Sequence, Union

import torch
import torch.nn.functional as F
import torch.utils.checkpoint as torch_checkpoint
from torch import Tensor, nn

__all__ = ["channels_last", "conv_bn", "checkpoint", "kernels_available"]

_KERNEL_DTYPES = (torch.float32, torch.bfloat16, torch.float16)
_BATCH_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)
_TRANSPOSED = (nn.ConvTranspose2d, nn.ConvTranspose3d)

# Tests point this at a copy of gwcnet.model.kernels loaded under TRITON_INTERPRET=1, so that the
# kernels also run on CPU tensors there; None in normal use (kernels on CUDA only).
_cpu_kernels: Optional[ModuleType] = None


def _memory_format(x: Tensor) -> torch.memory_format:
    return torch.channels_last_3d if x.dim() == 5 else torch.channels_last


def channels_last(x: Tensor) -> Tensor:
    """``x`` ([N, C, H, W] or [N, C, D, H, W]) in channels-last memory (no copy if it is)."""
    return x.contiguous(memory_format=_memory_format(x))


@functools.lru_cache(maxsize=None)
def _triton_kernels() -> Optional[ModuleType]:
    if os.environ.get("GWCNET_NO_TRITON") == "1":
        return None
    try:
        importlib.import_module("triton")
    except ImportError:
        return None
    return importlib.import_module("gwcnet.model.kernels")


def kernels_available() -> bool:
    """Whether the Triton kernels can serve CUDA tensors here (Triton importable and CUDA
    present; ``GWCNET_NO_TRITON=1`` turns them off)."""
    return torch.cuda.is_available() and _triton_kernels() is not None


def _kernels_for(z: Tensor) -> Optional[ModuleType]:
    if z.dtype not in _KERNEL_DTYPES or torch.compiler.is_compiling() or torch.jit.is_tracing():
        return None
    if z.device.type == "cuda":
        return _triton_kernels()
    return _cpu_kernels if z.device.type == "cpu" else None


def _rows(t: Tensor) -> Tensor:
    """[N, C, *S] -> its channels-last memory as a row-major [M, C] matrix (a view when ``t``
    is channels-last already)."""
    return channels_last(t).movedim(1, -1).reshape(-1, t.shape[1])


def _unrows(rows: Tensor, shape: torch.Size) -> Tensor:
    """[M, C] rows -> the [N, C, *S] tensor of ``shape`` they hold, channels-last strides."""
    n, c, *spatial = shape
    return rows.view(n, *spatial, c).movedim(-1, 1)


def _conv(conv: nn.Module, x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    """``conv``'s operation on ``x`` with the given weight and bias."""
    if isinstance(conv, _TRANSPOSED):
        fn = F.conv_transpose3d if isinstance(conv, nn.ConvTranspose3d) else F.conv_transpose2d
        return fn(x, weight, bias, conv.stride, conv.padding, conv.output_padding, conv.groups,
                  conv.dilation)
    fn = F.conv3d if isinstance(conv, nn.Conv3d) else F.conv2d
    return fn(x, weight, bias, conv.stride, conv.padding, conv.dilation, conv.groups)


def _fusable(conv: nn.Module, bn: nn.Module) -> bool:
    """A plain zero-padded convolution followed by an affine BatchNorm with running stats."""
    return (
        type(bn) in _BATCH_NORMS
        and bn.affine
        and bn.track_running_stats
        and isinstance(conv, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d))
        and conv.padding_mode == "zeros"
        and not (isinstance(conv, _TRANSPOSED) and conv.groups != 1)
    )


def _layout(x: Tensor, bn: nn.Module) -> Callable[[Tensor], Tensor]:
    """The memory format a block's tensors get: channels-last, except for training-mode
    BatchNorm on the CPU without the kernels. ATen's channels-last CPU BatchNorm accumulates
    its batch statistics less accurately than its contiguous kernel (float32: 1.3e-4 against
    3.1e-6 of the normalised output for a [1, 32, 24, 32, 64] input of mean 30x its deviation;
    the authors' train-mode fixtures then miss by 0.4 px), so the CPU trains in the modules'
    layout."""
    if x.device.type == "cpu" and bn.training and _cpu_kernels is None:
        return lambda t: t.contiguous()
    return channels_last


def _modules_path(conv: nn.Module, bn: nn.Module, x: Tensor, relu: bool,
                  residual: Optional[Tensor]) -> Tensor:
    y = bn(conv(x))
    if residual is not None:
        y = y + residual
    return F.relu(y, inplace=True) if relu else y


def conv_bn(block: nn.Sequential, x: Tensor, *, relu: bool = False,
            residual: Optional[Tensor] = None) -> Tensor:
    """``act(bn(conv(x)) (+ residual))`` for ``block = Sequential(conv, bn)``.

    Args:
        block: a two-module Sequential, a convolution (Conv2d/3d or ConvTranspose2d/3d) then
            a BatchNorm of its output channels.
        x: [N, C_in, *S] input (any memory format; channels-last is what every step wants).
        relu: apply a ReLU last.
        residual: [N, C_out, *S'] added after the normalisation, before the ReLU.

    Returns:
        [N, C_out, *S'] in channels-last memory (contiguous for training on the CPU, see
        :func:`_layout`), of the dtype the modules would give.
    """
    conv, bn = block[0], block[1]
    layout = _layout(x, bn)
    x = layout(x)
    if residual is not None:
        residual = layout(residual)
    if not _fusable(conv, bn):
        return _modules_path(conv, bn, x, relu, residual)
    if bn.training:
        z = conv(x)
        kernels = _kernels_for(z)
        if kernels is None:
            return _modules_path(lambda t: t, bn, z, relu, residual)
        return _bn_train(kernels, bn, z, relu, residual)
    needs_grad = torch.is_grad_enabled() and (
        x.requires_grad
        or (residual is not None and residual.requires_grad)
        or any(p.requires_grad for p in (*conv.parameters(), *bn.parameters()))
    )
    # A graph being captured (torch.compile / torch.export, torch.jit.trace) gets plain ATen
    # ops: the compilers fold BatchNorm themselves, and TorchScript cannot record oneDNN's
    # fused convolutions (their Scalar?[] arguments).
    if torch.compiler.is_compiling() or torch.jit.is_tracing():
        return _bn_eval_captured(conv, bn, x, relu, residual)
    if needs_grad:
        return _modules_path(conv, bn, x, relu, residual)
    return _bn_eval(conv, bn, x, relu, residual)


# --- training mode: batch statistics ----------------------------------------------------------


def _check_batch_size(z: Tensor) -> None:
    # nn.BatchNorm's own check (its message), so a batch of one value per channel fails alike.
    if z.numel() // z.shape[1] <= 1:
        raise ValueError(
            f"Expected more than 1 value per channel when training, got input size {z.size()}"
        )


def _momentum(bn: nn.modules.batchnorm._BatchNorm) -> float:
    """nn.BatchNorm's exponential average factor; counts the batch like its forward does."""
    if bn.num_batches_tracked is not None:
        bn.num_batches_tracked.add_(1)
        if bn.momentum is None:
            # Cumulative moving average (nn.BatchNorm reads the count on the host too).
            return 1.0 / float(bn.num_batches_tracked)
    return 0.0 if bn.momentum is None else bn.momentum


def _bn_train(kernels: ModuleType, bn: nn.Module, z: Tensor, relu: bool,
              residual: Optional[Tensor]) -> Tensor:
    _check_batch_size(z)
    factor = _momentum(bn)
    update = bn.running_mean is not None
    return _BatchNormAct.apply(
        z, bn.weight, bn.bias, residual, bn.running_mean if update else None,
        bn.running_var if update else None, bn.eps, factor, relu, kernels,
    )


class _BatchNormAct(torch.autograd.Function):
    """``y = act(bn(z) (+ r))`` with batch statistics, on the Triton kernels."""

    @staticmethod
    def forward(ctx, z, weight, bias, residual, running_mean, running_var, eps, factor, relu,
                kernels):
        zr = _rows(z)
        mean, invstd, scale, shift = kernels.bn_stats(
            zr, weight, bias, running_mean, running_var, eps, factor
        )
        out_dtype = z.dtype if residual is None else torch.result_type(z, residual)
        yr = kernels.bn_apply(zr, scale, shift, None if residual is None else _rows(residual),
                              relu, out_dtype)
        ctx.save_for_backward(zr, yr if relu else None, mean, invstd, weight)
        ctx.meta = (z.shape, relu, None if residual is None else residual.dtype, kernels)
        return _unrows(yr, z.shape)

    @staticmethod
    def backward(ctx, dy):
        zr, yr, mean, invstd, weight = ctx.saved_tensors
        shape, relu, residual_dtype, kernels = ctx.meta
        dz, dw, db, dr = kernels.bn_backward(
            _rows(dy), yr, zr, mean, invstd, weight, relu, residual_dtype
        )
        dr = None if dr is None else _unrows(dr, shape)
        return (_unrows(dz, shape), dw.to(weight.dtype), db.to(weight.dtype), dr,
                None, None, None, None, None, None)


# --- eval mode: running statistics ------------------------------------------------------------


def _folded(conv: nn.Module, bn: nn.Module):
    """(weight, bias) of ``bn(conv(x))`` with the running statistics as one convolution,
    computed in float32 (float64 for a float64 model) and stored in the weight's dtype."""
    dtype = torch.float64 if conv.weight.dtype == torch.float64 else torch.float32
    scale = bn.weight.to(dtype) * torch.rsqrt(bn.running_var.to(dtype) + bn.eps)
    bias = bn.bias.to(dtype) - bn.running_mean.to(dtype) * scale
    w = conv.weight.to(dtype)
    # Output channels: dim 0 of a convolution's weight, dim 1 of a transposed one's.
    dim = 1 if isinstance(conv, _TRANSPOSED) else 0
    shape = [1] * w.dim()
    shape[dim] = -1
    if conv.bias is not None:
        bias = bias + conv.bias.to(dtype) * scale
    out = conv.weight.dtype
    return (w * scale.view(shape)).to(out), bias.to(out)


def _bn_eval_captured(conv: nn.Module, bn: nn.Module, x: Tensor, relu: bool,
                      residual: Optional[Tensor]) -> Tensor:
    """The modules' eval-mode forward for a graph being captured. On CUDA (bfloat16 aside)
    the BatchNorm is ``aten._native_batch_norm_legit_no_training``, the core op nn.BatchNorm
    decomposes to, instead of ``aten.batch_norm``: the latter's choice of cuDNN tests the
    batch size (at most 65535 in eval mode, where the feature extraction's batch is twice the
    model's) and the element count, which would bound a dynamic batch, height and width of
    ``torch.export`` (float32 export then fails with "Expected op to be '=='")."""
    z = conv(x)
    if not z.is_cuda or z.dtype == torch.bfloat16:
        return _modules_path(lambda t: t, bn, z, relu, residual)
    y = torch.ops.aten._native_batch_norm_legit_no_training(
        z, bn.weight, bn.bias, bn.running_mean, bn.running_var, 0.0, bn.eps
    )[0]
    if residual is not None:
        y = y + residual
    return F.relu(y) if relu else y


def _mkldnn_ok(x: Tensor) -> bool:
    return (
        x.device.type == "cpu"
        and x.dtype == torch.float32
        and torch.backends.mkldnn.is_available()
        and torch.backends.mkldnn.enabled
        and not torch.is_autocast_enabled("cpu")
        and hasattr(torch.ops.mkldnn, "_convolution_pointwise")
    )


def _bn_eval(conv: nn.Module, bn: nn.Module, x: Tensor, relu: bool,
             residual: Optional[Tensor]) -> Tensor:
    if x.device.type == "cpu" and _mkldnn_ok(x) and (residual is None or residual.dtype == x.dtype):
        return _bn_eval_mkldnn(conv, bn, x, relu, residual)
    z = conv(x) if x.device.type == "cuda" else None
    kernels = None if z is None else _kernels_for(z)
    if kernels is not None:
        out_dtype = z.dtype if residual is None else torch.result_type(z, residual)
        y = kernels.bn_eval_apply(
            _rows(z), bn.weight, bn.bias, bn.running_mean, bn.running_var, bn.eps,
            None if residual is None else _rows(residual), relu, out_dtype,
        )
        return _unrows(y, z.shape)
    if z is not None:
        # CUDA without the kernels (float64, no Triton): the modules, on the output above.
        return _modules_path(lambda t: t, bn, z, relu, residual)
    # The CPU without oneDNN's fused convolution (float64, oneDNN off, autocast): the folded
    # convolution, then the residual and the ReLU in place on its fresh output.
    weight, bias = _folded(conv, bn)
    y = _conv(conv, x, weight, bias)
    if residual is not None:
        y = y.add_(residual) if y.dtype == torch.result_type(y, residual) else y + residual
    return y.relu_() if relu else y


def _bn_eval_mkldnn(conv: nn.Module, bn: nn.Module, x: Tensor, relu: bool,
                    residual: Optional[Tensor]) -> Tensor:
    """oneDNN convolution with the folded BatchNorm as bias, ReLU and residual as post-ops."""
    weight, bias = _folded(conv, bn)
    nd = x.dim() - 2
    stride, padding, dilation = (list(_tuple(v, nd)) for v in (conv.stride, conv.padding,
                                                               conv.dilation))
    unary = "relu" if relu else "none"
    mkldnn = torch.ops.mkldnn
    if isinstance(conv, _TRANSPOSED):
        y = mkldnn._convolution_transpose_pointwise(
            x, weight, bias, padding, list(_tuple(conv.output_padding, nd)), stride, dilation,
            conv.groups, "none" if residual is not None else unary, [], "",
        )
        if residual is not None:
            y = y.add_(residual)
            if relu:
                y = y.relu_()
        return y
    if residual is None:
        return mkldnn._convolution_pointwise(x, weight, bias, padding, stride, dilation,
                                             conv.groups, unary, [], "")
    return mkldnn._convolution_pointwise.binary(
        x, channels_last(residual), weight, bias, padding, stride, dilation, conv.groups,
        "add", None, "relu" if relu else None, [], "",
    )


def _tuple(v, n: int):
    return tuple(v) if isinstance(v, (tuple, list)) else (v,) * n


# --- activation checkpointing -----------------------------------------------------------------


@contextlib.contextmanager
def _running_stats_kept(modules: Sequence[nn.Module]) -> Iterator[None]:
    """Restore every BatchNorm buffer of ``modules`` on exit (the recomputation's updates)."""
    saved = [
        (buf, buf.clone())
        for module in modules
        for m in module.modules()
        if isinstance(m, nn.modules.batchnorm._BatchNorm)
        for buf in (m.running_mean, m.running_var, m.num_batches_tracked)
        if buf is not None
    ]
    try:
        yield
    finally:
        with torch.no_grad():
            for buf, value in saved:
                buf.copy_(value)


def checkpoint(modules: Union[nn.Module, Sequence[nn.Module]], fn: Callable[..., Tensor],
               *args: Tensor) -> Tensor:
    """``fn(*args)`` under activation checkpointing: its activations are not kept but
    recomputed in the backward. ``modules`` hold the BatchNorms ``fn`` uses: their running
    statistics are updated by the forward only, as without checkpointing.

    Without autograd (or outside training) this is ``fn(*args)``.
    """
    modules = (modules,) if isinstance(modules, nn.Module) else tuple(modules)
    if not (torch.is_grad_enabled() and any(m.training for m in modules)):
        return fn(*args)
    calls = 0

    def run(*inputs: Tensor) -> Tensor:
        nonlocal calls
        calls += 1
        if calls == 1:
            return fn(*inputs)
        with _running_stats_kept(modules):
            return fn(*inputs)

    return torch_checkpoint.checkpoint(run, *args, use_reentrant=False, preserve_rng_state=False)
