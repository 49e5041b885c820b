"""GwcNet (Group-wise Correlation Stereo Network, CVPR 2019) on the gwc_ops operators.

``build_model(name, maxdisp=192, impl="fused", **variant)``
    a new GwcNet-g / GwcNet-gc (``gwcnet.model``).
``load_model(path, impl="fused", map_location="cpu")`` / ``save_model(model, path, ...)``
    checkpoints in the authors' or the project's format (``gwcnet.checkpoint``).
``load_pretrained(name="gwcnet-gc-synthetic", impl="fused", map_location="cpu")``
    the weights that ship with the package, with their model card (``gwcnet.pretrained``).
``predict``
    the inference helper of ``gwcnet.predict``, imported on first access so that importing
    ``gwcnet`` stays light (and works when that module is absent).
"""

from __future__ import annotations

import importlib
import sys
import types

from .checkpoint import CheckpointError, load_model, read_checkpoint, save_model
from .model import MODEL_NAMES, GwcNet, build_model
from .pretrained import PretrainedError, WeightsNotShipped, load_pretrained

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
]


def __getattr__(name: str):
    if name == "predict":
        return importlib.import_module(f"{__name__}.predict").predict
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Package(types.ModuleType):
    """Keeps ``gwcnet.predict`` the function whichever way ``gwcnet.predict`` is first imported.

    Importing a submodule makes the import system set the parent's attribute of that name to
    the submodule, which would otherwise shadow the re-exported function of the same name.
    The submodule itself stays reachable as ``sys.modules["gwcnet.predict"]`` and through
    ``from gwcnet.predict import ...``.
    """

    def __setattr__(self, name: str, value) -> None:
        if (
            name == "predict"
            and isinstance(value, types.ModuleType)
            and value.__name__ == f"{__name__}.predict"
        ):
            value = value.predict
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
