"""What a run writes as it goes: the log (stderr above the progress bar, and LOGDIR/train.log
on rank 0), ``steps.csv`` (one row per step, :data:`STEP_FIELDS`), the TensorBoard scalars of
the training steps and the progress bar (:class:`RunLog`), and the truncation of these
records to the step a run resumes from."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import sys
from pathlib import Path

from tqdm import tqdm

from ..inference.metrics import MetricAverager
from .distributed import Runtime

__all__ = ["STEP_FIELDS", "STEPS_CSV", "train_logging", "open_tensorboard", "truncate_logs",
           "RunLog", "log_scalars"]

log = logging.getLogger(__name__)

STEPS_CSV = "steps.csv"
STEP_FIELDS = ("step", "epoch", "loss", "loss0", "loss1", "loss2", "loss3", "lr", "grad_norm",
               "step_time_s", "data_time_s", "samples_per_s", "skipped")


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


def truncate_logs(logdir: Path, step: int) -> None:
    """Drop the step and validation records after ``step``: work of an interrupted run that
    its checkpoint does not hold (a resumed run redoes it; a new run starts from step 0)."""
    path = logdir / STEPS_CSV
    if path.is_file():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, STEP_FIELDS)
            writer.writeheader()
            writer.writerows(rows)
    path = logdir / "validation.jsonl"
    if path.is_file():
        kept = [line for line in path.read_text().splitlines()
                if line.strip() and json.loads(line)["step"] <= step]
        path.write_text("".join(line + "\n" for line in kept))


class RunLog:
    """What one run records from ``start_step`` on: ``steps.csv``, the progress bar (up to
    ``total_steps``) and TensorBoard (``tb``, None without) on rank 0, and on every rank the
    time and loss of every step (for the summary).  A context manager that closes the files.
    """

    def __init__(self, logdir: Path, rt: Runtime, start_step: int, total_steps: int, *,
                 tensorboard: bool, progress: bool):
        self.start_step = start_step
        self.step_times: list[float] = []
        self.data_times: list[float] = []
        self.losses: list[float] = []
        self.tb = open_tensorboard(logdir, rt.is_main and tensorboard)
        self._csv_file = self._writer = None
        if rt.is_main:
            path = logdir / STEPS_CSV
            new = not path.is_file()
            self._csv_file = open(path, "a", newline="", buffering=1)
            self._writer = csv.DictWriter(self._csv_file, STEP_FIELDS)
            if new:
                self._writer.writeheader()
        self.bar = tqdm(total=total_steps, initial=min(start_step, total_steps), unit="step",
                        disable=not rt.is_main or not progress, dynamic_ncols=True,
                        mininterval=1.0 if sys.stderr.isatty() else 30.0)

    def add_step(self, step: int, epoch: int, result: dict, lr: float, step_time: float,
                 data_time: float, samples_per_s: float) -> None:
        """Record step ``step`` of ``epoch`` (``result``: what the step returned)."""
        self.step_times.append(step_time)
        self.data_times.append(data_time)
        self.losses.append(result["losses"][0])
        if self._writer is not None:
            self._writer.writerow(dict(zip(STEP_FIELDS, [
                step, epoch, *result["losses"], lr, result["grad_norm"],
                step_time, data_time, samples_per_s, int(result["skipped"])])))

    def show(self, result: dict, lr: float, samples_per_s: float) -> None:
        """One more step on the progress bar, with its loss, learning rate and speed."""
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{result['losses'][0]:.3f}", lr=f"{lr:.2g}",
                             sps=f"{samples_per_s:.1f}", refresh=False)

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.bar.close()
        if self._csv_file is not None:
            self._csv_file.close()
        if self.tb is not None:
            self.tb.close()


def log_scalars(tb, step: int, epoch: int, result: dict, lr: float,
                samples_per_s: float) -> None:
    """Step ``step``'s line in the log and, with a TensorBoard writer ``tb``, its scalars:
    losses, learning rate, speed, gradient norm and the metrics of its last micro-batch."""
    losses = result["losses"]
    log.info("epoch %d step %d loss %.4f lr %.3g %.1f samples/s", epoch, step, losses[0], lr,
             samples_per_s)
    if tb is None:
        return
    tb.add_scalar("train/loss", losses[0], step)
    for i, v in enumerate(losses[1:]):
        tb.add_scalar(f"train/loss{i}", v, step)
    tb.add_scalar("train/lr", lr, step)
    tb.add_scalar("train/samples_per_s", samples_per_s, step)
    tb.add_scalar("train/grad_norm", result["grad_norm"], step)
    avg = MetricAverager()
    pred = result["preds"][-1].detach().float()
    avg.update(pred, result["gt"], result["valid"])
    for key, value in avg.summary().items():
        if key not in ("images", "skipped") and math.isfinite(value):
            tb.add_scalar(f"train/{key}", value, step)
