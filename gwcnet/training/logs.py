"""What a run writes as it goes: the log (stderr above the progress bar, and LOGDIR/train.log
on rank 0), ``steps.csv`` (one row per step, :data:`STEP_FIELDS`), the TensorBoard scalars of
the training steps and the progress bar (:class:`RunLog`), and the truncation of these
records to the step a run resumes from.

A record that cannot be written (a full disk, a quota, a read-only file system) stops the run
with a :class:`~gwcnet.files.WriteError` naming the file, at once or, for the writers that do
not report to the loop themselves (logging's file handler; TensorBoard, which writes in a
thread of its own), at the next step (:meth:`RunLog.check`): never a traceback in the middle
of the log, never a run that goes on without its records."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import sys
import threading
from pathlib import Path
from typing import Optional

from tqdm import tqdm

from ..files import WriteError, atomic_write_text, os_error_of, writing
from ..inference.metrics import MetricAverager
from .distributed import Runtime

__all__ = ["STEP_FIELDS", "STEPS_CSV", "LogFile", "train_logging", "TensorBoard",
           "open_tensorboard", "truncate_logs", "RunLog", "log_scalars"]

log = logging.getLogger(__name__)

STEPS_CSV = "steps.csv"
STEP_FIELDS = ("step", "epoch", "loss", "loss0", "loss1", "loss2", "loss3", "lr", "grad_norm",
               "step_time_s", "data_time_s", "samples_per_s", "skipped")


class _TqdmHandler(logging.StreamHandler):
    """Log lines printed above the progress bar instead of through it."""

    def emit(self, record: logging.LogRecord) -> None:
        tqdm.write(self.format(record), file=sys.stderr)


class LogFile(logging.FileHandler):
    """LOGDIR/train.log.  logging reports a line that cannot be written with a traceback on
    stderr and goes on without the file; here the first such error is kept in ``error``,
    the lines after it are dropped, and :meth:`check` raises it (a WriteError)."""

    def __init__(self, path: Path):
        with writing(path):
            super().__init__(path)
        self.error: Optional[WriteError] = None

    def emit(self, record: logging.LogRecord) -> None:
        if self.error is None:
            super().emit(record)

    def handleError(self, record: logging.LogRecord) -> None:
        cause = os_error_of(sys.exc_info()[1])
        if cause is None:
            super().handleError(record)  # a bad format string: logging's own report
        elif self.error is None:
            self.error = WriteError(self.baseFilename, cause)

    def check(self) -> None:
        """Raise the error of a line that could not be written, if any."""
        if self.error is not None:
            raise self.error


@contextlib.contextmanager
def train_logging(logdir: Path, rt: Runtime):
    """Rank 0: INFO to stderr and LOGDIR/train.log; other ranks: warnings to stderr.  Yields
    the :class:`LogFile` of train.log (None on other ranks); on leaving, raises its error
    (unless another exception is on its way)."""
    logger = logging.getLogger("gwcnet")
    prefix = f"[rank {rt.rank}] " if rt.distributed else ""
    fmt = logging.Formatter(f"%(asctime)s {prefix}%(levelname)s %(message)s", "%H:%M:%S")
    log_file = LogFile(logdir / "train.log") if rt.is_main else None
    handlers: list[logging.Handler] = [_TqdmHandler(), *([log_file] if log_file else [])]
    for h in handlers:
        h.setFormatter(fmt)
        logger.addHandler(h)
    old_level, old_propagate = logger.level, logger.propagate
    logger.setLevel(logging.INFO if rt.is_main else logging.WARNING)
    logger.propagate = False
    try:
        yield log_file
    finally:
        for h in handlers:
            logger.removeHandler(h)
            h.close()
        logger.setLevel(old_level)
        logger.propagate = old_propagate
    if log_file is not None:
        log_file.check()


class TensorBoard:
    """A TensorBoard ``SummaryWriter`` (``writer``, on ``logdir``) whose write errors become
    a WriteError naming its event file: raised by the call that meets one, or by
    :meth:`check`.

    The writer writes in a thread of its own: a failed write there ends that thread with a
    traceback on stderr (Python's threading.excepthook), and the run learns of it only when
    it next logs.  While the writer is open, a hook of ours takes that thread's OSError
    instead, silently, for :meth:`check` to raise."""

    def __init__(self, writer, logdir: Path):
        self.writer = writer
        event_writer = getattr(getattr(writer, "file_writer", None), "event_writer", None)
        self.path = Path(getattr(event_writer, "_file_name", None) or logdir)
        self.error: Optional[WriteError] = None
        self._previous_hook = threading.excepthook
        threading.excepthook = self._thread_failed

    def _thread_failed(self, args) -> None:
        cause = os_error_of(args.exc_value)
        if cause is not None and type(args.thread).__module__.startswith("tensorboard"):
            self.error = self.error or WriteError(self.path, cause)
            return
        self._previous_hook(args)

    def check(self) -> None:
        """Raise the error of a write that failed in the writer's thread, if any."""
        if self.error is not None:
            raise self.error

    def _call(self, method, *args, **kwargs):
        self.check()
        try:
            return method(*args, **kwargs)
        except Exception as exc:
            cause = os_error_of(exc)
            if cause is None:
                raise
            self.error = self.error or WriteError(self.path, cause)
            raise self.error from exc

    def add_scalar(self, *args, **kwargs):
        return self._call(self.writer.add_scalar, *args, **kwargs)

    def add_image(self, *args, **kwargs):
        return self._call(self.writer.add_image, *args, **kwargs)

    def flush(self) -> None:
        self._call(self.writer.flush)

    def close(self) -> None:
        """Write what is pending and close the file (also after an error: the file is
        closed, the thread ended); raises the first error, if any."""
        try:
            try:
                self.writer.close()
            except Exception as exc:
                cause = os_error_of(exc)
                if cause is None:
                    raise
                self.error = self.error or WriteError(self.path, cause)
            self.check()
        finally:
            if threading.excepthook == self._thread_failed:
                threading.excepthook = self._previous_hook


def open_tensorboard(logdir: Path, enabled: bool) -> Optional[TensorBoard]:
    """A :class:`TensorBoard` writer on ``logdir``; None when disabled or not installed."""
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        log.warning("TensorBoard logging is off: %s. Install the 'tensorboard' package to get "
                    "it (or pass --no-tensorboard to silence this).", exc)
        return None
    with writing(logdir):
        writer = SummaryWriter(str(logdir))
    return TensorBoard(writer, logdir)


def _complete(row: dict) -> bool:
    """Whether a steps.csv row is whole (a write cut short by a full disk leaves a part of
    one) and its step a number."""
    if None in row or any(row.get(k) is None for k in STEP_FIELDS):
        return False
    return row["step"].isdigit()


def truncate_logs(logdir: Path, step: int) -> None:
    """Drop the step and validation records after ``step``: work of an interrupted run that
    its checkpoint does not hold (a resumed run redoes it; a new run starts from step 0).
    The files are replaced atomically: a failure keeps them as they were."""
    path = logdir / STEPS_CSV
    if path.is_file():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if _complete(r) and int(r["step"]) <= step]
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, STEP_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(path, text.getvalue())
    path = logdir / "validation.jsonl"
    if path.is_file():
        kept = []
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                continue  # the part of a line that a failed write left
            if record["step"] <= step:
                kept.append(line)
        atomic_write_text(path, "".join(line + "\n" for line in kept))


class RunLog:
    """What one run records from ``start_step`` on: ``steps.csv``, the progress bar (up to
    ``total_steps``) and TensorBoard (``tb``, None without) on rank 0, and on every rank the
    time and loss of every step (for the summary).  A context manager that closes the files.
    """

    def __init__(self, logdir: Path, rt: Runtime, start_step: int, total_steps: int, *,
                 tensorboard: bool, progress: bool, log_file: Optional[LogFile] = None):
        self.start_step = start_step
        self.step_times: list[float] = []
        self.data_times: list[float] = []
        self.losses: list[float] = []
        self.log_file = log_file
        self.csv_path = logdir / STEPS_CSV
        self._csv_file = self._writer = self.tb = None
        self.bar = tqdm(total=total_steps, initial=min(start_step, total_steps), unit="step",
                        disable=not rt.is_main or not progress, dynamic_ncols=True,
                        mininterval=1.0 if sys.stderr.isatty() else 30.0)
        try:
            self.tb = open_tensorboard(logdir, rt.is_main and tensorboard)
            if rt.is_main:
                new = not self.csv_path.is_file()
                with writing(self.csv_path):
                    self._csv_file = open(self.csv_path, "a", newline="", buffering=1)
                    self._writer = csv.DictWriter(self._csv_file, STEP_FIELDS)
                    if new:
                        self._writer.writeheader()
        except BaseException:
            self._close(failing=True)
            raise

    def add_step(self, step: int, epoch: int, result: dict, lr: float, step_time: float,
                 data_time: float, samples_per_s: float) -> None:
        """Record step ``step`` of ``epoch`` (``result``: what the step returned)."""
        self.step_times.append(step_time)
        self.data_times.append(data_time)
        self.losses.append(result["losses"][0])
        if self._writer is not None:
            with writing(self.csv_path):  # line-buffered: each row is written here
                self._writer.writerow(dict(zip(STEP_FIELDS, [
                    step, epoch, *result["losses"], lr, result["grad_norm"],
                    step_time, data_time, samples_per_s, int(result["skipped"])])))

    def check(self) -> None:
        """Raise the first write error of train.log or TensorBoard (see the module
        docstring), if any: after each step."""
        if self.log_file is not None:
            self.log_file.check()
        if self.tb is not None:
            self.tb.check()

    def show(self, result: dict, lr: float, samples_per_s: float) -> None:
        """One more step on the progress bar, with its loss, learning rate and speed."""
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{result['losses'][0]:.3f}", lr=f"{lr:.2g}",
                             sps=f"{samples_per_s:.1f}", refresh=False)

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._close(failing=exc_type is not None)

    def _close(self, failing: bool) -> None:
        """Close the files; their errors are raised unless another exception is already on
        its way (which they must not replace)."""
        self.bar.close()
        closers = []
        if self._csv_file is not None:
            closers.append((self.csv_path, self._csv_file.close))
        if self.tb is not None:
            closers.append((self.tb.path, self.tb.close))
        first = None
        for path, close in closers:
            try:
                with writing(path):
                    close()
            except WriteError as err:
                first = first or err
        if first is not None and not failing:
            raise first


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
