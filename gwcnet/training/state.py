"""The state of a run on disk and its resume: the training checkpoints in LOGDIR
(:class:`Checkpoints`), what they hold besides the model (:func:`training_state`: optimizer,
grad scaler, position, counters, RNG states, options), how a resumed run takes it back
(:func:`find_resume_checkpoint`, :func:`check_resume`, :func:`restore_training_state`), and
the clean-up of temporaries left by a process killed while writing one."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import random
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from ..files import remove_stale_temporaries, temporary_path, writing
from ..model.checkpoint import Checkpoint, CheckpointError, read_checkpoint, save_model

__all__ = ["LATEST", "TrainingError", "Checkpoints", "find_resume_checkpoint", "check_resume",
           "args_record", "training_state", "restore_training_state", "remove_temporaries",
           "rng_state", "set_rng_state"]

log = logging.getLogger(__name__)

LATEST = "checkpoint_latest.ckpt"
# Settings that fix which samples a step sees: a resumed run must not change them.
_RESUME_FIXED = ("dataset", "batch_size", "seed", "crop", "synthetic_size", "maxdisp",
                 "color_jitter", "asymmetric", "eraser", "scale")
# Settings a resumed run may change, with a warning that it is no longer the same run.
_RESUME_WARN = ("datapath", "trainlist", "lr", "lrepochs", "epochs", "amp", "accum_steps",
                "impl", "sync_bn", "no_fast", "activation_checkpointing")


class TrainingError(RuntimeError):
    """A run that cannot go on: too many non-finite steps or bad samples, bad resume state."""


# ------------------------------------------------------------------------------- writing

class Checkpoints:
    """The checkpoints of the run in ``logdir``: :data:`LATEST` (every ``--save-every`` steps
    and at the end of each epoch) and the authors' ``checkpoint_<epoch>.ckpt`` per epoch.
    Rank 0 writes them, atomically; every rank keeps ``last_saved_step``, the step of the
    last one written (``step`` at first: the one the run starts from)."""

    def __init__(self, logdir: Path, is_main: bool, step: int):
        self.logdir, self.is_main = logdir, is_main
        self.latest = logdir / LATEST
        self.last_saved_step = step

    def save(self, path: Path, net: nn.Module, step: int, extra: dict) -> None:
        """Write ``net`` and the training state ``extra`` of ``step`` to ``path``; a
        TrainingError where a tensor is non-finite (nothing is written then)."""
        try:
            save_model(net, path, step=step, extra=extra)
        except CheckpointError as exc:
            raise TrainingError(f"step {step}: {exc}; the last good state is in "
                                f"{self.latest} (step {self.last_saved_step})") from None

    def write(self, net: nn.Module, step: int, state: Callable[[], dict],
              epoch_done: int | None = None) -> None:
        """The checkpoint of ``step``: :data:`LATEST` and, at the end of epoch ``epoch_done``,
        that epoch's file.  ``state()`` gives the training state (asked on rank 0 only)."""
        if not self.is_main:
            self.last_saved_step = step
            return
        if epoch_done is None:
            self.save(self.latest, net, step, state())
            self.last_saved_step = step
            return
        # The authors' per-epoch files, numbered by the epoch just finished; the latest is a
        # hard link to it (atomic rename of a link: no second write), or a copy where the file
        # system has no hard links.
        epoch_file = self.logdir / f"checkpoint_{epoch_done:06d}.ckpt"
        self.save(epoch_file, net, step, state())
        tmp = temporary_path(self.latest)
        try:
            os.link(epoch_file, tmp)
        except OSError:
            self.save(self.latest, net, step, state())
        else:
            try:
                with writing(self.latest):
                    os.replace(tmp, self.latest)
            finally:
                # Left only where the rename failed; a read-only folder refuses even to
                # unlink what is not there.
                with contextlib.suppress(OSError):
                    tmp.unlink(missing_ok=True)
        self.last_saved_step = step

    def kept(self, failed: Path | None = None) -> str:
        """What a run that fails now leaves of its state, for its last message (``failed``:
        the file that could not be written, if it was the latest checkpoint it goes unnamed)."""
        if not self.latest.is_file():
            return "no checkpoint had been written"
        where = "" if failed == self.latest else f"{self.latest}, "
        return f"the last good checkpoint, {where}step {self.last_saved_step}, is intact"


def remove_temporaries(logdir: Path) -> None:
    """Remove the temporary files of processes killed while writing a checkpoint in
    ``logdir`` (rank 0, when a run starts there)."""
    for path in remove_stale_temporaries(logdir):
        log.warning("removed %s, left by a process killed while writing it", path)


def args_record(args: argparse.Namespace) -> dict:
    """The options as plain values (tuples as lists, as a checkpoint stores them)."""
    rec = {}
    for key, value in vars(args).items():
        if key == "func":
            continue
        rec[key] = list(value) if isinstance(value, tuple) else value
    return rec


def training_state(args: argparse.Namespace, world_size: int, optimizer: torch.optim.Optimizer,
                   scaler: torch.amp.GradScaler, counters: dict, *, epoch: int,
                   batch_in_epoch: int, step: int) -> dict:
    """The ``extra`` of a training checkpoint (the model is stored beside it): what
    :func:`restore_training_state` needs to go on exactly where the run is now."""
    return {
        "kind": "gwcnet-train",
        "epoch": epoch, "batch_in_epoch": batch_in_epoch, "step": step,
        "optimizer": optimizer.state_dict(),
        "scaler": scaler.state_dict() if scaler.is_enabled() else None,
        "counters": dict(counters),
        "rng": rng_state(),
        "args": args_record(args),
        "world_size": world_size,
    }


# -------------------------------------------------------------------------------- resume

def find_resume_checkpoint(logdir: Path, resume: bool) -> Checkpoint | None:
    """The training checkpoint to resume (``--resume``), None for a new run; refuses a new
    run in a folder that holds one, and a checkpoint that is not of ``gwcnet train``."""
    path = logdir / LATEST
    if not resume:
        if path.is_file():
            raise TrainingError(f"{logdir} already holds a run ({path}); pass --resume "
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


def check_resume(ckpt: Checkpoint, args: argparse.Namespace) -> None:
    """Refuse to resume with options that change which samples the steps see; warn about
    the other options of the run that changed."""
    old, new = ckpt.extra["args"], args_record(args)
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


def restore_training_state(extra: dict, optimizer: torch.optim.Optimizer,
                           scaler: torch.amp.GradScaler, counters: dict) -> tuple[int, int, int]:
    """Load what :func:`training_state` stored into the optimizer, the grad scaler,
    ``counters`` and the RNGs; returns ``(epoch, batch_in_epoch, step)``."""
    optimizer.load_state_dict(extra["optimizer"])
    if extra.get("scaler") and scaler.is_enabled():
        scaler.load_state_dict(extra["scaler"])
    counters.update(extra["counters"])
    set_rng_state(extra["rng"])
    return extra["epoch"], extra["batch_in_epoch"], extra["step"]


# ----------------------------------------------------------------------------- RNG state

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
