"""``gwcnet make-lists``: discover a data set in its standard layout and write its list files
(:func:`gwcnet.data.lists.make_lists`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..data.lists import LIST_DATASETS, make_lists
from ..files import prepare_output_dir
from .options import add_discovery_arguments

__all__ = ["add_parser", "main"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``make-lists`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "make-lists", help="write list files for a data set found in its standard layout",
        description="Discover a data set in its standard folder layout and write the list "
                    "files (lines 'left right [disparity]', relative to ROOT) that "
                    "`gwcnet train/evaluate --trainlist/--testlist` read.")
    p.add_argument("dataset", choices=LIST_DATASETS, help="which data set")
    p.add_argument("root", help="the data set root folder")
    p.add_argument("-o", "--out", default="filenames",
                   help="folder for the list files (default: ./filenames)")
    add_discovery_arguments(p)
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    if not Path(args.root).is_dir():
        raise FileNotFoundError(f"data set root folder {args.root} not found")
    prepare_output_dir(args.out, "--out")
    incomplete: list[str] = []
    written = make_lists(args.dataset, args.root, args.out, pass_=args.pass_, gt=args.gt,
                         resolution=args.resolution, incomplete=incomplete)
    for path, count in written.items():
        print(f"{path}: {count} samples")
    if incomplete:
        print(f"gwcnet make-lists: warning: left out {len(incomplete)} incomplete sample(s) "
              f"with missing files, e.g. {incomplete[0]}", file=sys.stderr)
    return 0
