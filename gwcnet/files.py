"""Atomic file writes, the clean-up of what a killed writer left, and strict JSON."""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import uuid
from pathlib import Path
from typing import BinaryIO, Callable, List

from .errors import CommandError

__all__ = ["atomic_write", "atomic_write_text", "temporary_path", "remove_stale_temporaries",
           "json_safe", "write_json", "prepare_output_dir"]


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


def prepare_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """Create output folder ``path`` (and its parents) and check that files can be written in
    it, before any work; returns it.

    Raises:
        CommandError: ``path``, or a folder on its way, is a file; or it cannot be created or
            written (the message names ``option`` and the path).
    """
    out = Path(path)
    existing = next((p for p in (out, *out.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        where = "is a file" if existing == out else f"is under the file {existing}"
        raise CommandError(f"{option} {out} {where}, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        # os.access answers for the real uid and ignores read-only mounts: try a real file.
        fd, probe = tempfile.mkstemp(dir=out, prefix=".gwcnet-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CommandError(f"{option} {out}: cannot write there ({exc.strerror or exc})"
                           ) from None
    return out
