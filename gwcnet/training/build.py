"""What a run is built from: its checked options (:func:`check_options`), the network
(:func:`training_model`: new from the seed, or the weights of the checkpoint resumed or of
``--loadckpt``; wrapped for DDP) and its data (:func:`training_data`: the training set, its
resumable sampler and loader, the validation set)."""

from __future__ import annotations

import argparse
import logging
import random
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset

from ..data.datasets import collate, open_dataset, worker_init
from ..data.sampler import ResumableSampler
from ..data.transforms import parse_size, train_transform
from ..inference.evaluate import default_workers, synthetic_config
from ..model.checkpoint import Checkpoint, model_from_checkpoint, read_checkpoint
from ..model.network import build_model, resolve_variant
from .distributed import Runtime
from .validation import validation_set

__all__ = ["check_options", "model_config", "training_model", "TrainingData", "training_data"]

log = logging.getLogger(__name__)


def check_options(args: argparse.Namespace, rt: Runtime) -> tuple[int, tuple[int, int]]:
    """Refuse options that make no run; returns this process's part of the global batch and
    the training crop (H, W)."""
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
    crop = parse_size(args.crop, "--crop")
    if args.maxdisp is not None and args.maxdisp > crop[1]:
        raise ValueError(f"--maxdisp {args.maxdisp} is wider than the training crop "
                         f"{args.crop} ({crop[1]} px): it must not exceed the crop width")
    return args.batch_size // rt.world_size, crop


def model_config(args: argparse.Namespace, ckpt: Checkpoint | None) -> tuple[str, int, dict]:
    """(name, maxdisp, variant) from the checkpoint, checked against explicit flags."""
    a = args
    if ckpt is None:
        name = a.model or "gwcnet-gc"
        variant = resolve_variant(name, a.base_channels or 32, a.num_groups, a.concat_channels)
        return name, 192 if a.maxdisp is None else a.maxdisp, variant
    wanted = {"model": (a.model, ckpt.name),
              "base-channels": (a.base_channels, ckpt.variant.get("base_channels")),
              "num-groups": (a.num_groups, ckpt.variant.get("num_groups")),
              "concat-channels": (a.concat_channels, ckpt.variant.get("concat_channels"))}
    for flag, (given, stored) in wanted.items():
        if given is not None and stored is not None and given != stored:
            raise ValueError(f"--{flag} {given} but checkpoint {ckpt.path} holds {stored}")
    return ckpt.name, ckpt.maxdisp if a.maxdisp is None else a.maxdisp, ckpt.variant


def training_model(args: argparse.Namespace, rt: Runtime,
                   resumed: Checkpoint | None) -> tuple[nn.Module, nn.Module]:
    """``(net, model)``: the network on ``rt.device`` (with SyncBatchNorm for ``--sync-bn``)
    and what the step runs, ``net`` wrapped in DDP in a distributed run.  Its weights are
    ``resumed``'s, else those of ``--loadckpt``, else new ones from ``--seed``."""
    a = args
    # The same initial weights in every process and every run with this seed.
    random.seed(a.seed)
    np.random.seed(a.seed)
    torch.manual_seed(a.seed)
    source = resumed
    if source is None and a.loadckpt:
        source = read_checkpoint(a.loadckpt, map_location="cpu")
        log.info("initial weights from %s", a.loadckpt)
    name, maxdisp, variant = model_config(a, source)
    if source is None:
        model = build_model(name, maxdisp, a.impl, **variant)
    else:
        # The same checks as loading for inference: a file that does not fit is named.
        model = model_from_checkpoint(source, a.impl, maxdisp)
    model.fast = not a.no_fast
    model.activation_checkpointing = a.activation_checkpointing
    model.to(rt.device)
    if a.sync_bn:
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    net = model
    if rt.distributed:
        model = DistributedDataParallel(
            model, device_ids=[rt.device.index] if rt.device.type == "cuda" else None)
    return net, model


@dataclass
class TrainingData:
    """The data of a run: the training set, its sampler (this process's ``batch`` samples of
    each global batch, resumable mid-epoch), the loader processes of each process
    (``workers``) and the validation set (None on ranks but 0, with ``--no-val`` or where
    there is none)."""

    train_set: Dataset
    sampler: ResumableSampler
    batch: int
    workers: int
    val_set: Dataset | None

    def loader(self, device: torch.device) -> DataLoader:
        """The training loader for ``device``: all epochs from the sampler's position on."""
        # The sampler runs in this process and samples carry their epoch in their keys, so
        # workers can live across epochs (and across a mid-epoch start).
        return DataLoader(self.train_set, batch_size=self.batch, sampler=self.sampler,
                          num_workers=self.workers, collate_fn=collate,
                          pin_memory=device.type == "cuda",
                          persistent_workers=self.workers > 0, worker_init_fn=worker_init)


def training_data(args: argparse.Namespace, rt: Runtime, crop: tuple[int, int], maxdisp: int,
                  local_batch: int) -> TrainingData:
    """The training and validation data of ``--dataset``; ``crop`` (H, W) is the training
    crop, ``local_batch`` this process's part of the global batch."""
    a = args
    transform = train_transform(crop, a.color_jitter, a.asymmetric, a.eraser, a.scale)
    common = dict(root=a.datapath, pass_=a.pass_, gt=a.gt, resolution=a.resolution, seed=a.seed)
    train_set = open_dataset(
        a.dataset, list_file=a.trainlist, split="train", transform=transform,
        on_error="replace", synthetic_length=a.synthetic_size,
        synthetic_config=synthetic_config(*crop, maxdisp), **common)
    if not train_set.has_gt:
        raise ValueError(f"the {a.dataset} training samples have no ground truth")
    sampler = ResumableSampler(len(train_set), local_batch, rt.world_size, rt.rank,
                               shuffle=True, seed=a.seed)
    workers = default_workers(a.workers, rt.device, rt.local_world_size)
    val_set = None
    if not a.no_val and rt.is_main:
        val_set = validation_set(a, crop, maxdisp, common)
    return TrainingData(train_set, sampler, local_batch, workers, val_set)
