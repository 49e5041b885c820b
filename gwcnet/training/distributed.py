"""Process-group plumbing for ``gwcnet train``: one process, or one per GPU under ``torchrun``.

``torchrun`` (single- or multi-node) sets ``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR`` and ``MASTER_PORT``; :func:`init_runtime` reads them and joins the process
group (NCCL for CUDA devices, gloo for the CPU).  Without them the run is a plain single
process and every collective below is the identity.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from ..device import resolve_device

__all__ = ["Runtime", "init_runtime", "shutdown", "all_reduce", "all_gather_floats", "barrier"]

_TORCHRUN_VARS = ("RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclass(frozen=True)
class Runtime:
    """Where this process runs: ``rank`` of ``world_size`` on ``device``."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    local_world_size: int = 1  # processes on this node

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0 writes logs, checkpoints and summaries."""
        return self.rank == 0


def _pick_device(device: str, local_rank: int) -> torch.device:
    dev = resolve_device(device)
    if dev.type == "cuda":
        if dev.index is None:
            # One GPU per process: torchrun's LOCAL_RANK picks it.
            dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
    return dev


def init_runtime(device: str = "auto", timeout_min: float = 30.0) -> Runtime:
    """Pick the device and, under torchrun (``WORLD_SIZE`` > 1), join the process group.

    Args:
        device: ``"auto"`` (CUDA if available, else CPU), ``"cpu"``, ``"cuda"`` or
            ``"cuda:N"``; with ``"cuda"`` each process takes GPU ``LOCAL_RANK``.
        timeout_min: collective timeout; validation runs on rank 0 while the others wait.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Runtime(0, 1, 0, _pick_device(device, 0))
    missing = [v for v in _TORCHRUN_VARS if v not in os.environ]
    if missing:
        raise ValueError(f"WORLD_SIZE={world} but {', '.join(missing)} not set: start "
                         f"distributed runs with torchrun")
    rank, local_rank = int(os.environ["RANK"]), int(os.environ["LOCAL_RANK"])
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    dev = _pick_device(device, local_rank)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend, rank=rank, world_size=world,
                                timeout=datetime.timedelta(minutes=timeout_min))
    return Runtime(rank, world, local_rank, dev, local_world)


def shutdown(rt: Runtime) -> None:
    if rt.distributed and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce(values: torch.Tensor, rt: Runtime, op: str = "sum") -> torch.Tensor:
    """Sum (or ``op="max"``) ``values`` over all processes, in place; returns it."""
    if rt.distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM if op == "sum" else dist.ReduceOp.MAX)
    return values


def all_gather_floats(value: float, rt: Runtime) -> list[float]:
    """``[value of rank 0, value of rank 1, ...]`` on every process."""
    t = torch.tensor([value], dtype=torch.float64, device=rt.device)
    if not rt.distributed:
        return [float(t)]
    out = [torch.zeros_like(t) for _ in range(rt.world_size)]
    dist.all_gather(out, t)
    return [float(x) for x in out]


def barrier(rt: Runtime) -> None:
    if rt.distributed:
        # NCCL needs to know this process's GPU to barrier without guessing.
        dist.barrier(device_ids=[rt.device.index] if rt.device.type == "cuda" else None)
