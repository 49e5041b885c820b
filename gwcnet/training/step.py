"""One optimizer step of a run (:class:`TrainStep`) and the limits on its outcome
(:class:`StepLimits`).

A step covers this process's part of the global batch in ``--accum-steps`` micro-batches; the
loss is normalised by the valid pixel count of the *global* batch, so that loss and gradient
equal one process's on the same global batch.  A step whose loss or gradient is non-finite
is not applied: weights, optimizer state and BatchNorm statistics stay as they were.
"""

from __future__ import annotations

import contextlib
import logging
import math
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from ..device import autocast
from ..model.network import LOSS_WEIGHTS, disparity_loss
from .distributed import Runtime, all_reduce
from .state import TrainingError

__all__ = ["TrainStep", "StepLimits"]

log = logging.getLogger(__name__)


class TrainStep:
    """The optimizer step of ``model`` (``net``, wrapped in DDP in a distributed run).

    ``maxdisp`` bounds the disparities that count in the loss; ``amp`` is the autocast mode
    (``none``, ``bf16``, ``fp16``: then ``scaler`` is enabled).  The buffers of ``net``
    (BatchNorm statistics) are copied before each step, to undo a step that is skipped.
    """

    def __init__(self, net: nn.Module, model: nn.Module, optimizer: torch.optim.Optimizer,
                 scaler: torch.amp.GradScaler, rt: Runtime, *, maxdisp: int, amp: str,
                 accum_steps: int):
        self.model, self.optimizer, self.scaler, self.rt = model, optimizer, scaler, rt
        self.maxdisp, self.amp, self.accum_steps = maxdisp, amp, accum_steps
        self.bn_buffers = [b for b in net.buffers()]
        self.bn_snapshot = [b.detach().clone() for b in self.bn_buffers]

    def __call__(self, batch: dict, stop_requested: Callable[[], bool]) -> dict:
        """One optimizer step on this process's part of a global batch: ``batch["left"]``,
        ``["right"]`` [B, 3, H, W], ``["disp"]`` [B, H, W] (0: no ground truth) and
        ``["bad"]``, the messages of the samples replaced in it.

        ``stop_requested()`` says whether this process received a stop signal; it is asked
        before the forward and after the backward, and the answers of all processes are
        combined in the step's two collectives, so that every process stops after the same
        step.

        Returns ``{"losses": [total, out0..out3] over the global batch, "grad_norm",
        "skipped": bool, "overflow": bool (skipped for an fp16 gradient overflow), "stop":
        bool (some process asked to stop), "bad": global count of replaced samples, "preds":
        the last micro-batch's outputs, each [b, H, W], with its "gt", "valid" [b, H, W] and
        "left" [b, 3, H, W]}``.
        """
        rt, scaler, optimizer = self.rt, self.scaler, self.optimizer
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
        n = self.accum_steps
        chunks = list(zip(left.chunk(n), right.chunk(n), gt.chunk(n), valid.chunk(n)))
        preds = None
        for k, (l_k, r_k, gt_k, valid_k) in enumerate(chunks):
            last = k == len(chunks) - 1
            # Gradients are all-reduced once, on the last micro-batch.
            sync = contextlib.nullcontext() if last or not rt.distributed else self.model.no_sync()
            with sync:
                with autocast(self.amp, dev):
                    preds = self.model(l_k, r_k)
                n_k = valid_k.sum().clamp(min=1)
                # disparity_loss of one output with weight 1 is its masked mean; times the
                # count it is the sum, which the global count then normalises.
                per_output = torch.stack([disparity_loss([p.float()], gt_k, self.maxdisp, (1.0,))
                                          for p in preds]) * n_k
                loss = (per_output.double() * weights).sum() * scale
                scaler.scale(loss).backward()
            sums += per_output.detach().double()
        # A signal that came during this step's forward/backward stops the run after it.
        tail = torch.cat([sums, (~torch.isfinite(sums).all()).double().view(1),
                          torch.tensor([float(stop_requested())], dtype=torch.float64,
                                       device=dev)])
        all_reduce(tail, rt)
        if scaler.is_enabled():
            scaler.unscale_(optimizer)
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
        if scaler.is_enabled():
            if ok:
                scaler.step(optimizer)  # skips by itself on inf gradients
            scaler.update()
        elif ok:
            optimizer.step()
        if not ok:
            # Not applied: also undo the BatchNorm statistics this forward changed.
            torch._foreach_copy_(self.bn_buffers, self.bn_snapshot)
        optimizer.zero_grad(set_to_none=True)
        return {"losses": [total] + losses, "grad_norm": grad_norm, "skipped": not ok,
                "overflow": finite_loss and not ok and scaler.is_enabled(),
                "stop": stop > 0, "bad": int(bad), "preds": preds, "gt": gt_k, "valid": valid_k,
                "left": l_k}


class StepLimits:
    """The counts of replaced samples and skipped steps (``counts``, as a checkpoint stores
    them), and the limits that end a run with a TrainingError: more than ``max_bad_samples``
    replaced samples, more than ``max_nonfinite`` non-finite steps in a row.  ``latest`` is
    the checkpoint the messages name."""

    def __init__(self, max_bad_samples: int, max_nonfinite: int, latest: Path):
        self.max_bad_samples, self.max_nonfinite, self.latest = (max_bad_samples, max_nonfinite,
                                                                 latest)
        self.counts = {"bad_samples": 0, "nonfinite_total": 0, "nonfinite_streak": 0,
                       "amp_overflow": 0}

    def check(self, step: int, batch: dict, result: dict, scaler: torch.amp.GradScaler) -> None:
        """Count step ``step`` (the step's ``batch`` and what :class:`TrainStep` returned)."""
        self._check_bad(batch, result)
        self._check_nonfinite(step, result, scaler)

    def _check_bad(self, batch: dict, result: dict) -> None:
        for msg in batch["bad"]:
            log.warning("bad sample replaced: %s", msg)
        self.counts["bad_samples"] += result["bad"]
        if self.counts["bad_samples"] > self.max_bad_samples:
            raise TrainingError(f"{self.counts['bad_samples']} unreadable samples so far, more "
                                f"than --max-bad-samples {self.max_bad_samples}; check the "
                                f"data (the log names each file)")

    def _check_nonfinite(self, step: int, result: dict, scaler: torch.amp.GradScaler) -> None:
        counts = self.counts
        if not result["skipped"]:
            counts["nonfinite_streak"] = 0
            return
        counts["nonfinite_total"] += 1
        counts["nonfinite_streak"] += 1
        if result["overflow"]:
            # fp16 gradient overflow is the grad scaler's normal way of finding its scale.
            counts["amp_overflow"] += 1
            log.info("step %d skipped: fp16 gradient overflow, loss scale now %g", step,
                     scaler.get_scale())
        else:
            log.warning("step %d skipped: non-finite loss %s / gradient norm %s (%d in a row)",
                        step, result["losses"][0], result["grad_norm"],
                        counts["nonfinite_streak"])
        if counts["nonfinite_streak"] > self.max_nonfinite:
            raise TrainingError(
                f"{counts['nonfinite_streak']} consecutive steps had a non-finite loss "
                f"or gradient (more than --max-nonfinite {self.max_nonfinite}); the run "
                f"diverged. Lower --lr, use --amp bf16 instead of fp16, or check the data. The "
                f"last good state is in {self.latest}")
