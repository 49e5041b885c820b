"""Atomic file writes, the clean-up of what a killed writer left, strict JSON, and the one
error every writer raises when the disk says no (:class:`WriteError`)."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import re
import tempfile
import uuid
from pathlib import Path
from typing import BinaryIO, Callable, Iterable, Iterator, List, Optional, Tuple, Union

from .errors import CommandError

__all__ = ["WriteError", "os_error_of", "writing", "atomic_write", "atomic_write_files",
           "atomic_write_text", "temporary_path", "remove_stale_temporaries", "process_alive",
           "json_safe", "json_text", "write_json", "prepare_output_dir"]

# What the user can do about a cause whose strerror alone says little.
_CAUSE_HINTS = {
    errno.EFBIG: "beyond the process's file size limit (ulimit -f) or the file system's largest "
                 "file",
}


class WriteError(OSError):
    """A file that could not be written, for any cause the system gives (a full disk
    ``ENOSPC``, a quota ``EDQUOT``, a size limit ``EFBIG``, a read-only file system ``EROFS``,
    no permission ``EACCES``, ...).

    ``filename`` is the file the user knows (never a temporary), ``errno`` and ``strerror``
    those of the cause; ``str()`` is one line, ``cannot write PATH: CAUSE``.  An OSError, so
    that code which handles OSError handles it."""

    def __init__(self, path: str | os.PathLike, cause: OSError):
        reason = cause.strerror or str(cause) or type(cause).__name__
        hint = _CAUSE_HINTS.get(cause.errno)
        if hint:
            reason = f"{reason}, {hint}"
        other = cause.filename2 or cause.filename
        if other is not None and Path(os.fsdecode(other)).parent != Path(path).parent:
            # Not the file or a temporary beside it: a file the writer needed elsewhere.
            reason = f"{reason} ({os.fsdecode(other)})"
        super().__init__(cause.errno, reason, os.fspath(path))

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


def os_error_of(exc: Optional[BaseException]) -> Optional[OSError]:
    """The OSError behind ``exc``: ``exc`` itself, or the one that a RuntimeError was raised
    while handling (``torch.save`` reports a failed ``write()`` of its file as
    ``RuntimeError: ... unexpected pos``, the OSError as its context); None for anything
    else."""
    for _ in range(8):  # a chain of wrappers, not a cycle
        if isinstance(exc, OSError):
            return exc
        if not isinstance(exc, RuntimeError):
            return None
        exc = exc.__cause__ or exc.__context__
    return None


@contextlib.contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """Raise an OSError of the block (or a RuntimeError wrapping one) as a
    :class:`WriteError` naming ``path``: for a writer that appends to or opens ``path``
    itself."""
    try:
        yield
    except WriteError:
        raise
    except Exception as exc:
        cause = os_error_of(exc)
        if cause is None:
            raise
        raise WriteError(path, cause) from exc


def temporary_path(path: Path) -> Path:
    """A unique temporary name beside ``path`` that :func:`remove_stale_temporaries` knows."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


# What temporary_path makes: .<name>.<pid>.<8 hex digits>.tmp
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.tmp$")


def _discard(tmp: Path) -> None:
    # Where even the removal fails (the folder became read-only), the next run's
    # remove_stale_temporaries removes the file: the error that matters is the write's.
    with contextlib.suppress(OSError):
        tmp.unlink(missing_ok=True)


def _stage(path: Path, write: Callable[[BinaryIO], object], sync: bool) -> Path:
    """``write(file)`` into a new temporary file beside ``path``; returns its name."""
    tmp = temporary_path(path)
    try:
        with writing(path):
            with open(tmp, "xb") as f:
                write(f)
                f.flush()
                if sync:
                    os.fsync(f.fileno())
    except BaseException:
        _discard(tmp)
        raise
    return tmp


# (path, write): what atomic_write_files writes.
Writer = Tuple[Union[str, os.PathLike], Callable[[BinaryIO], object]]


def atomic_write_files(writers: Iterable[Writer], *, sync: bool = True) -> List[Path]:
    """Create or replace several files, each ``(path, write)`` as :func:`atomic_write` does,
    all or none: every file is written to its temporary first, and only when all are
    complete are they renamed into place (renames need no space).  For files that belong
    together, such as a report in two formats.  Returns the paths."""
    staged: List[Tuple[Path, Path]] = []
    try:
        for path, write in writers:
            path = Path(path)
            staged.append((path, _stage(path, write, sync)))
        for path, tmp in staged:
            with writing(path):
                os.replace(tmp, path)
    finally:
        for _, tmp in staged:
            _discard(tmp)
    return [path for path, _ in staged]


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object], *,
                 sync: bool = True) -> Path:
    """Create or replace ``path`` with what ``write(file)`` writes into a binary file.

    The data go to a temporary file beside ``path`` that is then renamed into place: a crash
    or an error mid-write never leaves a truncated file under the final name, readers see the
    old or the new file, and no temporary file is left behind.  ``sync`` flushes the data to
    the disk before the rename, so that a power loss cannot leave an empty file either (at
    the price of waiting for the disk: off for files that are cheap to make again).  The
    parent folder must exist.  Returns ``path`` as a Path.

    Raises:
        WriteError: the file could not be written (full disk, quota, size limit, read-only
            file system, permissions, ...); whatever was at ``path`` is unchanged.
    """
    return atomic_write_files([(path, write)], sync=sync)[0]


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write` of ``text``, UTF-8 encoded."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (someone else's included)."""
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
        if match is None or not entry.is_file() or process_alive(int(match["pid"])):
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


def json_text(obj) -> str:
    """``obj`` as indented strict JSON (non-finite floats as null), with a final newline."""
    return json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n"


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as :func:`json_text`, atomically."""
    atomic_write_text(path, json_text(obj))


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
