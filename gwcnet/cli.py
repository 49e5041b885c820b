"""The ``gwcnet`` command line (also ``python -m gwcnet``).

Each subcommand lives in its own module, which exposes ``add_parser(subparsers) ->
argparse.ArgumentParser`` (registering the subcommand with ``set_defaults(func=main)``) and
``main(args) -> int``.  Only the module of the subcommand being run is imported, so a slow or
missing module (``gwcnet.train`` needing tensorboard, say) never affects the others; the
top-level ``--help`` lists every subcommand from the table below without importing any.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import List, Optional

from .checkpoint import CheckpointError

__all__ = ["COMMANDS", "build_parser", "main"]

# name -> (module defining add_parser/main, one-line help for the top-level listing)
COMMANDS = {
    "predict": ("gwcnet.predict", "disparity maps for stereo pairs (files, globs or a list)"),
    "demo": ("gwcnet.demo", "run on scikit-image's Middlebury Motorcycle pair"),
    "train": ("gwcnet.train", "train GwcNet"),
    "evaluate": ("gwcnet.evaluate", "evaluate a checkpoint on a data set"),
    "make-lists": ("gwcnet.lists", "write the file lists of a data set"),
    "export": ("gwcnet.export", "export for deployment: ONNX, torch.export .pt2, AOTInductor"),
}


def _load_command(name: str):
    module_name = COMMANDS[name][0]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name != module_name:
            raise  # a dependency of the module is missing: show the real traceback
        raise SystemExit(f"gwcnet: the '{name}' command is not available in this installation "
                         f"(module {module_name} is missing)") from None


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The top-level parser; the full parser of ``command`` (if given), stand-ins for the rest."""
    parser = argparse.ArgumentParser(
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


def main(argv: Optional[List[str]] = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return its exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    args = build_parser(command).parse_args(argv)
    try:
        return int(args.func(args))
    # Problems with the user's files or arguments: a one-line message, not a traceback.
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"gwcnet {args.command}: error: {err}", file=sys.stderr)
        return 2
