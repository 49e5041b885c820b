"""Devices and autocast by the names the command line uses (``--device``, ``--amp``)."""

from __future__ import annotations

import contextlib
from typing import Optional, Sequence

import torch

__all__ = ["AMP_DTYPES", "autocast", "resolve_device"]

# --amp names -> autocast dtype (None: no autocast).
AMP_DTYPES = {"none": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def autocast(amp: Optional[str], device: torch.device,
             modes: Sequence[str] = tuple(AMP_DTYPES)):
    """``torch.autocast`` on ``device`` for ``amp``, one of ``modes`` (names of
    :data:`AMP_DTYPES`); ``"none"`` and ``None`` give a no-op context.

    Raises:
        ValueError: ``amp`` is not in ``modes``.
    """
    if amp is None or amp == "none":
        return contextlib.nullcontext()
    if amp not in modes:
        raise ValueError(f"amp must be one of {', '.join(modes)} or None, got {amp!r}")
    return torch.autocast(device_type=device.type, dtype=AMP_DTYPES[amp])


def resolve_device(name: Optional[str], option: str = "--device") -> torch.device:
    """The torch device called ``name`` ("cpu", "cuda", "cuda:1", "mps", ...), checked to exist
    on this machine; ``None`` or "auto": CUDA if available, else the CPU.

    Raises:
        ValueError: an unknown device name, or a device this machine does not have (the
            message names ``option``).
    """
    if name is None or name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ValueError(f"{option} {name!r}: not a device name (expected cpu, cuda, cuda:N "
                         f"or auto)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            build = (f"CUDA {torch.version.cuda} build" if torch.version.cuda
                     else "CPU-only build")
            raise ValueError(f"{option} {name}: CUDA is not available on this machine (torch "
                             f"{torch.__version__}, {build}); use --device cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise ValueError(f"{option} {name}: this machine has {count} CUDA device(s), "
                             f"cuda:0 to cuda:{count - 1}")
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"{option} {name}: MPS is not available on this machine")
    elif device.type != "cpu":
        raise ValueError(f"{option} {name}: unsupported device type {device.type!r} (expected "
                         f"cpu, cuda, cuda:N or mps)")
    return device
