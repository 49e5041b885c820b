"""CSV writing shared by bench_ops.py and tools/compare_results.py (no torch import, so the
comparison tool runs where nothing is built)."""

from __future__ import annotations

import csv
from pathlib import Path


def write_csv(path: Path | str, rows: list[dict]) -> None:
    """One row per dict; the columns are the union of the rows' keys in first-seen order
    (rows of different ops carry different speedup columns)."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
