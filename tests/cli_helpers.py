"""Running ``gwcnet`` command lines for the tests: in batches (``cli_batch.py``) or as a real
``python -m gwcnet`` process in the background (for signals), and checking what a user sees."""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from gwcnet import cli

REPO = Path(__file__).resolve().parents[1]
# The worktree's gwcnet, and no default checkpoint from the environment.
ENV = {k: v for k, v in os.environ.items() if k != "GWCNET_WEIGHTS"}
ENV["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")


@dataclass
class Result:
    """What one command line gave: its arguments, exit status, stdout and stderr."""

    argv: list
    code: int
    stdout: str
    stderr: str


def without_permission_override() -> None:
    """For ``preexec_fn``: the child, even as root, is refused what file permissions refuse.

    Root passes every permission check through CAP_DAC_OVERRIDE (and CAP_DAC_READ_SEARCH), and
    CI runs as root; dropping both from the capability bounding set before ``exec`` leaves the
    new program without them, so a read-only folder refuses it as it refuses a user."""
    if os.geteuid() != 0:
        return
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


PR_CAPBSET_DROP, CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 24, 1, 2  # linux/prctl.h, capability.h


def run_batch(tmp_path: Path, *command_lines: list, preexec_fn=None) -> list[Result]:
    """Run the command lines (lists of str / Path) one after the other in one child process
    (see ``cli_batch.py``), in ``tmp_path``; ``preexec_fn`` as for :class:`subprocess.Popen`
    (e.g. :func:`without_permission_override`)."""
    argvs = [[str(a) for a in argv] for argv in command_lines]
    results = tmp_path / f"results_{time.monotonic_ns()}.json"
    proc = subprocess.run([sys.executable, str(REPO / "tests" / "cli_batch.py"), str(results)],
                          input=json.dumps(argvs), capture_output=True, text=True, env=ENV,
                          cwd=tmp_path, timeout=900, preexec_fn=preexec_fn)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [Result(**r) for r in json.loads(results.read_text())]


def assert_error(result: Result, code: int, *fragments: str) -> str:
    """``result`` failed with ``code`` and one error line holding every fragment, the last on
    stderr (after log lines, progress bars and warnings, if any), without a traceback; returns
    that line."""
    command = result.argv[0] if result.argv and result.argv[0] in cli.COMMANDS else None
    prefix = f"gwcnet {command}: " if command else "gwcnet: "
    context = f"{result.argv}\nstdout: {result.stdout[-1500:]}\nstderr: {result.stderr[-3000:]}"
    assert result.code == code, context
    assert "Traceback" not in result.stderr, context
    lines = result.stderr.strip().splitlines()
    assert lines, context
    *before, last = lines
    assert not any(": error:" in line for line in before), context
    assert last.startswith(prefix + ("interrupted by" if code > 128 else "error:")), context
    for fragment in fragments:
        assert fragment in last, f"{fragment!r} not in {last!r}"
    return last


@dataclass
class Running:
    """A ``python -m gwcnet`` process in the background; its output lines are collected as
    they come."""

    argv: list
    proc: subprocess.Popen
    stdout: list[str] = field(default_factory=list)
    stderr: list[str] = field(default_factory=list)
    readers: list[threading.Thread] = field(default_factory=list)

    def wait_until(self, condition, what: str, timeout: float = 300) -> None:
        """Poll ``condition()`` until it holds; fail if the process ends or time runs out."""
        deadline = time.monotonic() + timeout
        while not condition():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                pytest.fail(f"the process ended or timed out before {what}: "
                            f"{''.join(self.stderr)[-3000:]}")
            time.sleep(0.05)

    def finish(self, timeout: float = 300) -> Result:
        """Wait for the end; the whole output."""
        try:
            self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        for reader in self.readers:
            reader.join(timeout=30)
        return Result(self.argv, self.proc.returncode, "".join(self.stdout),
                      "".join(self.stderr))


def start(argv: list, cwd: Path, preamble: str = "") -> Running:
    """Start ``python -m gwcnet ARGV`` in ``cwd``; with ``preamble``, that Python code runs
    first in the same process (to slow a step down where the test needs it, say)."""
    argv = [str(a) for a in argv]
    command = ["-m", "gwcnet", *argv]
    if preamble:
        command = ["-c", f"{preamble}\nimport sys\nfrom gwcnet.cli import main\n"
                         f"sys.exit(main({argv!r}))"]
    proc = subprocess.Popen([sys.executable, *command], env=ENV, cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    running = Running(argv, proc)
    for stream, lines in ((proc.stdout, running.stdout), (proc.stderr, running.stderr)):
        reader = threading.Thread(target=lines.extend, args=(stream,), daemon=True)
        reader.start()
        running.readers.append(reader)
    return running
