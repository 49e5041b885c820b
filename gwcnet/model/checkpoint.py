"""Loading and saving GwcNet checkpoints.

Two formats are read:

* the authors' format, ``{"epoch", "model": state_dict, "optimizer"}`` with the state_dict saved
  from ``nn.DataParallel`` (keys prefixed ``module.``); a bare state_dict is accepted as well.
  The file does not record the model, so the name (gwcnet-g / gwcnet-gc) and the reduced
  variant are inferred from the parameter shapes; maxdisp defaults to 192, the authors' value.
* the project's own format, written by :func:`save_model`::

      {"format": "gwcnet", "format_version": 1, "name": str, "maxdisp": int,
       "variant": {"base_channels": int, "num_groups": int, "concat_channels": int},
       "step": int | None, "state_dict": {key: Tensor}, "extra": dict, "sha256": str}

  ``sha256`` is the digest of ``state_dict`` and ``extra`` (:func:`content_digest`: every
  tensor's dtype, shape and bytes, every other value's repr, in stored order).  ``torch.load``
  does not check the zip archive's CRCs, so a file whose bytes were damaged would otherwise
  load silently; it is verified on reading (files written before it existed load without).

Every file is read with ``torch.load(..., weights_only=True)``: no arbitrary code runs, and
``extra`` may hold only tensors and plain Python containers/scalars (checked when saving).  No
checkpoint holds NaN or inf in a floating-point tensor (weights, BatchNorm statistics,
optimizer state): :func:`save_model` refuses to write one and :func:`read_checkpoint` to read
one.  A file that is not a checkpoint at all (empty, text, another network's weights, ...)
is refused with one message, ``not a GwcNet checkpoint: PATH (why)``.
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

import torch
from torch import Tensor, nn

from ..files import atomic_write
from .network import DEFAULT_MAXDISP, GwcNet, build_model, resolve_variant
from .ops import get_ops

__all__ = [
    "CheckpointError",
    "Checkpoint",
    "FORMAT",
    "FORMAT_VERSION",
    "read_checkpoint",
    "model_from_checkpoint",
    "load_model",
    "content_digest",
    "save_model",
    "infer_config",
    "strip_prefixes",
]

FORMAT = "gwcnet"
FORMAT_VERSION = 1
# Wrappers whose state_dict keys carry a prefix: nn.DataParallel / DistributedDataParallel
# ("module.") and torch.compile ("_orig_mod.").
_WRAPPER_PREFIXES = ("module.", "_orig_mod.")
# Keys listed per kind in the one-line "does not fit" message (all are in the exception).
_MAX_KEYS_IN_MESSAGE = 3
# Zip (torch.save since 1.6) and pickle protocol 2+ (the legacy format) magic bytes.
_TORCH_MAGIC = (b"PK\x03\x04", b"\x80")

PathLike = Union[str, os.PathLike]


class CheckpointError(RuntimeError):
    """A checkpoint file that cannot be read, is damaged or is not a GwcNet checkpoint, whose
    weights do not fit the model, or weights that cannot be saved (non-finite values).

    ``missing``, ``unexpected`` and ``mismatched`` (``(key, checkpoint_shape, model_shape)``)
    hold the complete lists when the weights do not fit; the message lists the first few.
    """

    def __init__(
        self,
        message: str,
        missing: Tuple[str, ...] = (),
        unexpected: Tuple[str, ...] = (),
        mismatched: Tuple[Tuple[str, Tuple[int, ...], Tuple[int, ...]], ...] = (),
    ):
        super().__init__(message)
        self.missing = missing
        self.unexpected = unexpected
        self.mismatched = mismatched


@dataclass
class Checkpoint:
    """The contents of a checkpoint file, normalised to one description.

    ``state_dict`` keys have no wrapper prefix; ``source_format`` is "gwcnet" (own format) or
    "authors" (authors' or bare state_dict, whose name/variant were inferred and whose maxdisp
    is the default); ``step`` and ``extra`` come from the own format only.
    """

    path: Path
    state_dict: Dict[str, Tensor]
    name: str
    maxdisp: int
    variant: Dict[str, int]
    source_format: str
    step: Optional[int] = None
    extra: Dict[str, Any] = field(default_factory=dict)


def strip_prefixes(state_dict: Mapping[str, Tensor]) -> Dict[str, Tensor]:
    """Remove ``module.`` / ``_orig_mod.`` wrapper prefixes (repeatedly) from every key."""
    out = {}
    for key, value in state_dict.items():
        stripped = True
        while stripped:
            stripped = False
            for prefix in _WRAPPER_PREFIXES:
                if key.startswith(prefix):
                    key = key[len(prefix):]
                    stripped = True
        out[key] = value
    return out


def infer_config(state_dict: Mapping[str, Tensor]) -> Tuple[str, Dict[str, int]]:
    """(name, variant) of the GwcNet that produced an (unprefixed) state_dict.

    GwcNet-gc is recognised by its ``feature_extraction.lastconv`` compression layer (whose
    output channels are ``concat_channels``); ``base_channels`` is the width of ``dres0`` and
    ``num_groups`` its input channels minus the concatenation volume's. Keys that are absent
    fall back to the paper's values, so the key comparison that follows reports the mismatch.
    """
    lastconv = state_dict.get("feature_extraction.lastconv.2.weight")
    concat_channels = int(lastconv.shape[0]) if lastconv is not None else 0
    name = "gwcnet-gc" if concat_channels else "gwcnet-g"
    dres0 = state_dict.get("dres0.0.0.weight")
    if dres0 is None or dres0.dim() != 5:
        return name, {}
    variant = {
        "base_channels": int(dres0.shape[0]),
        "num_groups": int(dres0.shape[1]) - 2 * concat_channels,
    }
    if concat_channels:
        variant["concat_channels"] = concat_channels
    return name, variant


def _list_keys(title: str, items: List[str]) -> str:
    shown = ", ".join(items[:_MAX_KEYS_IN_MESSAGE])
    more = f", ... and {len(items) - _MAX_KEYS_IN_MESSAGE} more" if (
        len(items) > _MAX_KEYS_IN_MESSAGE) else ""
    return f"{title} ({len(items)}): {shown}{more}"


def _check_fit(model: nn.Module, state_dict: Mapping[str, Tensor], path: Path) -> None:
    expected = model.state_dict()
    missing = tuple(k for k in expected if k not in state_dict)
    unexpected = tuple(k for k in state_dict if k not in expected)
    mismatched = tuple(
        (k, tuple(v.shape), tuple(expected[k].shape))
        for k, v in state_dict.items()
        if k in expected and tuple(v.shape) != tuple(expected[k].shape)
    )
    if not (missing or unexpected or mismatched):
        return
    parts = []
    if missing:
        parts.append(_list_keys("missing keys", list(missing)))
    if unexpected:
        parts.append(_list_keys("unexpected keys", list(unexpected)))
    if mismatched:
        parts.append(_list_keys("shape mismatches (key: checkpoint vs model)",
                                [f"{k}: {list(a)} vs {list(b)}" for k, a, b in mismatched]))
    raise CheckpointError(
        f"checkpoint {path} does not fit {model.name} ({model.extra_repr()}): "
        + "; ".join(parts), missing, unexpected, mismatched)


def _not_a_checkpoint(path: Path, why: str) -> CheckpointError:
    return CheckpointError(f"not a GwcNet checkpoint: {path} ({why})")


def _load_failure_reason(path: Path, exc: Exception) -> str:
    """Why ``torch.load`` failed, in a few words."""
    with open(path, "rb") as f:
        head = f.read(4)
    if not head:
        return "the file is empty"
    if not head.startswith(_TORCH_MAGIC):
        return f"not a file written by torch.save; it starts with {head!r}"
    text = str(exc)
    # weights_only's refusal is several paragraphs; its one informative line names the type.
    for line in text.splitlines():
        if "Unsupported global" in line or "WeightsUnpickler error" in line:
            return ("it holds Python objects that torch.load(weights_only=True) refuses to "
                    f"run: {line.strip()}")
    first = text.splitlines()[0] if text else ""
    return f"damaged or truncated: {type(exc).__name__}: {first}"


def _torch_load(path: Path, map_location) -> Any:
    if path.is_dir():
        raise _not_a_checkpoint(path, "a folder")
    if not path.exists():
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except OSError as exc:
        raise _not_a_checkpoint(path, f"cannot read it: {exc.strerror or exc}") from exc
    # A damaged file surfaces as many unrelated types (UnpicklingError, EOFError, KeyError,
    # RuntimeError from the zip reader, ...); all mean "this file is unreadable".
    except Exception as exc:
        raise _not_a_checkpoint(path, _load_failure_reason(path, exc)) from exc


def _feed(h: Any, obj: Any) -> None:
    if isinstance(obj, Tensor):
        t = obj.detach().cpu().contiguous().reshape(-1)
        h.update(f"T{t.dtype}{tuple(obj.shape)}:".encode())
        h.update(t.view(torch.uint8).numpy())
    elif isinstance(obj, Mapping):
        h.update(b"{")
        for key, value in obj.items():
            _feed(h, key)
            _feed(h, value)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[")
        for item in obj:
            _feed(h, item)
        h.update(b"]")
    elif isinstance(obj, (set, frozenset)):
        h.update(f"set{sorted(map(repr, obj))}".encode())
    else:
        h.update(f"{type(obj).__name__}:{obj!r};".encode())


def content_digest(state_dict: Mapping[str, Tensor], extra: Mapping[str, Any]) -> str:
    """The sha256 (hex) that :func:`save_model` stores: of every tensor's dtype, shape and
    bytes and every other value's repr in ``state_dict`` and ``extra``, in their order."""
    h = hashlib.sha256()
    _feed(h, state_dict)
    _feed(h, extra)
    return h.hexdigest()


def _non_finite(obj: Any, where: str) -> List[str]:
    """Where the floating-point tensors in ``obj`` hold NaN or inf."""
    if isinstance(obj, Tensor):
        if obj.is_floating_point() or obj.is_complex():
            return [] if bool(torch.isfinite(obj).all()) else [where]
        return []
    if isinstance(obj, Mapping):
        return [w for k, v in obj.items() for w in _non_finite(v, f"{where}[{k!r}]")]
    if isinstance(obj, (list, tuple)):
        return [w for i, v in enumerate(obj) for w in _non_finite(v, f"{where}[{i}]")]
    return []


def _describe(places: List[str]) -> str:
    shown = ", ".join(places[:_MAX_KEYS_IN_MESSAGE])
    more = f" and {len(places) - _MAX_KEYS_IN_MESSAGE} more" if (
        len(places) > _MAX_KEYS_IN_MESSAGE) else ""
    return f"{len(places)} tensor(s) hold non-finite values (NaN or inf): {shown}{more}"


def _is_gwcnet_state_dict(state_dict: Mapping[str, Tensor]) -> bool:
    """Whether the (unprefixed) keys are a GwcNet's: its 2D feature network and 3D dres0."""
    return ("dres0.0.0.weight" in state_dict
            and any(k.startswith("feature_extraction.") for k in state_dict))


def read_checkpoint(path: PathLike, map_location: Any = "cpu") -> Checkpoint:
    """Read a checkpoint of either format (see the module docstring) without building a model.

    Raises:
        FileNotFoundError: ``path`` is not a file.
        CheckpointError: the file is unreadable or not a GwcNet checkpoint.
    """
    path = Path(path)
    obj = _torch_load(path, map_location)
    if not isinstance(obj, dict):
        raise _not_a_checkpoint(path, f"it holds a {type(obj).__name__}, not a dict of weights")
    ckpt = _parse(path, obj)
    bad = _non_finite(ckpt.state_dict, "state_dict") + _non_finite(ckpt.extra, "extra")
    if bad:
        raise CheckpointError(f"checkpoint {path} is unusable: {_describe(bad)}")
    return ckpt


def _parse(path: Path, obj: dict) -> Checkpoint:
    if obj.get("format") == FORMAT:
        version = obj.get("format_version")
        if version != FORMAT_VERSION:
            raise CheckpointError(
                f"checkpoint {path} has format_version {version!r}; this version of gwcnet "
                f"reads format_version {FORMAT_VERSION}"
            )
        missing_fields = [
            k for k in ("name", "maxdisp", "variant", "state_dict") if k not in obj
        ]
        if missing_fields:
            raise CheckpointError(f"checkpoint {path} lacks the fields {missing_fields}")
        stored = obj.get("sha256")
        if stored is not None and stored != content_digest(obj["state_dict"],
                                                           obj.get("extra") or {}):
            raise CheckpointError(
                f"checkpoint {path} is damaged: its tensors do not match the sha256 stored in it "
                f"(the file changed after it was written)")
        return Checkpoint(
            path=path,
            state_dict=strip_prefixes(obj["state_dict"]),
            name=obj["name"],
            maxdisp=obj["maxdisp"],
            variant=dict(obj["variant"]),
            source_format=FORMAT,
            step=obj.get("step"),
            extra=dict(obj.get("extra") or {}),
        )
    # The authors' files keep the weights under "model"; otherwise expect a bare state_dict.
    state_dict = obj["model"] if isinstance(obj.get("model"), dict) else obj
    if not state_dict or not all(isinstance(v, Tensor) for v in state_dict.values()):
        raise _not_a_checkpoint(
            path, f"neither the gwcnet format, nor the authors' (a dict with a 'model' "
                  f"state_dict), nor a bare state_dict; top-level keys: "
                  f"{sorted(map(str, obj))[:_MAX_KEYS_IN_MESSAGE]}")
    state_dict = strip_prefixes(state_dict)
    if not _is_gwcnet_state_dict(state_dict):
        raise _not_a_checkpoint(
            path, f"its {len(state_dict)} tensors are another network's: no "
                  f"feature_extraction.* and dres0.* weights; first keys "
                  f"{list(state_dict)[:_MAX_KEYS_IN_MESSAGE]}")
    name, variant = infer_config(state_dict)
    return Checkpoint(
        path=path,
        state_dict=state_dict,
        name=name,
        maxdisp=DEFAULT_MAXDISP,
        variant=variant,
        source_format="authors",
    )


def load_model(
    path: PathLike,
    impl: str = "fused",
    map_location: Any = "cpu",
    maxdisp: Optional[int] = None,
) -> GwcNet:
    """Build the GwcNet a checkpoint describes and load its weights.

    Args:
        path: a checkpoint in the authors' or the project's format.
        impl: cost-volume operators of the returned model, "fused" or "reference".
        map_location: passed to ``torch.load``; when it is a device (str or torch.device) the
            model is moved there too.
        maxdisp: disparity range of the model; default: the one recorded in the file (own
            format) or 192 (authors' format, which does not record it).

    Returns:
        the model, in eval mode.

    Raises:
        ValueError: an unknown ``impl`` or an invalid ``maxdisp``.
        ImportError: ``impl`` needs gwc_ops and it cannot be imported.
        FileNotFoundError: ``path`` is not a file.
        CheckpointError: the file is unreadable, or its weights do not fit (the message lists
            the missing and unexpected keys and the shape mismatches).
    """
    get_ops(impl)  # an unknown impl or a missing extension fails before the file is read
    model = model_from_checkpoint(read_checkpoint(path, map_location), impl, maxdisp)
    if isinstance(map_location, (str, torch.device)):
        model.to(map_location)
    return model.eval()


def model_from_checkpoint(ckpt: Checkpoint, impl: str = "fused",
                          maxdisp: Optional[int] = None) -> GwcNet:
    """Build the GwcNet that ``ckpt`` describes (in training mode, on the CPU) and load its
    weights; ``maxdisp`` overrides the recorded range.

    Raises:
        ValueError: an unknown ``impl`` or an invalid ``maxdisp``.
        CheckpointError: the recorded model is invalid, or the weights do not fit it.
    """
    try:
        variant = resolve_variant(ckpt.name, **ckpt.variant)
    except (ValueError, TypeError) as exc:
        raise CheckpointError(
            f"checkpoint {ckpt.path} describes an invalid model "
            f"(name={ckpt.name!r}, variant={ckpt.variant}): {exc}"
        ) from exc
    model = build_model(ckpt.name, ckpt.maxdisp if maxdisp is None else maxdisp, impl, **variant)
    _check_fit(model, ckpt.state_dict, ckpt.path)
    model.load_state_dict(ckpt.state_dict, strict=True)
    return model


def _unwrap(model: nn.Module) -> GwcNet:
    inner = model
    while not isinstance(inner, GwcNet):
        if isinstance(inner, (nn.DataParallel, nn.parallel.DistributedDataParallel)):
            inner = inner.module
        elif isinstance(getattr(inner, "_orig_mod", None), nn.Module):  # torch.compile
            inner = inner._orig_mod
        else:
            raise TypeError(
                f"model must be a GwcNet (optionally wrapped in DataParallel, "
                f"DistributedDataParallel or torch.compile); got {type(model).__name__}"
            )
    return inner


# What torch.load(weights_only=True) reads back, by exact type: subclasses such as IntEnum or
# defaultdict are refused by its unpickler even though isinstance would accept them.
_LOADABLE_SCALARS = (
    type(None), bool, int, float, complex, str, bytes, torch.Size, torch.dtype, torch.device
)
_LOADABLE_SEQUENCES = (list, tuple, set)
_LOADABLE_MAPPINGS = (dict, OrderedDict)


def _check_loadable(obj: Any, where: str) -> None:
    """Reject what ``torch.load(weights_only=True)`` could not read back."""
    kind = type(obj)
    if kind in _LOADABLE_SCALARS or isinstance(obj, Tensor):
        return
    if kind in _LOADABLE_SEQUENCES:
        for i, item in enumerate(obj):
            _check_loadable(item, f"{where}[{i}]")
    elif kind in _LOADABLE_MAPPINGS:
        for key, value in obj.items():
            _check_loadable(key, f"{where} key {key!r}")
            _check_loadable(value, f"{where}[{key!r}]")
    else:
        raise TypeError(
            f"{where} is a {kind.__module__}.{kind.__qualname__}; checkpoints hold only "
            f"tensors, None, bool, int, float, complex, str, bytes, torch.Size/dtype/device and "
            f"lists, tuples, sets and dicts of them (so that they load with weights_only=True)"
        )


def save_model(
    model: nn.Module,
    path: PathLike,
    step: Optional[int] = None,
    extra: Optional[Dict[str, Any]] = None,
) -> Path:
    """Write ``model`` in the project's format (atomically; parent folders are created).

    Args:
        model: a GwcNet, possibly wrapped in DataParallel / DistributedDataParallel /
            torch.compile (the bare model's weights are saved, on the CPU).
        path: destination file.
        step: training step (or None).
        extra: anything else to keep (optimizer state, config, metrics): tensors and plain
            Python containers/scalars only.

    Returns:
        ``path`` as a Path.

    Raises:
        CheckpointError: a floating-point tensor of the weights or of ``extra`` holds NaN or
            inf (nothing is written: an earlier file at ``path`` stays).
    """
    net = _unwrap(model)
    if step is not None and (isinstance(step, bool) or not isinstance(step, int)):
        raise TypeError(f"step must be an int or None; got {step!r}")
    extra = {} if extra is None else extra
    if not isinstance(extra, dict):
        raise TypeError(f"extra must be a dict or None; got {type(extra).__name__}")
    _check_loadable(extra, "extra")
    state_dict = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    bad = _non_finite(state_dict, "state_dict") + _non_finite(extra, "extra")
    if bad:
        raise CheckpointError(f"refusing to write checkpoint {path}: {_describe(bad)}")
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": net.name,
        "maxdisp": net.maxdisp,
        "variant": dict(net.variant),
        "step": step,
        "state_dict": state_dict,
        "extra": extra,
        "sha256": content_digest(state_dict, extra),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda f: torch.save(payload, f))
