"""The training loop of ``gwcnet train`` (:class:`Trainer`): one run of the authors' recipe on
one CPU/GPU or many under ``torchrun``.

Robustness:

* checkpoints (``LOGDIR/checkpoint_latest.ckpt`` every ``--save-every`` steps and at the end of
  each epoch, plus ``checkpoint_<epoch>.ckpt`` per epoch) are written atomically and hold the
  model, optimizer, grad scaler, epoch, step, the position in the epoch and the RNG states;
  ``--resume`` continues from the latest one exactly: the data order and every augmentation
  are functions of (seed, epoch, sample), so a resumed run computes the same steps as one that
  never stopped;
* a non-finite loss or gradient skips the step (weights, optimizer and BatchNorm statistics
  untouched); more than ``--max-nonfinite`` in a row stops the run;
* unreadable samples are replaced by the next readable one, logged and counted; more than
  ``--max-bad-samples`` stops the run;
* a file that cannot be written (a checkpoint, steps.csv, train.log, TensorBoard,
  summary.json: a full disk, a quota, the file size limit, a read-only file system) stops the
  run with a WriteError naming it; checkpoints are renamed into place whole, so the last good
  one stays as it was;
* SIGINT/SIGTERM finish the step in progress (one process: a signal between steps stops at
  once), write a checkpoint of that step and exit; a second SIGINT stops at once, saving
  nothing (the last checkpoint stays).  A checkpoint is never written with non-finite
  weights or optimizer state; temporary files left by a process killed while writing one are
  removed when a run starts in the folder.

Distributed: one process per GPU (NCCL) or CPU process (gloo); ``--batch-size`` is the global
batch.  The loss is normalised by the valid pixel count of the *global* batch, so the loss and
gradient equal a single process's on the same global batch, up to rounding, wherever
BatchNorm sees the same batches: with ``--sync-bn``, or against a single process run with
``--accum-steps N`` (whose N micro-batches are the N processes' batches).  Rank 0 writes the
logs, checkpoints, ``steps.csv`` (loss of every step) and ``summary.json`` (throughput, peak
memory, final validation).

The parts: the options, network and data (:mod:`.build`), the step and its limits
(:mod:`.step`), the schedule (:mod:`.schedule`), checkpoints and resume (:mod:`.state`), the
records (:mod:`.logs`, :mod:`.summary`), validation (:mod:`.validation`) and the stop request
(:mod:`.stop`); :class:`Trainer` puts them together and runs the epochs.
"""

from __future__ import annotations

import argparse
import logging
import signal
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from ..data.datasets import stop_workers
from ..errors import Interrupted
from ..files import write_json
from .build import check_options, training_data, training_model
from .distributed import Runtime
from .logs import LogFile, RunLog, log_scalars, truncate_logs
from .schedule import final_step, learning_rate, parse_lrepochs
from .state import (LATEST, Checkpoints, check_resume, find_resume_checkpoint, remove_temporaries,
                    restore_training_state, training_state)
from .step import StepLimits, TrainStep
from .stop import StopRequest
from .summary import peak_memory, run_summary
from .validation import Validation, log_images

__all__ = ["Trainer"]

log = logging.getLogger(__name__)


class Trainer:
    """One training run; see the module docstring.  ``run()`` returns the summary dict.

    ``epoch`` is the current epoch, ``batch_in_epoch`` the batches of it already done and
    ``step`` the steps done in total; a resumed run takes them from its checkpoint.
    """

    def __init__(self, args: argparse.Namespace, rt: Runtime, log_file: LogFile | None = None):
        self.args, self.rt, self.log_file = args, rt, log_file
        self.logdir = Path(args.logdir)
        self.milestones, self.lr_factor = parse_lrepochs(args.lrepochs)
        self.local_batch, self.crop = check_options(args, rt)
        self.epoch = self.batch_in_epoch = self.step = 0
        self.limits = StepLimits(args.max_bad_samples, args.max_nonfinite, self.logdir / LATEST)
        ckpt = find_resume_checkpoint(self.logdir, args.resume)
        self.net, self.model = training_model(args, rt, ckpt)
        self.maxdisp = self.net.maxdisp
        self.data = training_data(args, rt, self.crop, self.maxdisp, self.local_batch)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=args.lr, betas=(0.9, 0.999))
        self.scaler = torch.amp.GradScaler(rt.device.type, enabled=args.amp == "fp16")
        if ckpt is not None:
            check_resume(ckpt, args)
            self.epoch, self.batch_in_epoch, self.step = restore_training_state(
                ckpt.extra, self.optimizer, self.scaler, self.limits.counts)
            log.info("resumed at step %d (epoch %d, batch %d)", self.step, self.epoch,
                     self.batch_in_epoch)
        self.total_steps = final_step(args.epochs, self.data.sampler.batches_per_epoch,
                                      args.max_steps, self.step, self.logdir)
        self.checkpoints = Checkpoints(self.logdir, rt.is_main, self.step)
        if rt.is_main:
            remove_temporaries(self.logdir)
            truncate_logs(self.logdir, self.step)
        self.validation = Validation(self.net, self.data.val_set, rt, args, self.maxdisp,
                                     self.data.workers, self.logdir)
        self.stepper = TrainStep(self.net, self.model, self.optimizer, self.scaler, rt,
                                 maxdisp=self.maxdisp, amp=args.amp,
                                 accum_steps=args.accum_steps)

    @property
    def finished(self) -> bool:
        """Whether the run is already at its last step (a resumed finished run)."""
        return self.step >= self.total_steps

    def train_step(self, batch: dict, stop_requested) -> dict:
        """One optimizer step; see :meth:`TrainStep.__call__ <.step.TrainStep.__call__>`."""
        # A method the loop calls, so that a step can be wrapped (the tests crash it, or
        # poison the weights after it).
        return self.stepper(batch, stop_requested)

    # ------------------------------------------------------------------------- checkpoints

    def _training_state(self) -> dict:
        return training_state(self.args, self.rt.world_size, self.optimizer, self.scaler,
                              self.limits.counts, epoch=self.epoch,
                              batch_in_epoch=self.batch_in_epoch, step=self.step)

    def _checkpoint(self, epoch_end: bool) -> None:
        """The checkpoint of the current step; at the end of an epoch, also that epoch's."""
        self.checkpoints.write(self.net, self.step, self._training_state,
                               self.epoch - 1 if epoch_end else None)

    def _checkpoint_if_due(self) -> None:
        """Every ``--save-every`` steps (the end of an epoch writes its own checkpoint)."""
        if (self.step % self.args.save_every == 0
                and self.batch_in_epoch < self.data.sampler.batches_per_epoch):
            self._checkpoint(epoch_end=False)

    # --------------------------------------------------------------------------------- run

    def run(self) -> dict:
        """Train to ``--epochs`` / ``--max-steps`` or a stop request; validate at the end;
        write (rank 0) and return the summary."""
        a, rt = self.args, self.rt
        total_steps = self.total_steps
        if rt.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(rt.device)
        self.checkpoints.last_saved_step = self.step
        with RunLog(self.logdir, rt, self.step, total_steps, tensorboard=not a.no_tensorboard,
                    progress=not a.no_progress, log_file=self.log_file) as record, \
                StopRequest(rt.distributed) as stop_request:
            log.info("training %s (%s, maxdisp %d, impl %s, amp %s) on %s x %d, global batch "
                     "%d, %d steps/epoch, %d workers/process", self.net.name, self.net.variant,
                     self.maxdisp, a.impl, a.amp, rt.device, rt.world_size, a.batch_size,
                     self.data.sampler.batches_per_epoch, self.data.workers)
            wall0 = time.perf_counter()
            stop_request.steps_done = self.step
            try:
                status = self._train(total_steps, record, stop_request)
                if self.checkpoints.last_saved_step != self.step:
                    self._checkpoint(epoch_end=False)
            except KeyboardInterrupt:
                # The second SIGINT: whatever was under way (a step, a checkpoint write) is
                # dropped; the checkpoint on disk is the last complete one.
                latest = self.checkpoints.latest
                kept = (f"the last checkpoint is {latest} (step "
                        f"{self.checkpoints.last_saved_step})"
                        if latest.is_file() else "no checkpoint was written")
                raise Interrupted(signal.SIGINT, f"second SIGINT: stopped at once with "
                                  f"{self.step} step(s) done; {kept}") from None
            if status == "interrupted":
                log.warning("stopped by %s after step %d; checkpoint %s (step %d)",
                            signal.Signals(stop_request.signum or signal.SIGTERM).name,
                            self.step, self.checkpoints.latest, self.step)
            train_wall = time.perf_counter() - wall0
            peaks = peak_memory(rt)
            validation = (self.validation(self.step, self.epoch, record.tb)
                          if status != "interrupted" else None)
        summary = run_summary(self, status, record, train_wall, peaks, validation)
        summary["signal"] = stop_request.signum
        if rt.is_main:
            write_json(self.logdir / "summary.json", summary)
        return summary

    def _train(self, total_steps: int, record: RunLog, stop_request: StopRequest) -> str:
        """Epochs up to the end of the run; returns its status: ``"completed"``,
        ``"max_steps"`` or ``"interrupted"``."""
        a = self.args
        loader = self.data.loader(self.rt.device)
        try:
            while self.epoch < a.epochs and self.step < total_steps:
                if self._train_epoch(loader, total_steps, record, stop_request):
                    return "interrupted"
                if self.batch_in_epoch < self.data.sampler.batches_per_epoch:
                    break  # --max-steps reached mid-epoch
                self._end_epoch(total_steps, record.tb)
        except BaseException:
            stop_workers(loader)  # else the process may wait for them at exit, forever
            raise
        return "completed" if self.epoch >= a.epochs else "max_steps"

    def _train_epoch(self, loader: DataLoader, total_steps: int, record: RunLog,
                     stop_request: StopRequest) -> bool:
        """The rest of the current epoch, or up to ``total_steps``; returns whether the
        processes agreed to stop."""
        lr = learning_rate(self.args.lr, self.epoch, self.milestones, self.lr_factor)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.data.sampler.set_epoch(self.epoch, self.batch_in_epoch)
        t_data = time.perf_counter()
        for batch in loader:
            if stop_request.signum is not None and not self.rt.distributed:
                return True  # the signal came between steps: stop at once
            stop_request.step_in_progress = self.step + 1
            t_step = time.perf_counter()
            result = self.train_step(batch, stop_request.requested)
            self.step += 1
            stop_request.steps_done = self.step
            stop_request.step_in_progress = None
            self.batch_in_epoch += 1
            self._after_step(batch, result, lr, t_data, t_step, record)
            # Agreed by all processes (see train_step), so all stop at one step.
            stopped = result["stop"]
            del result
            self._checkpoint_if_due()
            if self.step >= total_steps or stopped:
                return stopped
            t_data = time.perf_counter()
        return False

    def _after_step(self, batch: dict, result: dict, lr: float, t_data: float, t_step: float,
                    record: RunLog) -> None:
        """One step's bookkeeping: records, bad-sample and non-finite limits, progress, logs."""
        a = self.args
        now = time.perf_counter()
        samples_per_s = a.batch_size / (now - t_data)
        record.add_step(self.step, self.epoch, result, lr, now - t_data, t_step - t_data,
                        samples_per_s)
        record.check()
        self.limits.check(self.step, batch, result, self.scaler)
        if not self.rt.is_main:
            return
        record.show(result, lr, samples_per_s)
        if self.step % a.log_every == 0 or self.step == record.start_step + 1:
            log_scalars(record.tb, self.step, self.epoch, result, lr, samples_per_s)
        if record.tb is not None and self.step % a.image_every == 0:
            log_images(record.tb, self.step, result, self.maxdisp)

    def _end_epoch(self, total_steps: int, tb) -> None:
        """The epoch's checkpoint, then validation every ``--val-every`` epochs (the last
        one is validated by :meth:`run`)."""
        a = self.args
        self.epoch += 1
        self.batch_in_epoch = 0
        self._checkpoint(epoch_end=True)
        if self.epoch % a.val_every == 0 and self.epoch < a.epochs and self.step < total_steps:
            self.validation(self.step, self.epoch, tb)
