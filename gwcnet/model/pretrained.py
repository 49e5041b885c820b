"""Weights that ship with the package: :func:`load_pretrained`.

The registry, ``gwcnet/weights/registry.json`` (package data), maps a name to a weights file
beside it, the file's SHA-256 and size, and a model card: the training data, recipe and exact
command, the number of steps, the GPU and its time, and the scores (the Middlebury Motorcycle
pair that ships with scikit-image, beside OpenCV SGBM's, and the synthetic validation set).
``tools/export_weights.py`` writes both the file and its registry entry from a checkpoint of
``gwcnet train``.

A weights file is a checkpoint in the project's format (:mod:`gwcnet.model.checkpoint`) whose
floating-point tensors are float16 (GwcNet-gc's 6.9 M parameters take 14 MB); they are loaded
into a float32 model.  A name whose entry has no file yet (nothing trained and exported for it)
raises :class:`WeightsNotShipped`; nothing is ever substituted for missing weights.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

from torch import nn

from .checkpoint import CheckpointError, load_model

__all__ = ["DEFAULT_PRETRAINED", "WEIGHTS_ENV", "REGISTRY_PATH", "PretrainedError",
           "WeightsNotShipped", "read_registry", "available", "model_card", "weights_path",
           "load_pretrained", "sha256_of"]

DEFAULT_PRETRAINED = "gwcnet-gc-synthetic"
# A checkpoint the commands run when no --loadckpt is given, before DEFAULT_PRETRAINED.
WEIGHTS_ENV = "GWCNET_WEIGHTS"
# The weights ship as package data of gwcnet, beside the subpackages.
REGISTRY_PATH = Path(__file__).resolve().parent.parent / "weights" / "registry.json"
REGISTRY_FORMAT = "gwcnet-pretrained"
REGISTRY_VERSION = 1

PathLike = Union[str, os.PathLike]


class PretrainedError(CheckpointError):
    """A registered weights file that cannot be used: damaged, or not the registered one."""


class WeightsNotShipped(PretrainedError):
    """The name is registered but this installation has no weights file for it."""


def read_registry(registry: Optional[PathLike] = None) -> Dict[str, Any]:
    """The registry (default :data:`REGISTRY_PATH`) as a dict ``{"models": {name: entry}}``."""
    path = Path(registry) if registry is not None else REGISTRY_PATH
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PretrainedError(f"pretrained-weights registry {path} is missing (reinstall "
                              f"gwcnet)") from None
    except (OSError, ValueError) as exc:
        raise PretrainedError(f"pretrained-weights registry {path} is unreadable: {exc}") from exc
    if data.get("format") != REGISTRY_FORMAT or data.get("format_version") != REGISTRY_VERSION:
        raise PretrainedError(f"{path} is not a version-{REGISTRY_VERSION} {REGISTRY_FORMAT} "
                              f"registry")
    return data


def _entry(name: str, registry: Optional[PathLike]) -> Dict[str, Any]:
    models = read_registry(registry)["models"]
    if name not in models:
        raise ValueError(f"unknown pretrained weights {name!r}; registered: "
                         f"{', '.join(sorted(models))}")
    return models[name]


def available(registry: Optional[PathLike] = None) -> List[str]:
    """Names whose weights file this installation holds."""
    base = Path(registry).parent if registry is not None else REGISTRY_PATH.parent
    models = read_registry(registry)["models"]
    return sorted(n for n, e in models.items() if e.get("file") and (base / e["file"]).is_file())


def model_card(name: str = DEFAULT_PRETRAINED, registry: Optional[PathLike] = None
               ) -> Dict[str, Any]:
    """The registry entry of ``name``: description, file, sha256, bytes and ``card`` (data,
    recipe, command, steps, GPU time, metrics; empty until weights are exported)."""
    return dict(_entry(name, registry))


def sha256_of(path: PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def weights_path(name: str = DEFAULT_PRETRAINED, registry: Optional[PathLike] = None,
                 verify: bool = True) -> Path:
    """The checked weights file of ``name``.

    Raises:
        ValueError: ``name`` is not registered.
        WeightsNotShipped: no file is registered for it, or the registered file is absent.
        PretrainedError: the file's size or SHA-256 is not the registered one.
    """
    entry = _entry(name, registry)
    base = Path(registry).parent if registry is not None else REGISTRY_PATH.parent
    if not entry.get("file"):
        raise WeightsNotShipped(
            f"no weights ship for {name!r} in this gwcnet installation (its registry entry has "
            f"no file yet): train with `gwcnet train`, export with tools/export_weights.py, or "
            f"load a checkpoint with gwcnet.load_model(path)")
    path = base / entry["file"]
    if not path.is_file():
        raise WeightsNotShipped(f"the weights file of {name!r}, {path}, is missing from this "
                                f"installation (reinstall gwcnet)")
    if verify:
        size = path.stat().st_size
        if entry.get("bytes") is not None and size != entry["bytes"]:
            raise PretrainedError(f"weights file {path} has {size} bytes, the registry says "
                                  f"{entry['bytes']}: damaged or replaced (reinstall gwcnet)")
        digest = sha256_of(path)
        if digest != entry.get("sha256"):
            raise PretrainedError(f"weights file {path} has SHA-256 {digest}, the registry says "
                                  f"{entry.get('sha256')}: damaged or replaced (reinstall gwcnet)")
    return path


def load_pretrained(name: str = DEFAULT_PRETRAINED, impl: str = "fused",
                    map_location: Any = "cpu", maxdisp: Optional[int] = None,
                    registry: Optional[PathLike] = None) -> nn.Module:
    """The shipped GwcNet ``name``, float32, in eval mode.

    Args:
        name: a registered name (:func:`available` lists those this installation holds).
        impl: cost-volume operators, "fused" or "reference".
        map_location: device the weights are loaded to (and the model moved to).
        maxdisp: disparity range of the returned model; default the one it was trained with.
        registry: another registry file (tests, a local export); files are relative to it.

    Raises:
        ValueError: unknown ``name`` or ``impl``.
        WeightsNotShipped: this installation has no weights file for ``name``.
        PretrainedError: the file fails its size or SHA-256 check.
        CheckpointError: the file does not load into the model it describes.
    """
    path = weights_path(name, registry)
    # The float16 tensors are copied into the float32 parameters and buffers of a new model.
    return load_model(path, impl=impl, map_location=map_location, maxdisp=maxdisp)
