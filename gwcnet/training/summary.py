"""The summary of a run (``summary.json``, :func:`run_summary`): where it stopped, what it
trained, its throughput in the steady state (:func:`throughput`), the peak memory of every
process (:func:`peak_memory`, :func:`memory_summary`), its losses and the counts of skipped
steps and bad samples."""

from __future__ import annotations

import math
import statistics
import sys
from typing import TYPE_CHECKING

import torch

from .distributed import Runtime, all_gather_floats
from .logs import STEPS_CSV, RunLog
from .state import LATEST

if TYPE_CHECKING:
    from .trainer import Trainer

__all__ = ["peak_memory", "throughput", "memory_summary", "loss_summary", "run_summary"]

Memory = tuple[list[float], list[float], list[float]]


def peak_memory(rt: Runtime) -> Memory:
    """Peak allocated and reserved CUDA memory (0 on the CPU) and peak resident memory
    (RSS; NaN where the platform does not tell) of every process."""
    dev = rt.device
    cuda = dev.type == "cuda"
    peak = torch.cuda.max_memory_allocated(dev) if cuda else 0
    peak_reserved = torch.cuda.max_memory_reserved(dev) if cuda else 0
    return (all_gather_floats(float(peak), rt),
            all_gather_floats(float(peak_reserved), rt),
            all_gather_floats(_peak_rss_bytes(), rt))


def _peak_rss_bytes() -> float:
    """This process's peak resident set size in bytes (NaN where unknown, e.g. Windows)."""
    try:
        import resource
    except ImportError:
        return math.nan
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(peak if sys.platform == "darwin" else peak * 1024)  # macOS: bytes; Linux: KiB


def throughput(step_times: list[float], data_times: list[float], batch_size: int) -> dict:
    """Steps and samples (of ``batch_size``) per second after the warm-up steps, and over
    all steps; the fraction of the time spent waiting for data.  None where no time."""
    # The first steps pay for warm-up (allocator, cuDNN autotuning, worker start-up).
    warm = min(10, len(step_times) // 5)
    steady_t = step_times[warm:]
    steady_d = data_times[warm:]

    def rate(times):
        total = sum(times)  # None (null in JSON) without steps
        return (len(times) / total if total > 0 else None,
                len(times) * batch_size / total if total > 0 else None)

    steps_s, samples_s = rate(steady_t)
    all_steps_s, all_samples_s = rate(step_times)
    return {
        "steps_per_s": steps_s, "samples_per_s": samples_s,
        "steady_state_steps": len(steady_t), "warmup_steps_excluded": warm,
        "steps_per_s_all": all_steps_s, "samples_per_s_all": all_samples_s,
        "data_wait_fraction": sum(steady_d) / sum(steady_t) if sum(steady_t) > 0 else None,
    }


def memory_summary(memory: Memory, cuda: bool) -> dict:
    """What :func:`peak_memory` returned, in bytes and GiB."""
    peaks, peaks_reserved, peaks_rss = memory
    return {
        "peak_memory_allocated_bytes": [int(p) for p in peaks],
        "peak_memory_reserved_bytes": [int(p) for p in peaks_reserved],
        "peak_memory_allocated_gib_max": max(peaks) / 2 ** 30,
        "peak_rss_bytes": [int(p) if math.isfinite(p) else None for p in peaks_rss],
        # What the run reports: CUDA memory allocated on a GPU, resident memory on the CPU.
        "peak_memory_gib": (max(peaks) if cuda else max(peaks_rss)) / 2 ** 30,
        "peak_memory_kind": "CUDA allocated" if cuda else "process RSS",
    }


def loss_summary(losses: list[float]) -> dict:
    """The first losses of the run, the last one and the mean of the last 10."""
    return {
        "first_losses": losses[:20],
        "final_loss": losses[-1] if losses else None,
        "mean_loss_last_10": statistics.fmean(losses[-10:]) if losses else None,
    }


def run_summary(trainer: Trainer, status: str, record: RunLog, wall: float, memory: Memory,
                validation: dict | None) -> dict:
    """The summary of ``trainer``'s run, ended with ``status`` after ``wall`` seconds of
    training: what ``record`` holds, the peak ``memory`` and the final ``validation``."""
    t, a, rt = trainer, trainer.args, trainer.rt
    cuda = rt.device.type == "cuda"
    counts = t.limits.counts
    return {
        "status": status,
        "step": t.step, "epoch": t.epoch, "steps_this_run": len(record.step_times),
        "start_step": record.start_step,
        "model": t.net.name, "variant": dict(t.net.variant), "maxdisp": t.maxdisp,
        "impl": a.impl, "amp": a.amp, "dataset": a.dataset, "crop": list(t.crop),
        "global_batch": a.batch_size, "world_size": rt.world_size,
        "accum_steps": a.accum_steps, "sync_bn": a.sync_bn,
        "device": torch.cuda.get_device_name(rt.device) if cuda else "cpu",
        "workers_per_process": t.data.workers, "seed": a.seed,
        "wall_time_s": wall,
        **throughput(record.step_times, record.data_times, a.batch_size),
        **memory_summary(memory, cuda),
        **loss_summary(record.losses),
        "skipped_nonfinite": counts["nonfinite_total"],
        "fp16_overflow_skips": counts["amp_overflow"],
        "bad_samples": counts["bad_samples"],
        "validation": validation,
        "checkpoint": str(t.logdir / LATEST),
        "steps_csv": str(t.logdir / STEPS_CSV),
    }
