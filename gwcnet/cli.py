"""The ``gwcnet`` command line (also ``python -m gwcnet``).

Each subcommand lives in its own module, which exposes ``add_parser(subparsers) ->
argparse.ArgumentParser`` (registering the subcommand with ``set_defaults(func=main)``) and
``main(args) -> int``.  Only the module of the subcommand being run is imported, so a slow or
missing module (``gwcnet.train`` needing tensorboard, say) never affects the others; the
top-level ``--help`` lists every subcommand from the table below without importing any.

Errors and exit status, the same for every command:

* A problem the command can name is reported as one line on stderr,
  ``gwcnet <command>: error: <message>``, the message naming the option or file and what was
  expected; no traceback.  A stop by signal is reported as
  ``gwcnet <command>: interrupted by <SIGNAL>: <what was saved>``.
* Exit status 0: done.  2: a usage or input error, found before any work starts (a bad
  option, as argparse reports it too; a missing, unreadable or malformed input file or
  checkpoint; an output path that cannot be written).  1: a failure once the work had started
  (a run that diverged, a file that could not be written, out of memory).  130 / 143 (128 +
  the signal number): stopped by SIGINT / SIGTERM, after saving what was complete.
* Inputs and output folders are checked before the work, so that a failing command has
  replaced none of the files an earlier run wrote.

Commands raise :class:`CommandError` (message and exit status) for what they detect
themselves; :func:`main` turns it, and the library's own error types (``ValueError``,
``FileNotFoundError``, :class:`~gwcnet.checkpoint.CheckpointError`: status 2; ``OSError``:
status 1), into the line above.  Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import List, Optional

import torch

from .checkpoint import CheckpointError
from .model import SIZE_MULTIPLE
from .utils import Interrupted

__all__ = ["COMMANDS", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "CommandError", "ArgumentParser",
           "positive_int", "non_negative_int", "positive_float", "fraction", "maxdisp_value",
           "padded_width", "check_maxdisp_fits", "prepare_output_dir", "build_parser", "main"]

EXIT_OK = 0
EXIT_FAILURE = 1  # the work started and could not finish
EXIT_USAGE = 2  # a bad option or input, found before any work (argparse's status too)

# name -> (module defining add_parser/main, one-line help for the top-level listing)
COMMANDS = {
    "predict": ("gwcnet.predict", "disparity maps for stereo pairs (files, globs or a list)"),
    "demo": ("gwcnet.demo", "run on scikit-image's Middlebury Motorcycle pair"),
    "train": ("gwcnet.train", "train GwcNet"),
    "evaluate": ("gwcnet.evaluate", "evaluate a checkpoint on a data set"),
    "make-lists": ("gwcnet.lists", "write the file lists of a data set"),
    "export": ("gwcnet.export", "export for deployment: ONNX, torch.export .pt2, AOTInductor"),
}


class CommandError(Exception):
    """A problem a command reports as ``gwcnet <command>: error: <message>`` (one line) and
    exit status ``code`` (:data:`EXIT_USAGE` by default, :data:`EXIT_FAILURE` once the work
    has started)."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


class ArgumentParser(argparse.ArgumentParser):
    """argparse with the error line of the convention above (no usage dump), exit status 2."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} -h')\n")


# ------------------------------------------------------------------ argument types and checks

def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def maxdisp_value(text: str) -> int:
    """argparse type of ``--maxdisp``: a positive multiple of 16."""
    value = _int(text)
    if value < SIZE_MULTIPLE or value % SIZE_MULTIPLE:
        raise argparse.ArgumentTypeError(
            f"must be a positive multiple of {SIZE_MULTIPLE} (the network's stride), got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = _float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1] (a probability or a share)."""
    value = _float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def padded_width(width: int) -> int:
    """The width the network sees: ``width`` rounded up to a multiple of 16."""
    return -(-width // SIZE_MULTIPLE) * SIZE_MULTIPLE


def check_maxdisp_fits(maxdisp: Optional[int], width: int, what: str,
                       option: str = "--maxdisp") -> None:
    """Refuse a disparity range wider than the (padded) image: no pixel can have a disparity
    beyond the image width, and the cost volume grows with the range (a huge value would
    run for minutes for nothing).  ``what`` names the image (file, crop, ...)."""
    if maxdisp is None:
        return
    limit = padded_width(width)
    if maxdisp > limit:
        raise CommandError(f"{option} {maxdisp} is wider than {what} ({width} px wide, {limit} "
                           f"after padding to a multiple of {SIZE_MULTIPLE}): it must not exceed "
                           f"the padded image width")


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


# --------------------------------------------------------------------------------- dispatch

def _load_command(name: str):
    module_name = COMMANDS[name][0]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name != module_name:
            raise  # a dependency of the module is missing: show the real traceback
        raise CommandError(f"the '{name}' command is not available in this installation "
                           f"(module {module_name} is missing)", EXIT_FAILURE) from None


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The top-level parser; the full parser of ``command`` (if given), stand-ins for the rest."""
    parser = ArgumentParser(
        prog="gwcnet",
        description="GwcNet (Group-wise Correlation Stereo Network, CVPR 2019): inference, "
                    "training and evaluation.  'gwcnet COMMAND -h' describes a command.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        if name == command:
            _load_command(name).add_parser(subparsers)
        else:
            subparsers.add_parser(name, help=help_text)
    return parser


def _raise_interrupted(signum, frame) -> None:
    raise Interrupted(signum)


def _one_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror and (err.filename or err.filename2):
        # os.replace(tmp, path) names both: the destination is the user's file.
        return f"{err.filename2 or err.filename}: {err.strerror}"
    return str(err) or type(err).__name__


def _run(args: argparse.Namespace) -> tuple[int, Optional[str]]:
    """Run the subcommand; returns (exit status, line for stderr or None)."""
    prog = f"gwcnet {args.command}"
    out_of_memory = getattr(torch, "OutOfMemoryError", None) or torch.cuda.OutOfMemoryError
    try:
        return int(args.func(args)), None
    except CommandError as err:
        return err.code, f"{prog}: error: {err}"
    except KeyboardInterrupt as err:
        signum = getattr(err, "signum", signal.SIGINT)
        detail = getattr(err, "message", "") or "stopped"
        return 128 + signum, f"{prog}: interrupted by {signal.Signals(signum).name}: {detail}"
    # The library's errors about the user's files or arguments.
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        return EXIT_USAGE, f"{prog}: error: {_one_line(err)}"
    except out_of_memory as err:
        first = str(err).splitlines()[0] if str(err) else ""
        return EXIT_FAILURE, (f"{prog}: error: out of memory ({first}); try a smaller input, "
                              f"batch or --maxdisp, or --amp bf16")
    except OSError as err:
        return EXIT_FAILURE, f"{prog}: error: {_one_line(err)}"


def main(argv: Optional[List[str]] = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return its exit status
    (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    try:
        parser = build_parser(command)
    except CommandError as err:
        print(f"gwcnet: error: {err}", file=sys.stderr)
        return err.code
    args = parser.parse_args(argv)
    # SIGTERM unwinds like Ctrl-C (finally blocks run, partial results are written) instead of
    # killing the process where it stands.
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupted) if main_thread else None
    try:
        code, line = _run(args)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    if line is not None:
        sys.stdout.flush()
        print(line, file=sys.stderr, flush=True)
    return code
