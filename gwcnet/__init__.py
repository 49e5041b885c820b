"""GwcNet (Group-wise Correlation Stereo Network, CVPR 2019) on the gwc_ops operators.

``build_model(name, maxdisp=192, impl="fused", **variant)``
    a new GwcNet-g / GwcNet-gc (``gwcnet.model.network``).
``load_model(path, impl="fused", map_location="cpu")`` / ``save_model(model, path, ...)``
    checkpoints in the authors' or the project's format (``gwcnet.model.checkpoint``).
``load_pretrained(name="gwcnet-gc-synthetic", impl="fused", map_location="cpu")``
    the weights that ship with the package, with their model card (``gwcnet.model.pretrained``).
``predict``
    the inference helper of ``gwcnet.inference.predict``, imported on first access so that
    importing ``gwcnet`` stays light.
``StereoPredictor(weights=None, device=None, amp=None, cuda_graphs=False, ...)``
    a network ready for a loop over pairs: disparity, confidence and, with a calibration,
    depth and points (``gwcnet.inference.predictor``; imported on first access too).

The package, from the bottom up: ``model`` (the network, its fast path and the op bindings),
``data`` (image and disparity files, list files, data sets, the synthetic generator),
``inference`` (prediction, evaluation, metrics, pictures, export), ``training`` (the trainer
and its parts), and ``cli`` on top (the ``gwcnet`` command; nothing below imports it).
"""

from __future__ import annotations

import importlib

from .model.checkpoint import CheckpointError, load_model, read_checkpoint, save_model
from .model.network import MODEL_NAMES, GwcNet, build_model
from .model.pretrained import PretrainedError, WeightsNotShipped, load_pretrained

__all__ = [
    "build_model",
    "load_model",
    "save_model",
    "read_checkpoint",
    "CheckpointError",
    "load_pretrained",
    "PretrainedError",
    "WeightsNotShipped",
    "GwcNet",
    "MODEL_NAMES",
    "predict",
    "StereoPredictor",
]

# Names imported on first access, and their modules.
_LAZY = {"predict": "inference.predict", "StereoPredictor": "inference.predictor"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
