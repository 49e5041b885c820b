"""argparse pieces shared by the commands: the parser whose errors follow the convention of
:mod:`gwcnet.cli`, the argument types, and the checks of a disparity range against an image."""

from __future__ import annotations

import argparse
import math
from typing import Optional

from ..errors import EXIT_USAGE, CommandError
from ..model.network import SIZE_MULTIPLE

__all__ = ["ArgumentParser", "positive_int", "non_negative_int", "positive_float", "fraction",
           "finite_float", "non_negative_float", "share", "maxdisp_value", "padded_width",
           "check_maxdisp_fits"]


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
    value = finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1] (a probability or a share)."""
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def share(text: str) -> float:
    """argparse type: a share in (0, 1] (of pixels kept, say)."""
    value = finite_float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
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
