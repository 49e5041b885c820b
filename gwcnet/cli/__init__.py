"""The ``gwcnet`` command line (also ``python -m gwcnet``).

Each subcommand lives in its own module, which exposes ``add_parser(subparsers) ->
argparse.ArgumentParser`` (registering the subcommand with ``set_defaults(func=main)``) and
``main(args) -> int``.  Only the module of the subcommand being run is imported, so a slow or
missing module (``gwcnet.cli.train`` needing tensorboard, say) never affects the others; the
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
  replaced none of the files an earlier run wrote.  An output folder that another live
  gwcnet command writes (its ``.gwcnet.lock``, :mod:`gwcnet.lock`) is refused: status 2.
* A file that cannot be written once the work runs (a full disk, a quota, the file size
  limit, a read-only file system, no permission): ``cannot write PATH: CAUSE``, status 1;
  every file is written under a temporary name and renamed into place, so the earlier file
  of that name (the last good checkpoint) is intact and no temporary is left.

Commands raise :class:`~gwcnet.errors.CommandError` (message and exit status) for what they
detect themselves; :func:`main` turns it, and the library's own error types (``ValueError``,
``FileNotFoundError``, :class:`~gwcnet.model.checkpoint.CheckpointError`: status 2;
``OSError``: status 1), into the line above.  The library never imports this package: the
commands sit on top of it (``gwcnet.cli.args`` and ``gwcnet.cli.options`` hold what several
commands share).  Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import signal
import sys
import threading
from typing import List, Optional

import torch

from ..errors import EXIT_FAILURE, EXIT_USAGE, CommandError, Interrupted
from ..files import WriteError
from ..model.checkpoint import CheckpointError
from .args import ArgumentParser

__all__ = ["COMMANDS", "build_parser", "main"]

# name -> (module defining add_parser/main, one-line help for the top-level listing)
COMMANDS = {
    "predict": ("gwcnet.cli.predict", "disparity maps for stereo pairs (files, globs or a list)"),
    "demo": ("gwcnet.cli.demo", "run on scikit-image's Middlebury Motorcycle pair"),
    "train": ("gwcnet.cli.train", "train GwcNet"),
    "evaluate": ("gwcnet.cli.evaluate", "evaluate a checkpoint on a data set"),
    "make-lists": ("gwcnet.cli.make_lists", "write the file lists of a data set"),
    "export": ("gwcnet.cli.export", "export for deployment: ONNX, torch.export .pt2, AOTInductor"),
}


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


# How torch's DataLoader re-raises an exception of a worker process: the worker's traceback
# inside the message.
_WORKER_FAILURE = re.compile(r"\ACaught \w+ in (?P<where>.+?)\.\nOriginal Traceback", re.S)


def _one_line(err: BaseException) -> str:
    if isinstance(err, WriteError):
        return str(err)  # cannot write PATH: CAUSE
    if isinstance(err, OSError) and err.strerror and (err.filename or err.filename2):
        # os.replace(tmp, path) names both: the destination is the user's file.
        return f"{err.filename2 or err.filename}: {err.strerror}"
    text = str(err) or type(err).__name__
    worker = _WORKER_FAILURE.match(text)
    if worker:
        # The worker's own last line ("OSError: [Errno 28] No space left on device").
        last = [line for line in text.splitlines() if line.strip()][-1].strip()
        return f"{last} (in {worker['where']})"
    return text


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
