"""Small helpers shared by inference, evaluation, training and checkpoints: autocast by name,
devices by name, atomic file writes (and the clean-up of what a killed writer left), strict JSON
and the interruption raised for SIGTERM."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import threading
import uuid
from pathlib import Path
from typing import BinaryIO, Callable, Iterator, List, Optional, Sequence

import torch

__all__ = ["AMP_DTYPES", "autocast", "resolve_device", "atomic_write", "atomic_write_text",
           "temporary_path", "remove_stale_temporaries", "json_safe", "write_json",
           "Interrupted", "StopSignals", "interrupts_deferred"]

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


def temporary_path(path: Path) -> Path:
    """A unique temporary name beside ``path`` that :func:`remove_stale_temporaries` knows."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


# What temporary_path makes: .<name>.<pid>.<8 hex digits>.tmp
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.tmp$")


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Create or replace ``path`` with what ``write(file)`` writes into a binary file.

    The data go to a temporary file beside ``path`` (flushed to disk) that is then renamed
    into place: a crash or an error mid-write never leaves a truncated file under the final
    name, readers see the old or the new file, and no temporary file is left behind.  The
    parent folder must exist.  Returns ``path`` as a Path.
    """
    path = Path(path)
    tmp = temporary_path(path)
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


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process
    return True


def remove_stale_temporaries(folder: str | os.PathLike) -> List[Path]:
    """Delete the temporary files that :func:`atomic_write` leaves in ``folder`` when its
    process is killed mid-write (``kill -9``, power loss): those whose process no longer runs.
    Returns the paths removed."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    for entry in folder.iterdir():
        match = _TEMPORARY.match(entry.name)
        if match is None or not entry.is_file() or _process_alive(int(match["pid"])):
            continue
        try:
            entry.unlink()
        except FileNotFoundError:
            continue  # removed by another process meanwhile
        removed.append(entry)
    return removed


def json_safe(value):
    """NaN/inf -> None (strict JSON has no such numbers), recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented strict JSON (non-finite floats as null), atomically."""
    atomic_write_text(path, json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n")


class Interrupted(KeyboardInterrupt):
    """A stop by signal ``signum`` (the ``gwcnet`` command raises it for SIGTERM, as Python
    raises KeyboardInterrupt for SIGINT); ``str()`` says what was saved, where known."""

    def __init__(self, signum: int = signal.SIGINT, message: str = ""):
        super().__init__(message)
        self.signum = int(signum)
        self.message = message


class StopSignals:
    """SIGINT and SIGTERM recorded in ``signum`` instead of raised, for a loop that stops
    between items::

        with StopSignals() as stop:
            for item in items:
                work(item)
                if stop.signum is not None:
                    break

    A signal raised as an exception can land in a finaliser (a ``__del__``, a weakref
    callback), where Python reports and drops it: the loop would run to its end.  A second
    SIGINT raises KeyboardInterrupt at once.  Installed only in the main thread (where Python
    delivers signals); the previous handlers come back on exit."""

    def __init__(self) -> None:
        self.signum: Optional[int] = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


class _HeldSignals(StopSignals):
    """StopSignals that keeps the first signal and raises on none, not even a second SIGINT."""

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends, then raise :class:`Interrupted` for the
    first one: for work whose files and record must be written together (a predicted pair's
    outputs and its entry in the report), so that a stop never leaves one without the other.
    Outside the main thread (where Python delivers no signals) a plain block."""
    with _HeldSignals() as held:
        yield
    if held.signum is not None:
        raise Interrupted(held.signum)
