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
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import logging
import math
import os
import random
import signal
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm import tqdm

from .checkpoint import Checkpoint, CheckpointError, model_from_checkpoint, read_checkpoint, \
    save_model
from .datasets import DEFAULT_PROTOCOL, SyntheticDataset, collate, open_dataset, worker_init
from .distributed import Runtime, all_gather_floats, all_reduce, barrier
from .evaluate import DEFAULT_SPLIT, default_workers, evaluate_dataset, synthetic_config
from .metrics import MetricAverager
from .model import LOSS_WEIGHTS, build_model, disparity_loss, resolve_variant
from .sampler import ResumableSampler
from .train_utils import (StopRequest, learning_rate, open_tensorboard, parse_lrepochs,
                          rng_state, set_rng_state)
from .transforms import denormalize, parse_size, eval_transform, train_transform
from .utils import Interrupted, autocast, json_safe, remove_stale_temporaries, temporary_path, \
    write_json

__all__ = ["TrainingError", "Trainer", "LATEST", "STEP_FIELDS"]

log = logging.getLogger(__name__)

LATEST = "checkpoint_latest.ckpt"
STEP_FIELDS = ("step", "epoch", "loss", "loss0", "loss1", "loss2", "loss3", "lr", "grad_norm",
               "step_time_s", "data_time_s", "samples_per_s", "skipped")
# Settings that fix which samples a step sees: a resumed run must not change them.
_RESUME_FIXED = ("dataset", "batch_size", "seed", "crop", "synthetic_size", "maxdisp",
                 "color_jitter", "asymmetric", "eraser", "scale")
# Settings a resumed run may change, with a warning that it is no longer the same run.
_RESUME_WARN = ("datapath", "trainlist", "lr", "lrepochs", "epochs", "amp", "accum_steps",
                "impl", "sync_bn", "no_fast", "activation_checkpointing")


class TrainingError(RuntimeError):
    """A run that cannot go on: too many non-finite steps or bad samples, bad resume state."""


class Trainer:
    """One training run; see the module docstring.  ``run()`` returns the summary dict."""

    def __init__(self, args: argparse.Namespace, rt: Runtime):
        self.args, self.rt = args, rt
        self.logdir = Path(args.logdir)
        self.milestones, self.lr_factor = parse_lrepochs(args.lrepochs)
        for name in ("epochs", "batch_size", "save_every", "log_every", "image_every",
                     "val_every", "accum_steps"):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, "
                                 f"got {getattr(args, name)}")
        if args.batch_size % (rt.world_size * args.accum_steps):
            raise ValueError(f"--batch-size {args.batch_size} must be divisible by the "
                             f"{rt.world_size} processes x --accum-steps {args.accum_steps}")
        if args.sync_bn and rt.device.type != "cuda":
            raise ValueError("--sync-bn needs CUDA devices (SyncBatchNorm has no CPU kernel)")
        self.local_batch = args.batch_size // rt.world_size
        self.crop = parse_size(args.crop, "--crop")
        if args.maxdisp is not None and args.maxdisp > self.crop[1]:
            raise ValueError(f"--maxdisp {args.maxdisp} is wider than the training crop "
                             f"{args.crop} ({self.crop[1]} px): it must not exceed the crop "
                             f"width")
        self.epoch = 0  # current epoch
        self.batch_in_epoch = 0  # batches of it already done
        self.step = 0  # steps done in total
        self.counters = {"bad_samples": 0, "nonfinite_total": 0, "nonfinite_streak": 0,
                         "amp_overflow": 0}
        ckpt = self._find_resume_checkpoint()
        self._build_model(ckpt)
        self._build_data()
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=args.lr, betas=(0.9, 0.999))
        self.scaler = torch.amp.GradScaler(rt.device.type, enabled=args.amp == "fp16")
        if ckpt is not None:
            self._restore(ckpt)
        self.total_steps = self._total_steps()
        self.last_saved_step = self.step
        if rt.is_main:
            for path in remove_stale_temporaries(self.logdir):
                log.warning("removed %s, left by a process killed while writing it", path)
        self._truncate_logs()
        self.bn_buffers = [b for b in self.net.buffers()]
        self.bn_snapshot = [b.detach().clone() for b in self.bn_buffers]

    # ------------------------------------------------------------------------ construction

    def _total_steps(self) -> int:
        """The step the run ends at; refuses limits below the step already reached."""
        a = self.args
        total = a.epochs * self.sampler.batches_per_epoch
        limit = f"--epochs {a.epochs} ({total} steps)"
        if a.max_steps is not None and a.max_steps < total:
            total, limit = a.max_steps, f"--max-steps {a.max_steps}"
        if self.step > total:
            raise ValueError(f"--resume: {limit} is below step {self.step}, where the run in "
                             f"{self.logdir} already is; pass a larger value")
        return total

    @property
    def finished(self) -> bool:
        """Whether the run is already at its last step (a resumed finished run)."""
        return self.step >= self.total_steps

    def _find_resume_checkpoint(self) -> Checkpoint | None:
        path = self.logdir / LATEST
        if not self.args.resume:
            if path.is_file():
                raise TrainingError(f"{self.logdir} already holds a run ({path}); pass --resume "
                                    f"to continue it, or choose another --logdir")
            return None
        if not path.is_file():
            log.info("--resume: no %s yet, starting a new run", path)
            return None
        log.info("resuming from %s", path)
        ckpt = read_checkpoint(path, map_location="cpu")
        if ckpt.extra.get("kind") != "gwcnet-train":
            raise TrainingError(f"{path} is not a training checkpoint of `gwcnet train` (it has "
                                f"no optimizer and data position); use --loadckpt to start "
                                f"from its weights")
        return ckpt

    def _model_config(self, ckpt: Checkpoint | None) -> tuple[str, int, dict]:
        """(name, maxdisp, variant) from the checkpoint, checked against explicit flags."""
        a = self.args
        if ckpt is None:
            name = a.model or "gwcnet-gc"
            variant = resolve_variant(name, a.base_channels or 32, a.num_groups,
                                      a.concat_channels)
            return name, 192 if a.maxdisp is None else a.maxdisp, variant
        wanted = {"model": (a.model, ckpt.name),
                  "base-channels": (a.base_channels, ckpt.variant.get("base_channels")),
                  "num-groups": (a.num_groups, ckpt.variant.get("num_groups")),
                  "concat-channels": (a.concat_channels, ckpt.variant.get("concat_channels"))}
        for flag, (given, stored) in wanted.items():
            if given is not None and stored is not None and given != stored:
                raise ValueError(f"--{flag} {given} but checkpoint {ckpt.path} holds {stored}")
        return ckpt.name, ckpt.maxdisp if a.maxdisp is None else a.maxdisp, ckpt.variant

    def _build_model(self, ckpt: Checkpoint | None) -> None:
        a, rt = self.args, self.rt
        # The same initial weights in every process and every run with this seed.
        random.seed(a.seed)
        np.random.seed(a.seed)
        torch.manual_seed(a.seed)
        source = ckpt
        if source is None and a.loadckpt:
            source = read_checkpoint(a.loadckpt, map_location="cpu")
            log.info("initial weights from %s", a.loadckpt)
        name, maxdisp, variant = self._model_config(source)
        if source is None:
            model = build_model(name, maxdisp, a.impl, **variant)
        else:
            # The same checks as loading for inference: a file that does not fit is named.
            model = model_from_checkpoint(source, a.impl, maxdisp)
        self.maxdisp = model.maxdisp
        model.fast = not a.no_fast
        model.activation_checkpointing = a.activation_checkpointing
        model.to(rt.device)
        if a.sync_bn:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.net = model
        if rt.distributed:
            model = DistributedDataParallel(
                model, device_ids=[rt.device.index] if rt.device.type == "cuda" else None)
        self.model = model

    def _build_data(self) -> None:
        a, rt = self.args, self.rt
        transform = train_transform(self.crop, a.color_jitter, a.asymmetric, a.eraser, a.scale)
        common = dict(root=a.datapath, pass_=a.pass_, gt=a.gt, resolution=a.resolution,
                      seed=a.seed)
        self.train_set = open_dataset(
            a.dataset, list_file=a.trainlist, split="train", transform=transform,
            on_error="replace", synthetic_length=a.synthetic_size,
            synthetic_config=synthetic_config(*self.crop, self.maxdisp), **common)
        if not self.train_set.has_gt:
            raise ValueError(f"the {a.dataset} training samples have no ground truth")
        self.sampler = ResumableSampler(len(self.train_set), self.local_batch,
                                              rt.world_size, rt.rank, shuffle=True, seed=a.seed)
        self.workers = default_workers(a.workers, rt.device, rt.local_world_size)
        self.val_set = None
        if a.no_val or not rt.is_main:
            return
        if a.dataset == "synthetic":
            h, w = parse_size(a.val_size, "--val-size") if a.val_size else self.crop
            self.val_set = SyntheticDataset(
                a.val_samples or 32, synthetic_config(h, w, self.maxdisp),
                eval_transform("pad16"), a.seed, split="val")
            return
        protocol = DEFAULT_PROTOCOL[a.dataset]
        try:
            self.val_set = open_dataset(
                a.dataset, list_file=a.testlist, split=DEFAULT_SPLIT[a.dataset],
                transform=eval_transform(protocol), on_error="skip", **common)
        except (FileNotFoundError, ValueError) as exc:
            log.warning("no validation set (%s); pass --testlist to validate", exc)

    def _restore(self, ckpt: Checkpoint) -> None:
        extra = ckpt.extra
        old, new = extra["args"], self._args_record()
        for key in _RESUME_FIXED:
            if key in old and old[key] != new[key]:
                raise TrainingError(
                    f"--resume: --{key.replace('_', '-')} was {old[key]!r} in the run being "
                    f"resumed ({ckpt.path}) and is {new[key]!r} now; it fixes which samples "
                    f"each step sees, so it must not change")
        for key in _RESUME_WARN:
            if key in old and old[key] != new[key]:
                log.warning("--resume: --%s changed from %r to %r", key.replace("_", "-"),
                            old[key], new[key])
        self.optimizer.load_state_dict(extra["optimizer"])
        if extra.get("scaler") and self.scaler.is_enabled():
            self.scaler.load_state_dict(extra["scaler"])
        self.epoch, self.batch_in_epoch = extra["epoch"], extra["batch_in_epoch"]
        self.step = extra["step"]
        self.counters.update(extra["counters"])
        set_rng_state(extra["rng"])
        log.info("resumed at step %d (epoch %d, batch %d)", self.step, self.epoch,
                 self.batch_in_epoch)

    # ------------------------------------------------------------------------- checkpoints

    def _args_record(self) -> dict:
        """The options as plain values (tuples as lists, as a checkpoint stores them)."""
        rec = {}
        for key, value in vars(self.args).items():
            if key == "func":
                continue
            rec[key] = list(value) if isinstance(value, tuple) else value
        return rec

    def save(self, path: Path) -> None:
        """Write the full training state to ``path`` (rank 0 only; atomic)."""
        extra = {
            "kind": "gwcnet-train",
            "epoch": self.epoch, "batch_in_epoch": self.batch_in_epoch, "step": self.step,
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "counters": dict(self.counters),
            "rng": rng_state(),
            "args": self._args_record(),
            "world_size": self.rt.world_size,
        }
        try:
            save_model(self.net, path, step=self.step, extra=extra)
        except CheckpointError as exc:
            raise TrainingError(f"step {self.step}: {exc}; the last good state is in "
                                f"{self.logdir / LATEST} (step {self.last_saved_step})") from None

    def _checkpoint(self, epoch_end: bool) -> None:
        if not self.rt.is_main:
            self.last_saved_step = self.step
            return
        latest = self.logdir / LATEST
        if not epoch_end:
            self.save(latest)
            self.last_saved_step = self.step
            return
        # The authors' per-epoch files, numbered by the epoch just finished; the latest is a
        # hard link to it (atomic rename of a link: no second write), or a copy where the file
        # system has no hard links.
        epoch_file = self.logdir / f"checkpoint_{self.epoch - 1:06d}.ckpt"
        self.save(epoch_file)
        tmp = temporary_path(latest)
        try:
            os.link(epoch_file, tmp)
        except OSError:
            self.save(latest)
        else:
            os.replace(tmp, latest)
        self.last_saved_step = self.step

    # -------------------------------------------------------------------------- step log

    @property
    def step_log_path(self) -> Path:
        return self.logdir / "steps.csv"

    def _truncate_logs(self) -> None:
        """Drop the step and validation records after the current step: work of an
        interrupted run that its checkpoint does not hold (a resumed run redoes it; a new run
        starts from step 0)."""
        if not self.rt.is_main:
            return
        path = self.step_log_path
        if path.is_file():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= self.step]
            with open(path, "w", newline="") as f:
                writer = csv.DictWriter(f, STEP_FIELDS)
                writer.writeheader()
                writer.writerows(rows)
        path = self.logdir / "validation.jsonl"
        if path.is_file():
            kept = [line for line in path.read_text().splitlines()
                    if line.strip() and json.loads(line)["step"] <= self.step]
            path.write_text("".join(line + "\n" for line in kept))

    # ------------------------------------------------------------------------------ steps

    def _loader(self) -> DataLoader:
        # The sampler runs in this process and samples carry their epoch in their keys, so
        # workers can live across epochs (and across a mid-epoch start).
        return DataLoader(self.train_set, batch_size=self.local_batch, sampler=self.sampler,
                          num_workers=self.workers, collate_fn=collate,
                          pin_memory=self.rt.device.type == "cuda",
                          persistent_workers=self.workers > 0, worker_init_fn=worker_init)

    def train_step(self, batch: dict, stop_requested) -> dict:
        """One optimizer step on this process's part of a global batch.

        ``stop_requested()`` says whether this process received a stop signal; it is asked
        before the forward and after the backward, and the answers of all processes are
        combined in the step's two collectives, so that every process stops after the same
        step.

        Returns ``{"losses": [total, out0..out3] over the global batch, "grad_norm",
        "skipped": bool, "stop": bool (some process asked to stop), "bad": global count of
        replaced samples, "preds": last micro-batch's final output}``.
        """
        rt, a = self.rt, self.args
        dev = rt.device
        left = batch["left"].to(dev, non_blocking=True)
        right = batch["right"].to(dev, non_blocking=True)
        gt = batch["disp"].to(dev, non_blocking=True)
        valid = (gt > 0) & (gt < self.maxdisp)  # the loss mask of disparity_loss
        # One collective before the forward: the global valid-pixel count (to normalise the
        # loss as one process would), stop requests and bad samples (to stop all together).
        # Kept on the device: reading them here would stall the GPU before the forward.
        head = torch.tensor([0.0, float(stop_requested()), float(len(batch["bad"]))],
                            dtype=torch.float64, device=dev)
        head[0] = valid.sum()
        all_reduce(head, rt)
        scale = rt.world_size / head[0].clamp(min=1.0)
        torch._foreach_copy_(self.bn_snapshot, self.bn_buffers)
        sums = torch.zeros(len(LOSS_WEIGHTS), dtype=torch.float64, device=dev)
        weights = torch.tensor(LOSS_WEIGHTS, dtype=torch.float64, device=dev)
        chunks = list(zip(left.chunk(a.accum_steps), right.chunk(a.accum_steps),
                          gt.chunk(a.accum_steps), valid.chunk(a.accum_steps)))
        preds = None
        for k, (l_k, r_k, gt_k, valid_k) in enumerate(chunks):
            last = k == len(chunks) - 1
            # Gradients are all-reduced once, on the last micro-batch.
            sync = contextlib.nullcontext() if last or not rt.distributed else self.model.no_sync()
            with sync:
                with autocast(a.amp, dev):
                    preds = self.model(l_k, r_k)
                n_k = valid_k.sum().clamp(min=1)
                # disparity_loss of one output with weight 1 is its masked mean; times the
                # count it is the sum, which the global count then normalises.
                per_output = torch.stack([disparity_loss([p.float()], gt_k, self.maxdisp, (1.0,))
                                          for p in preds]) * n_k
                loss = (per_output.double() * weights).sum() * scale
                self.scaler.scale(loss).backward()
            sums += per_output.detach().double()
        # A signal that came during this step's forward/backward stops the run after it.
        tail = torch.cat([sums, (~torch.isfinite(sums).all()).double().view(1),
                          torch.tensor([float(stop_requested())], dtype=torch.float64,
                                       device=dev)])
        all_reduce(tail, rt)
        if self.scaler.is_enabled():
            self.scaler.unscale_(self.optimizer)
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros((), device=dev)
        # The one host synchronisation of the step.
        count, stop, bad, *values, late_stop, grad_norm = torch.cat(
            [head, tail, norm.double().view(1)]).tolist()
        stop += late_stop
        losses = [v / max(count, 1.0) for v in values[:-1]]
        total = sum(w * v for w, v in zip(LOSS_WEIGHTS, losses))
        finite_loss = values[-1] == 0 and math.isfinite(total)
        ok = finite_loss and math.isfinite(grad_norm)
        if self.scaler.is_enabled():
            if ok:
                self.scaler.step(self.optimizer)  # skips by itself on inf gradients
            self.scaler.update()
        elif ok:
            self.optimizer.step()
        if not ok:
            # Not applied: also undo the BatchNorm statistics this forward changed.
            torch._foreach_copy_(self.bn_buffers, self.bn_snapshot)
        self.optimizer.zero_grad(set_to_none=True)
        return {"losses": [total] + losses, "grad_norm": grad_norm, "skipped": not ok,
                "overflow": finite_loss and not ok and self.scaler.is_enabled(),
                "stop": stop > 0, "bad": int(bad), "preds": preds, "gt": gt_k, "valid": valid_k,
                "left": l_k}

    def _handle_bad(self, batch: dict, result: dict) -> None:
        for msg in batch["bad"]:
            log.warning("bad sample replaced: %s", msg)
        self.counters["bad_samples"] += result["bad"]
        if self.counters["bad_samples"] > self.args.max_bad_samples:
            raise TrainingError(f"{self.counters['bad_samples']} unreadable samples so far, more "
                                f"than --max-bad-samples {self.args.max_bad_samples}; check the "
                                f"data (the log names each file)")

    def _handle_nonfinite(self, result: dict) -> None:
        if not result["skipped"]:
            self.counters["nonfinite_streak"] = 0
            return
        self.counters["nonfinite_total"] += 1
        self.counters["nonfinite_streak"] += 1
        if result["overflow"]:
            # fp16 gradient overflow is the grad scaler's normal way of finding its scale.
            self.counters["amp_overflow"] += 1
            log.info("step %d skipped: fp16 gradient overflow, loss scale now %g", self.step,
                     self.scaler.get_scale())
        else:
            log.warning("step %d skipped: non-finite loss %s / gradient norm %s (%d in a row)",
                        self.step, result["losses"][0], result["grad_norm"],
                        self.counters["nonfinite_streak"])
        if self.counters["nonfinite_streak"] > self.args.max_nonfinite:
            raise TrainingError(
                f"{self.counters['nonfinite_streak']} consecutive steps had a non-finite loss "
                f"or gradient (more than --max-nonfinite {self.args.max_nonfinite}); the run "
                f"diverged. Lower --lr, use --amp bf16 instead of fp16, or check the data. The "
                f"last good state is in {self.logdir / LATEST}")

    # ------------------------------------------------------------------------ observation

    def _log_scalars(self, tb, result: dict, lr: float, samples_per_s: float) -> None:
        losses = result["losses"]
        log.info("epoch %d step %d loss %.4f lr %.3g %.1f samples/s", self.epoch, self.step,
                 losses[0], lr, samples_per_s)
        if tb is None:
            return
        tb.add_scalar("train/loss", losses[0], self.step)
        for i, v in enumerate(losses[1:]):
            tb.add_scalar(f"train/loss{i}", v, self.step)
        tb.add_scalar("train/lr", lr, self.step)
        tb.add_scalar("train/samples_per_s", samples_per_s, self.step)
        tb.add_scalar("train/grad_norm", result["grad_norm"], self.step)
        avg = MetricAverager()
        pred = result["preds"][-1].detach().float()
        avg.update(pred, result["gt"], result["valid"])
        for key, value in avg.summary().items():
            if key not in ("images", "skipped") and math.isfinite(value):
                tb.add_scalar(f"train/{key}", value, self.step)

    def _log_images(self, tb, result: dict) -> None:
        from .visualize import colorize_disparity, error_image

        pred = result["preds"][-1][0].detach().float().cpu().numpy()
        gt = result["gt"][0].cpu().numpy()
        valid = result["valid"][0].cpu().numpy()
        vmax = float(gt[valid].max()) if valid.any() else float(self.maxdisp)
        tb.add_image("train/left", denormalize(result["left"][0].float().cpu()), self.step)
        tb.add_image("train/disp_est", colorize_disparity(pred, vmin=0, vmax=vmax), self.step,
                     dataformats="HWC")
        tb.add_image("train/disp_gt", colorize_disparity(gt, valid, 0, vmax), self.step,
                     dataformats="HWC")
        tb.add_image("train/error", error_image(pred, gt, valid, legend=False), self.step,
                     dataformats="HWC")

    def validate(self, tb) -> dict | None:
        """Validation on rank 0 (the others wait at a barrier)."""
        result = None
        if self.rt.is_main and self.val_set is not None:
            a = self.args
            limit = a.val_samples if a.dataset != "synthetic" else None
            report = evaluate_dataset(self.net, self.val_set, device=self.rt.device, amp=a.amp,
                                      batch_size=a.val_batch_size, workers=self.workers,
                                      maxdisp=self.maxdisp, max_images=limit)
            m = report["metrics"]
            log.info("validation after step %d: %d images, EPE %.4f, D1 %.4f, >1px %.4f, "
                     ">2px %.4f, >3px %.4f", self.step, report["evaluated"], m["epe"], m["d1"],
                     m["thres1"], m["thres2"], m["thres3"])
            result = {"step": self.step, "epoch": self.epoch, "images": report["evaluated"],
                      **m, "time_per_image_s": report["timing"]["mean_after_first_s"]}
            with open(self.logdir / "validation.jsonl", "a") as f:
                f.write(json.dumps(json_safe(result)) + "\n")
            if tb is not None:
                for key, value in m.items():
                    tb.add_scalar(f"val/{key}", value, self.step)
        barrier(self.rt)
        return result

    # --------------------------------------------------------------------------------- run

    def run(self) -> dict:
        """Train to ``--epochs`` / ``--max-steps`` or a stop request; validate at the end;
        write (rank 0) and return the summary."""
        a, rt = self.args, self.rt
        total_steps = self.total_steps
        if rt.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(rt.device)
        self.last_saved_step = self.step
        with _RunLog(self, total_steps) as record, StopRequest(rt.distributed) as stop_request:
            log.info("training %s (%s, maxdisp %d, impl %s, amp %s) on %s x %d, global batch "
                     "%d, %d steps/epoch, %d workers/process", self.net.name, self.net.variant,
                     self.maxdisp, a.impl, a.amp, rt.device, rt.world_size, a.batch_size,
                     self.sampler.batches_per_epoch, self.workers)
            wall0 = time.perf_counter()
            stop_request.steps_done = self.step
            try:
                status = self._train(total_steps, record, stop_request)
                if self.last_saved_step != self.step:
                    self._checkpoint(epoch_end=False)
            except KeyboardInterrupt:
                # The second SIGINT: whatever was under way (a step, a checkpoint write) is
                # dropped; the checkpoint on disk is the last complete one.
                latest = self.logdir / LATEST
                kept = (f"the last checkpoint is {latest} (step {self.last_saved_step})"
                        if latest.is_file() else "no checkpoint was written")
                raise Interrupted(signal.SIGINT, f"second SIGINT: stopped at once with "
                                  f"{self.step} step(s) done; {kept}") from None
            if status == "interrupted":
                log.warning("stopped by %s after step %d; checkpoint %s (step %d)",
                            signal.Signals(stop_request.signum or signal.SIGTERM).name,
                            self.step, self.logdir / LATEST, self.step)
            train_wall = time.perf_counter() - wall0
            peaks = self._peak_memory()
            validation = self.validate(record.tb) if status != "interrupted" else None
        summary = self._summary(status, record, train_wall, peaks, validation)
        summary["signal"] = stop_request.signum
        if rt.is_main:
            write_json(self.logdir / "summary.json", summary)
        return summary

    def _train(self, total_steps: int, record: "_RunLog", stop_request: StopRequest) -> str:
        """Epochs up to the end of the run; returns its status: ``"completed"``,
        ``"max_steps"`` or ``"interrupted"``."""
        a = self.args
        loader = self._loader()
        while self.epoch < a.epochs and self.step < total_steps:
            if self._train_epoch(loader, total_steps, record, stop_request):
                return "interrupted"
            if self.batch_in_epoch < self.sampler.batches_per_epoch:
                break  # --max-steps reached mid-epoch
            self._end_epoch(total_steps, record.tb)
        return "completed" if self.epoch >= a.epochs else "max_steps"

    def _train_epoch(self, loader: DataLoader, total_steps: int, record: "_RunLog",
                     stop_request: StopRequest) -> bool:
        """The rest of the current epoch, or up to ``total_steps``; returns whether the
        processes agreed to stop."""
        a = self.args
        lr = learning_rate(a.lr, self.epoch, self.milestones, self.lr_factor)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.sampler.set_epoch(self.epoch, self.batch_in_epoch)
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
                    record: "_RunLog") -> None:
        """One step's bookkeeping: records, bad-sample and non-finite limits, progress, logs."""
        a = self.args
        now = time.perf_counter()
        samples_per_s = a.batch_size / (now - t_data)
        record.add_step(self, result, lr, now - t_data, t_step - t_data, samples_per_s)
        self._handle_bad(batch, result)
        self._handle_nonfinite(result)
        if not self.rt.is_main:
            return
        record.bar.update(1)
        record.bar.set_postfix(loss=f"{result['losses'][0]:.3f}", lr=f"{lr:.2g}",
                               sps=f"{samples_per_s:.1f}", refresh=False)
        if self.step % a.log_every == 0 or self.step == record.start_step + 1:
            self._log_scalars(record.tb, result, lr, samples_per_s)
        if record.tb is not None and self.step % a.image_every == 0:
            self._log_images(record.tb, result)

    def _checkpoint_if_due(self) -> None:
        """Every ``--save-every`` steps (the end of an epoch writes its own checkpoint)."""
        if (self.step % self.args.save_every == 0
                and self.batch_in_epoch < self.sampler.batches_per_epoch):
            self._checkpoint(epoch_end=False)

    def _end_epoch(self, total_steps: int, tb) -> None:
        """The epoch's checkpoint, then validation every ``--val-every`` epochs (the last
        one is validated by :meth:`run`)."""
        a = self.args
        self.epoch += 1
        self.batch_in_epoch = 0
        self._checkpoint(epoch_end=True)
        if self.epoch % a.val_every == 0 and self.epoch < a.epochs and self.step < total_steps:
            self.validate(tb)

    def _peak_memory(self) -> tuple[list[float], list[float], list[float]]:
        """Peak allocated and reserved CUDA memory (0 on the CPU) and peak resident memory
        (RSS; NaN where the platform does not tell) of every process."""
        dev = self.rt.device
        cuda = dev.type == "cuda"
        peak = torch.cuda.max_memory_allocated(dev) if cuda else 0
        peak_reserved = torch.cuda.max_memory_reserved(dev) if cuda else 0
        return (all_gather_floats(float(peak), self.rt),
                all_gather_floats(float(peak_reserved), self.rt),
                all_gather_floats(_peak_rss_bytes(), self.rt))

    def _summary(self, status: str, record: "_RunLog", wall: float,
                 memory: tuple[list[float], list[float], list[float]],
                 validation: dict | None) -> dict:
        a, rt = self.args, self.rt
        step_times, data_times, losses = record.step_times, record.data_times, record.losses
        peaks, peaks_reserved, peaks_rss = memory
        n = len(step_times)
        # The first steps pay for warm-up (allocator, cuDNN autotuning, worker start-up).
        warm = min(10, n // 5)
        steady_t = step_times[warm:]
        steady_d = data_times[warm:]

        def rate(times):
            total = sum(times)  # None (null in JSON) without steps
            return (len(times) / total if total > 0 else None,
                    len(times) * a.batch_size / total if total > 0 else None)

        steps_s, samples_s = rate(steady_t)
        all_steps_s, all_samples_s = rate(step_times)
        device_name = (torch.cuda.get_device_name(rt.device) if rt.device.type == "cuda"
                       else "cpu")
        return {
            "status": status,
            "step": self.step, "epoch": self.epoch, "steps_this_run": n,
            "start_step": record.start_step,
            "model": self.net.name, "variant": dict(self.net.variant), "maxdisp": self.maxdisp,
            "impl": a.impl, "amp": a.amp, "dataset": a.dataset, "crop": list(self.crop),
            "global_batch": a.batch_size, "world_size": rt.world_size,
            "accum_steps": a.accum_steps, "sync_bn": a.sync_bn, "device": device_name,
            "workers_per_process": self.workers, "seed": a.seed,
            "wall_time_s": wall,
            "steps_per_s": steps_s, "samples_per_s": samples_s,
            "steady_state_steps": len(steady_t), "warmup_steps_excluded": warm,
            "steps_per_s_all": all_steps_s, "samples_per_s_all": all_samples_s,
            "data_wait_fraction": sum(steady_d) / sum(steady_t) if sum(steady_t) > 0 else None,
            "peak_memory_allocated_bytes": [int(p) for p in peaks],
            "peak_memory_reserved_bytes": [int(p) for p in peaks_reserved],
            "peak_memory_allocated_gib_max": max(peaks) / 2 ** 30,
            "peak_rss_bytes": [int(p) if math.isfinite(p) else None for p in peaks_rss],
            # What the run reports: CUDA memory allocated on a GPU, resident memory on the CPU.
            "peak_memory_gib": (max(peaks) if rt.device.type == "cuda"
                                else max(peaks_rss)) / 2 ** 30,
            "peak_memory_kind": ("CUDA allocated" if rt.device.type == "cuda"
                                 else "process RSS"),
            "first_losses": losses[:20],
            "final_loss": losses[-1] if losses else None,
            "mean_loss_last_10": statistics.fmean(losses[-10:]) if losses else None,
            "skipped_nonfinite": self.counters["nonfinite_total"],
            "fp16_overflow_skips": self.counters["amp_overflow"],
            "bad_samples": self.counters["bad_samples"],
            "validation": validation,
            "checkpoint": str(self.logdir / LATEST),
            "steps_csv": str(self.step_log_path),
        }


def _peak_rss_bytes() -> float:
    """This process's peak resident set size in bytes (NaN where unknown, e.g. Windows)."""
    try:
        import resource
    except ImportError:
        return math.nan
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(peak if sys.platform == "darwin" else peak * 1024)  # macOS: bytes; Linux: KiB


class _RunLog:
    """What one :meth:`Trainer.run` records: ``steps.csv``, the progress bar and TensorBoard
    (rank 0), and the time and loss of every step (for the summary).  A context manager that
    closes the files."""

    def __init__(self, trainer: Trainer, total_steps: int):
        a, rt = trainer.args, trainer.rt
        self.start_step = trainer.step
        self.step_times: list[float] = []
        self.data_times: list[float] = []
        self.losses: list[float] = []
        self.tb = open_tensorboard(trainer.logdir, rt.is_main and not a.no_tensorboard)
        self._csv_file = self._writer = None
        if rt.is_main:
            new = not trainer.step_log_path.is_file()
            self._csv_file = open(trainer.step_log_path, "a", newline="", buffering=1)
            self._writer = csv.DictWriter(self._csv_file, STEP_FIELDS)
            if new:
                self._writer.writeheader()
        self.bar = tqdm(total=total_steps, initial=min(trainer.step, total_steps), unit="step",
                        disable=not rt.is_main or a.no_progress, dynamic_ncols=True,
                        mininterval=1.0 if sys.stderr.isatty() else 30.0)

    def add_step(self, trainer: Trainer, result: dict, lr: float, step_time: float,
                 data_time: float, samples_per_s: float) -> None:
        """Record the step just done (``trainer.step``)."""
        self.step_times.append(step_time)
        self.data_times.append(data_time)
        self.losses.append(result["losses"][0])
        if self._writer is not None:
            self._writer.writerow(dict(zip(STEP_FIELDS, [
                trainer.step, trainer.epoch, *result["losses"], lr, result["grad_norm"],
                step_time, data_time, samples_per_s, int(result["skipped"])])))

    def __enter__(self) -> "_RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.bar.close()
        if self._csv_file is not None:
            self._csv_file.close()
        if self.tb is not None:
            self.tb.close()
