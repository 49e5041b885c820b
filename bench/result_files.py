"""Where the benchmarks write their results, and the CSV writing shared by bench_ops.py and
tools/compare_results.py (no torch import at module level, so the comparison tool runs
where nothing is built).

The results of record are bench/results/<device-slug>/<kind>.csv and .json (ops, model,
train, ...), one file per kind and device, overwritten when measured again; bench/results/
README.md describes them.
"""

from __future__ import annotations

import csv
import platform
import re
import subprocess
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def slug(text: str) -> str:
    """A folder name from a device name: "NVIDIA H100 80GB HBM3" -> "nvidia-h100-80gb-hbm3"."""
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "device"


def device_name(device: str) -> str:
    """The GPU's name for "cuda", else the CPU's (its architecture where Python has no name
    for it, as on Linux: "x86_64")."""
    if device == "cuda":
        import torch

        return torch.cuda.get_device_name()
    return platform.processor() or platform.machine()


def device_dir(name: str) -> Path:
    """bench/results/<slug of name>: the results of record of one device."""
    return RESULTS / slug(name)


def result_stem(kind: str, device: str, out_dir: Path | None = None, quick: bool = False) -> Path:
    """Where a benchmark of ``kind`` on ``device`` ("cuda" or "cpu") writes: ``out_dir`` or
    the device's folder, stem ``kind`` (``kind-quick`` for a smoke run); add the suffix."""
    folder = Path(out_dir) if out_dir is not None else device_dir(device_name(device))
    folder.mkdir(parents=True, exist_ok=True)
    return folder / (f"{kind}-quick" if quick else kind)


def source_commit(root: Path) -> str | None:
    """The commit of the checkout at root (the code measured), with "+changes" where tracked
    files differ from it; None outside a git checkout (a copy of the tree, an sdist)."""
    root = Path(root).resolve()
    try:
        run = lambda *args: subprocess.run(  # noqa: E731
            ["git", *args], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        if Path(run("rev-parse", "--show-toplevel")).resolve() != root:
            return None  # a copy of the tree inside another repository
        commit = run("rev-parse", "--short=12", "HEAD")
        changed = run("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+changes" if changed else "")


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
