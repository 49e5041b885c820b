"""One training run as ``gwcnet train`` makes it: the process (group), the lock of the run
folder, the log files, the :class:`~gwcnet.training.trainer.Trainer`, and the tear-down."""

from __future__ import annotations

import argparse
import contextlib
import logging
from pathlib import Path

import torch

from ..files import WriteError, prepare_output_dir
from ..lock import FolderLock
from .distributed import Runtime, init_runtime, shutdown
from .logs import train_logging
from .state import LATEST, TrainingError
from .trainer import Trainer

__all__ = ["run_lock", "run_training"]

log = logging.getLogger(__name__)


def run_lock(logdir: Path, rt: Runtime):
    """The lock of the run folder (:class:`~gwcnet.lock.FolderLock`), held by rank 0 only:
    the ranks of one distributed run write into one folder (rank 0 its files), and a second
    run of any size meets the lock of its rank 0."""
    if not rt.is_main:
        return contextlib.nullcontext()
    return FolderLock(logdir, "train", option="--logdir")


def _write_failure(exc: WriteError, logdir: Path, trainer: Trainer | None) -> TrainingError:
    """The run's last message after ``exc``: the file and the cause, and what is on disk."""
    if trainer is not None:
        kept = trainer.checkpoints.kept(Path(exc.filename))
    elif (logdir / LATEST).is_file():
        kept = f"the last good checkpoint, {logdir / LATEST}, is intact"
    else:
        kept = "no checkpoint had been written"
    return TrainingError(f"{exc} ({kept})")


def run_training(args: argparse.Namespace) -> dict:
    """Set up the process (group), take the run folder, train, tear down; returns the
    summary.

    Raises:
        CommandError: another live run writes into ``--logdir`` (status 2).
        TrainingError: a file of the run cannot be written (its message names the file, the
            cause and the last good checkpoint), or the run cannot go on.
    """
    rt = init_runtime(args.device)
    logdir = prepare_output_dir(args.logdir, "--logdir")
    if args.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    elif rt.device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed crop sizes: autotuning pays off
    trainer = None
    try:
        # The lock comes before any file of the run is opened (train.log first).
        with run_lock(logdir, rt), train_logging(logdir, rt) as log_file:
            trainer = Trainer(args, rt, log_file)
            if trainer.finished:
                if rt.is_main:
                    log.info("nothing to do: the run in %s is at step %d, its last; "
                             "summary.json and the checkpoints are unchanged", logdir,
                             trainer.step)
                return {"status": "finished_before", "step": trainer.step, "signal": None}
            summary = trainer.run()
            if rt.is_main:
                log.info("done (%s): step %d, %s steps/s, %s samples/s, peak memory %.2f GiB "
                         "(%s); summary in %s", summary["status"], summary["step"],
                         _rate(summary["steps_per_s"], 3), _rate(summary["samples_per_s"], 1),
                         summary["peak_memory_gib"], summary["peak_memory_kind"],
                         logdir / "summary.json")
            return summary
    except WriteError as exc:
        raise _write_failure(exc, logdir, trainer) from None
    finally:
        shutdown(rt)


def _rate(value: float | None, decimals: int) -> str:
    return "n/a" if value is None else f"{value:.{decimals}f}"


