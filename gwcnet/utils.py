"""Small helpers shared by inference, evaluation, training and checkpoints: autocast by name
and atomic file writes."""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path
from typing import BinaryIO, Callable, Optional, Sequence

import torch

__all__ = ["AMP_DTYPES", "autocast", "atomic_write", "atomic_write_text"]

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


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Create or replace ``path`` with what ``write(file)`` writes into a binary file.

    The data go to a temporary file beside ``path`` (flushed to disk) that is then renamed
    into place: a crash or an error mid-write never leaves a truncated file under the final
    name, readers see the old or the new file, and no temporary file is left behind.  The
    parent folder must exist.  Returns ``path`` as a Path.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "xb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write` of ``text``, UTF-8 encoded."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))
