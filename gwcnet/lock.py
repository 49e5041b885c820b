"""One live gwcnet command per output folder (:class:`FolderLock`): a second ``gwcnet train``
on a run folder that another one still writes, or a second ``predict`` / ``evaluate`` into
its ``--out``, is refused with one line naming the other process, instead of both writing
checkpoints, logs and reports into the same place.

The lock is the file ``FOLDER/.gwcnet.lock``, a JSON record of its holder (pid, host,
command, start time), made complete under a temporary name and then hard-linked into place,
so that it appears atomically and whole.  The holder removes it on every exit it lives
through (the end, an exception, SIGINT/SIGTERM as :class:`~gwcnet.errors.Interrupted`).
After a crash (``kill -9``, power loss) the file stays; the next command finds that its pid
no longer runs on this host, or runs a newer process (pid reuse: the recorded start time
differs; after a reboot: the boot id differs), and takes the lock over.  Staleness is never
judged by age: a run may write nothing for hours (a long validation) and still be alive.
A lock held on another host (a shared file system) cannot be checked from here: it is
refused, with the way to remove it once that process is known to have ended.

The layers above take the lock where they write (``gwcnet train``: rank 0 only, before any
file of the run folder is touched; ``gwcnet evaluate`` and ``predict``: their ``--out``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import shlex
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import Optional, Sequence

from .errors import EXIT_USAGE, CommandError
from .files import WriteError, process_alive, temporary_path, writing

__all__ = ["LOCK_NAME", "FolderLock"]

log = logging.getLogger(__name__)

LOCK_NAME = ".gwcnet.lock"
# A lock may vanish or change hands between the attempt to create it and the reading of it;
# after this many rounds the folder is reported as contended.
_ATTEMPTS = 20
_COMMAND_SHOWN = 160  # characters of the holder's command line in a refusal
# What os.link gives on a file system without hard links (FAT, some network shares).
_NO_HARD_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV}


# ------------------------------------------------------------------------- the process

def _proc_start(pid: int) -> Optional[int]:
    """When process ``pid`` started, in clock ticks since boot (Linux; None elsewhere or
    when it does not run): a pid and this number name one process, even after pid reuse."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces and parentheses: count from its end.
    fields = stat[stat.rfind(")") + 2:].split()
    try:
        return int(fields[19])  # field 22 of stat(5), the 20th after the name
    except (IndexError, ValueError):
        return None


def _boot_id() -> Optional[str]:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def _command_line(argv: Sequence[str]) -> str:
    # ``python -m gwcnet`` runs gwcnet/__main__.py: show the command the user typed.
    first = Path(argv[0]).name if argv else "python"
    if first == "__main__.py" and Path(argv[0]).parent.name == "gwcnet":
        first = "gwcnet"
    return shlex.join([first, *argv[1:]])


def _this_process(what: str, command: Optional[str]) -> dict:
    return {"what": what, "pid": os.getpid(), "host": socket.gethostname(),
            "command": command if command is not None else _command_line(sys.argv),
            "started": time.time(), "pid_start": _proc_start(os.getpid()),
            "boot_id": _boot_id(), "token": uuid.uuid4().hex}


# --------------------------------------------------------------------------- the file

class _Unreadable(dict):
    """What :func:`_read` returns for a lock file that is not a holder's record."""


def _read(path: Path) -> Optional[dict]:
    """The record in lock file ``path``; None where there is none; an :class:`_Unreadable`
    (with ``"error"``) where the file is not a record."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        return _Unreadable(error=exc.strerror or str(exc))
    try:
        record = json.loads(text)
    except ValueError:
        record = None
    if not (isinstance(record, dict) and isinstance(record.get("pid"), int)
            and isinstance(record.get("token"), str)):
        return _Unreadable(error="not a gwcnet lock record" if text else "empty")
    return record


def _is_stale(record: dict) -> bool:
    """Whether the holder of ``record`` is known to have ended (only on this host)."""
    if record.get("host") != socket.gethostname():
        return False
    boot = record.get("boot_id")
    if boot is not None and _boot_id() not in (None, boot):
        return True  # written before this machine last started
    pid = record["pid"]
    if pid <= 0 or not process_alive(pid):
        return True
    start = record.get("pid_start")
    now = _proc_start(pid)
    return start is not None and now is not None and now != start  # the pid was reused


def _since(record: dict) -> str:
    started = record.get("started")
    if not isinstance(started, (int, float)):
        return "an unknown time"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started))


def _holder(record: dict) -> str:
    command = str(record.get("command") or "?")
    if len(command) > _COMMAND_SHOWN:
        command = command[:_COMMAND_SHOWN - 3] + "..."
    return (f"pid {record['pid']} on host {record.get('host', '?')}, since "
            f"{_since(record)}, command: {command}")


# --------------------------------------------------------------------------- the lock

class FolderLock:
    """The lock of ``folder`` for this process, held inside a ``with`` block::

        with FolderLock(out_dir, "predict", option="--out"):
            ...  # write into out_dir

    ``what`` names the use in the record (``"train"``, ``"evaluate"``, ``"predict"``),
    ``option`` the command's option for ``folder`` in messages; ``command`` is the command
    line recorded (default: this process's).  The folder must exist.  ``replaced`` is the
    record of a stale lock that was taken over (None if none).

    Raises (on entering):
        CommandError: the folder is in use by a live process (here or on another host), or
            holds a lock file that is not a record; status 2, nothing in the folder changed.
        WriteError: the lock file cannot be written (full disk, read-only folder, ...).
    """

    def __init__(self, folder: str | os.PathLike, what: str = "run", *,
                 option: Optional[str] = None, command: Optional[str] = None):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.what, self.option, self.command = what, option, command
        self.record: Optional[dict] = None
        self.replaced: Optional[dict] = None

    def __enter__(self) -> "FolderLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    @property
    def held(self) -> bool:
        return self.record is not None

    def _name(self) -> str:
        return f"{self.option} {self.folder}" if self.option else str(self.folder)

    def acquire(self) -> None:
        """Take the lock (see the class docstring for what it raises)."""
        if self.held:
            return
        record = _this_process(self.what, self.command)
        for _ in range(_ATTEMPTS):
            if self._create(record):
                self.record = record
                return
            found = _read(self.path)
            if found is None:
                continue  # released meanwhile: try again
            if isinstance(found, _Unreadable):
                # Possibly a lock being written by a file system without hard links.
                time.sleep(0.05)
                if _read(self.path) == found:
                    raise CommandError(
                        f"{self._name()} holds a lock file that is not readable ({self.path}: "
                        f"{found['error']}); if no gwcnet command writes into the folder, "
                        f"delete that file", EXIT_USAGE)
                continue
            if _is_stale(found):
                self._remove_stale(found)
                continue
            raise CommandError(self._refusal(found), EXIT_USAGE)
        raise CommandError(f"{self._name()}: could not take its lock {self.path}: other "
                           f"processes keep taking and releasing it", EXIT_USAGE)

    def _refusal(self, found: dict) -> str:
        what = found.get("what") or "command"
        if found.get("host") == socket.gethostname():
            return (f"{self._name()} is in use by another gwcnet {what} ({_holder(found)}); "
                    f"wait for it to end, or choose another folder")
        return (f"{self._name()} is in use by gwcnet {what} on another host ({_holder(found)}),"
                f" which cannot be checked from here; if it has ended, delete {self.path}")

    def _create(self, record: dict) -> bool:
        """Put ``record`` in place as the lock, whole or not at all; False if a lock is
        there."""
        data = (json.dumps(record, indent=2) + "\n").encode("utf-8")
        tmp = temporary_path(self.path)
        try:
            with writing(self.path):
                with open(tmp, "xb") as f:
                    f.write(data)
                try:
                    os.link(tmp, self.path)
                except FileExistsError:
                    return False
                except OSError as exc:
                    if exc.errno not in _NO_HARD_LINKS:
                        raise
                    return self._create_exclusive(data)
            return True
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)

    def _create_exclusive(self, data: bytes) -> bool:
        # Visible before its record is written: readers wait for it (see acquire).
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        try:
            os.write(fd, data)
        except OSError:
            os.close(fd)
            with contextlib.suppress(OSError):  # the write's error is the one to report
                self.path.unlink(missing_ok=True)
            raise
        os.close(fd)
        return True

    def _remove_stale(self, found: dict) -> None:
        """Remove the lock of ``found``, known to have ended, unless another process took
        the folder over meanwhile."""
        # Move the file aside before looking again: unlinking what was read a moment ago
        # could delete the fresh lock of a process that replaced the stale one meanwhile.
        aside = temporary_path(self.path)
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return  # another process removed it first
        except OSError as exc:
            raise WriteError(self.path, exc) from exc
        try:
            moved = _read(aside)
            if moved is not None and moved.get("token") == found.get("token"):
                self.replaced = found
                log.warning("%s: took over the lock of gwcnet %s (%s), which no longer runs",
                            self.folder, found.get("what") or "command", _holder(found))
                return
            # A fresh lock: put it back, unless yet another process holds the name by now.
            with contextlib.suppress(FileExistsError):
                os.link(aside, self.path)
        finally:
            with contextlib.suppress(OSError):
                aside.unlink(missing_ok=True)

    def release(self) -> None:
        """Give the lock up (if held and still this process's)."""
        record, self.record = self.record, None
        if record is None:
            return
        found = _read(self.path)
        if found is None or found.get("token") != record["token"]:
            return  # removed by hand, and maybe taken by another process since: not ours
        # Where the removal fails (the folder became read-only), the lock stays behind as a
        # stale one, which the next command takes over.
        with contextlib.suppress(OSError):
            self.path.unlink()
