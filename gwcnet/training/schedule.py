"""The schedule of a run: the authors' step learning-rate schedule (``--lrepochs``) and the
step a run ends at (``--epochs`` / ``--max-steps``)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["parse_lrepochs", "learning_rate", "final_step"]


def parse_lrepochs(text: str) -> tuple[list[int], float]:
    """``"10,12,14,16:2"`` -> ``([10, 12, 14, 16], 2.0)``: the epochs at which the learning
    rate is divided by the factor (the authors' ``--lrepochs`` format)."""
    epochs_text, sep, factor_text = text.partition(":")
    try:
        milestones = [int(e) for e in epochs_text.split(",") if e.strip()]
        factor = float(factor_text)
    except ValueError:
        raise ValueError(f"--lrepochs must look like '10,12,14,16:2' (epochs:divisor), got "
                         f"{text!r}") from None
    if not sep or not milestones or factor <= 0 or any(e < 0 for e in milestones):
        raise ValueError(f"--lrepochs must look like '10,12,14,16:2' with epochs >= 0 and a "
                         f"positive divisor, got {text!r}")
    return sorted(milestones), factor


def learning_rate(base: float, epoch: int, milestones: list[int], factor: float) -> float:
    """The authors' step schedule: ``base / factor ** (number of milestones <= epoch)``."""
    return base / factor ** sum(1 for m in milestones if epoch >= m)


def final_step(epochs: int, batches_per_epoch: int, max_steps: int | None, step: int,
               logdir: Path) -> int:
    """The step the run ends at: the end of ``--epochs``, or ``--max-steps`` before it.
    Refuses limits below ``step``, the step the run in ``logdir`` already reached."""
    total = epochs * batches_per_epoch
    limit = f"--epochs {epochs} ({total} steps)"
    if max_steps is not None and max_steps < total:
        total, limit = max_steps, f"--max-steps {max_steps}"
    if step > total:
        raise ValueError(f"--resume: {limit} is below step {step}, where the run in "
                         f"{logdir} already is; pass a larger value")
    return total
