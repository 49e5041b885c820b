"""ONNX export of models built on gwc_ops, in standard ONNX operators.

``torch.onnx.export(..., dynamo=True)`` knows nothing of the gwc_ops custom ops ("No ONNX
function found for gwc_ops.cost_volume"); :func:`translation_table` gives it one translation
per op::

    import gwc_ops.onnx

    program = torch.onnx.export(
        model, (left, right), dynamo=True,
        custom_translation_table=gwc_ops.onnx.translation_table(),
        dynamic_shapes=...,
    )
    program.save("model.onnx")

The translations use only standard ONNX operators (opset 18 and later: Gather, Where,
ReduceMean, Resize, Softmax, ...), so the file runs in any ONNX runtime with no custom-op
library, and their node count does not depend on ``max_disp`` or the image size: the disparity
shift is computed at run time (one Gather along W with a ``[D, W]`` index and a mask), not
unrolled per disparity plane.  Exported models match the eager ops to float32 rounding.

Only the forward ops are translated: an ONNX file is an inference graph.  This module imports
nothing from onnx or onnxscript until :func:`translation_table` is called.
"""

from __future__ import annotations

from typing import Callable, Dict

import torch

__all__ = ["MIN_OPSET", "translation_table"]

# The translations use ReduceMean / ReduceSum / ReduceLogSumExp with axes as an input, which
# opset 18 introduced.
MIN_OPSET = 18


def translation_table() -> Dict[torch._ops.OpOverload, Callable]:
    """The ``custom_translation_table`` for ``torch.onnx.export(..., dynamo=True)``.

    Maps each forward op overload of gwc_ops to an ONNX Script function: the public ops
    (``gwc_volume``, ``concat_volume``, ``cost_volume``, ``soft_argmin``,
    ``upsample_soft_argmin``, ``upsample_soft_argmin_entropy``) and the internal forwards
    that the exporter's decomposition step reaches through their autograd kernels
    (``_soft_argmin_forward``, ``_upsample_soft_argmin_forward``).  Merge it with a table of
    your own with ``{**gwc_ops.onnx.translation_table(), **mine}``.

    Export with ``opset_version >= MIN_OPSET`` (the exporter's default is).

    Raises:
        ImportError: onnxscript (which the dynamo exporter needs as well) is not installed.
    """
    try:
        from . import _onnx_functions as fn
    except ImportError as exc:
        raise ImportError(
            "gwc_ops.onnx.translation_table() needs onnxscript (and onnx), as "
            "torch.onnx.export(dynamo=True) does: pip install onnx onnxscript "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    ops = torch.ops.gwc_ops
    return {
        ops.gwc_volume.default: fn.gwc_volume,
        ops.concat_volume.default: fn.concat_volume,
        ops.cost_volume.default: fn.cost_volume,
        ops.soft_argmin.default: fn.soft_argmin,
        ops._soft_argmin_forward.default: fn.soft_argmin_forward,
        ops.upsample_soft_argmin.default: fn.upsample_soft_argmin,
        ops.upsample_soft_argmin_entropy.default: fn.upsample_soft_argmin_entropy,
        ops._upsample_soft_argmin_forward.default: fn.upsample_soft_argmin_forward,
    }
