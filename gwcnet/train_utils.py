"""Run-time helpers of training: the learning-rate schedule, the stop request (SIGINT /
SIGTERM), logging (file, stderr above the progress bar, TensorBoard) and the RNG states kept in
a training checkpoint."""

from __future__ import annotations

import contextlib
import logging
import random
import signal
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .distributed import Runtime
from .utils import StopSignals

__all__ = ["parse_lrepochs", "learning_rate", "StopRequest", "train_logging", "open_tensorboard",
           "rng_state", "set_rng_state"]

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------- schedule

def parse_lrepochs(text: str) -> tuple[list[int], float]:
    """``"10,12,14,16:2"`` -> ``([10, 12, 14, 16], 2.0)``: the epochs at which the learning
    rate is divided by the factor (the authors' ``--lrepochs`` format)."""
    epochs_text, sep, factor_text = text.partition(":")
    try:
        milestones = [int(e) for e in epochs_text.split(",") if e.strip()]
        factor = float(factor_text)
    except ValueError:
        raise ValueError(f"--lrepochs must look like '10,12,14,16:2' (epochs:divisor), got "
                         f"{text!r}") from None
    if not sep or not milestones or factor <= 0 or any(e < 0 for e in milestones):
        raise ValueError(f"--lrepochs must look like '10,12,14,16:2' with epochs >= 0 and a "
                         f"positive divisor, got {text!r}")
    return sorted(milestones), factor


def learning_rate(base: float, epoch: int, milestones: list[int], factor: float) -> float:
    """The authors' step schedule: ``base / factor ** (number of milestones <= epoch)``."""
    return base / factor ** sum(1 for m in milestones if epoch >= m)


# ------------------------------------------------------------------------- stop request

class StopRequest(StopSignals):
    """SIGINT/SIGTERM handlers that ask the training loop to stop.

    The loop sets ``step_in_progress`` (the number of the step running, None between steps)
    and ``steps_done``, so that the message says exactly where the run stops: at the end of
    the step in progress, or at once between steps.  In a distributed run all processes stop
    after the same step: the one in progress or, between steps, the next.  A second SIGINT
    raises KeyboardInterrupt at once.  Installed only in the main thread; restored on exit.
    """

    def __init__(self, distributed: bool = False) -> None:
        super().__init__()
        self.step_in_progress: int | None = None
        self.steps_done = 0
        self.distributed = distributed

    def requested(self) -> bool:
        """Whether a stop signal came."""
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        super()._handle(signum, frame)
        name = signal.Signals(signum).name
        if self.step_in_progress is not None:
            log.warning("received %s during step %d: stopping when it ends (a second Ctrl-C "
                        "stops at once, without saving it)", name, self.step_in_progress)
        elif self.distributed:
            log.warning("received %s after step %d: stopping after the next step", name,
                        self.steps_done)
        else:
            log.warning("received %s after step %d, between steps: stopping now", name,
                        self.steps_done)


# ------------------------------------------------------------------------------ logging

class _TqdmHandler(logging.StreamHandler):
    """Log lines printed above the progress bar instead of through it."""

    def emit(self, record: logging.LogRecord) -> None:
        tqdm.write(self.format(record), file=sys.stderr)


@contextlib.contextmanager
def train_logging(logdir: Path, rt: Runtime):
    """Rank 0: INFO to stderr and LOGDIR/train.log; other ranks: warnings to stderr."""
    logger = logging.getLogger("gwcnet")
    prefix = f"[rank {rt.rank}] " if rt.distributed else ""
    fmt = logging.Formatter(f"%(asctime)s {prefix}%(levelname)s %(message)s", "%H:%M:%S")
    handlers: list[logging.Handler] = [_TqdmHandler()]
    if rt.is_main:
        handlers.append(logging.FileHandler(logdir / "train.log"))
    for h in handlers:
        h.setFormatter(fmt)
        logger.addHandler(h)
    old_level, old_propagate = logger.level, logger.propagate
    logger.setLevel(logging.INFO if rt.is_main else logging.WARNING)
    logger.propagate = False
    try:
        yield
    finally:
        for h in handlers:
            logger.removeHandler(h)
            h.close()
        logger.setLevel(old_level)
        logger.propagate = old_propagate


def open_tensorboard(logdir: Path, enabled: bool):
    """A TensorBoard ``SummaryWriter`` on ``logdir``; None when disabled or not installed."""
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        log.warning("TensorBoard logging is off: %s. Install the 'tensorboard' package to get "
                    "it (or pass --no-tensorboard to silence this).", exc)
        return None
    return SummaryWriter(str(logdir))


# ---------------------------------------------------------------------------- RNG state

def rng_state() -> dict:
    """The Python, NumPy, torch and CUDA generator states, as a checkpoint can hold them."""
    np_state = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned (the CUDA states of the devices present)."""
    random.setstate(state["python"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"][:torch.cuda.device_count()])
