"""One training run as ``gwcnet train`` makes it: the process (group), the log files, the
:class:`~gwcnet.training.trainer.Trainer`, and the tear-down."""

from __future__ import annotations

import argparse
import logging

import torch

from ..files import prepare_output_dir
from .distributed import init_runtime, shutdown
from .logs import train_logging
from .trainer import Trainer

__all__ = ["run_training"]

log = logging.getLogger(__name__)


def run_training(args: argparse.Namespace) -> dict:
    """Set up the process (group), train, tear down; returns the summary."""
    rt = init_runtime(args.device)
    logdir = prepare_output_dir(args.logdir, "--logdir")
    if args.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    elif rt.device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed crop sizes: autotuning pays off
    try:
        with train_logging(logdir, rt):
            trainer = Trainer(args, rt)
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
    finally:
        shutdown(rt)


def _rate(value: float | None, decimals: int) -> str:
    return "n/a" if value is None else f"{value:.{decimals}f}"


