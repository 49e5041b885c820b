"""Soak: a long ``gwcnet predict`` and a long ``gwcnet train`` on the CPU, watched from outside.

What it checks: that nothing grows with the length of a run.  ``gwcnet predict`` runs over
``--pairs`` small generated pairs (``--size``, an untrained gwcnet-g: the network's size is
not the point), ``gwcnet train`` for ``--steps`` tiny steps (the tiny network of the tests,
TensorBoard on, a checkpoint every ``--save-every`` steps and at each epoch's end, one data
worker process).  Each runs as ``python -m gwcnet`` in a process of its own while this
script samples, every ``--interval`` seconds, from /proc: its resident memory (VmRSS), its
open file descriptors and its threads, beside its progress (prediction files written, rows of
steps.csv).

Reported per command: the RSS slope in MiB per 1000 pairs / steps, by least squares over the
second half of the run (the first half is warm-up: allocator pools, oneDNN primitive caches,
the growing report); RSS at the middle and the end; file descriptors and threads, min and max
over the second half and over the whole run; the time per item.  Written to
``bench/results/<cpu>/soak.json`` (or ``--results-dir``), a table on stdout.

    python bench/soak.py                         # 2000 pairs, 3000 steps (about 20 minutes)
    python bench/soak.py --pairs 200 --steps 300 --results-dir /tmp/soak   # a quick look
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# Soak the checkout this script lives in, installed or not.
sys.path.insert(0, str(REPO))

from gwcnet.data.io import write_image  # noqa: E402
from result_files import device_dir, device_name, source_commit  # noqa: E402  (bench/, this folder)

# gwcnet train's tiny CPU configuration (tests/test_train.py).
TINY_TRAIN = ["--crop", "32x64", "--maxdisp", "16", "--model", "gwcnet-g", "--base-channels",
              "2", "--impl", "reference", "--no-progress", "--device", "cpu", "--no-val"]


def make_pairs(folder: Path, count: int, size: tuple[int, int], seed: int = 0) -> tuple[Path, Path]:
    """``count`` pairs of random textures, the right view shifted by 4 px: folder/left/NNNNN.png
    and folder/right/NNNNN.png."""
    left, right = folder / "left", folder / "right"
    left.mkdir(parents=True)
    right.mkdir()
    rng = np.random.default_rng(seed)
    h, w = size
    for k in range(count):
        texture = rng.integers(0, 256, size=(h, w + 4, 3), dtype=np.uint8)
        write_image(left / f"{k:05d}.png", np.ascontiguousarray(texture[:, 4:]))
        write_image(right / f"{k:05d}.png", np.ascontiguousarray(texture[:, :w]))
    return left, right


def sample(pid: int) -> dict | None:
    """RSS (MiB), open descriptors and threads of process ``pid``; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    if "VmRSS" not in fields:
        return None  # a zombie
    return {"rss_mib": int(fields["VmRSS"].split()[0]) / 1024, "fds": fds,
            "threads": int(fields["Threads"])}


def count_predicted(out: Path) -> int:
    """Pairs written so far: their colour pictures (the last file of each pair)."""
    try:
        return sum(1 for e in os.scandir(out) if e.name.endswith("_color.png"))
    except FileNotFoundError:
        return 0


def count_steps(logdir: Path) -> int:
    try:
        with open(logdir / "steps.csv", "rb") as f:
            return max(f.read().count(b"\n") - 1, 0)
    except FileNotFoundError:
        return 0


def watch(argv: list[str], progress, interval: float, env: dict, log: Path) -> dict:
    """Run ``python -m gwcnet ARGV`` and sample it until it ends; returns its record."""
    samples = []
    start = time.perf_counter()
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "gwcnet", *argv], env=env, cwd=REPO,
                                stdout=out, stderr=subprocess.STDOUT)
        while proc.poll() is None:
            s = sample(proc.pid)
            if s is not None:
                samples.append({"t_s": time.perf_counter() - start, "done": progress(), **s})
            time.sleep(interval)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"soak: {' '.join(argv[:1])} failed with status {proc.returncode}; "
                         f"see {log}")
    return {"command": "gwcnet " + " ".join(argv), "wall_s": wall, "samples": samples}


def analyse(record: dict, total: int, unit: str) -> dict:
    """The figures of one soaked command (see the module docstring)."""
    # From the first item to the last: before, the imports and the set-up; after, the
    # tear-down, as descriptors and threads close.
    samples = [s for s in record["samples"] if 0 < s["done"] < total]
    second = [s for s in samples if s["done"] >= total / 2]
    x = np.array([s["done"] for s in second], dtype=np.float64)
    y = np.array([s["rss_mib"] for s in second])
    slope = float(np.polyfit(x, y, 1)[0]) * 1000 if len(second) >= 3 and np.ptp(x) > 0 else None

    def span(key, rows):
        values = [s[key] for s in rows]
        return [min(values), max(values)] if values else None

    rate = ((samples[-1]["done"] - samples[0]["done"]) / (samples[-1]["t_s"] - samples[0]["t_s"])
            if len(samples) > 1 and samples[-1]["t_s"] > samples[0]["t_s"] else None)
    return {
        "command": record["command"], unit: total, "wall_s": round(record["wall_s"], 1),
        f"{unit}_per_s": rate, "samples": len(record["samples"]),
        f"rss_slope_mib_per_1000_{unit}": slope,
        "rss_mib_at_half": float(y[0]) if len(y) else None,
        "rss_mib_at_end": float(y[-1]) if len(y) else None,
        "rss_mib_max": max(s["rss_mib"] for s in samples) if samples else None,
        "fds_second_half": span("fds", second), "fds_all": span("fds", samples),
        "threads_second_half": span("threads", second), "threads_all": span("threads", samples),
        # Every 20th sample: the curve, small enough to commit.
        "trace": [{k: (round(v, 2) if isinstance(v, float) else v) for k, v in s.items()}
                  for s in record["samples"][::20]],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--size", default="64x128", help="HxW of the generated pairs")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=1, help="train's batch (default 1)")
    p.add_argument("--save-every", type=int, default=500)
    p.add_argument("--interval", type=float, default=0.5, help="seconds between samples")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of the soaked process (OMP_NUM_THREADS; default 1)")
    p.add_argument("--only", choices=("predict", "train"), default=None)
    p.add_argument("--work", type=Path, default=REPO / "runs" / "soak",
                   help="scratch folder, emptied first (default runs/soak)")
    p.add_argument("--results-dir", type=Path, default=None,
                   help="where soak.json goes (default bench/results/<cpu>/)")
    a = p.parse_args(argv)

    shutil.rmtree(a.work, ignore_errors=True)
    a.work.mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if k != "GWCNET_WEIGHTS"}
    env["OMP_NUM_THREADS"] = str(a.threads)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    results = {}
    if a.only in (None, "predict"):
        h, w = (int(v) for v in a.size.split("x"))
        left, right = make_pairs(a.work / "pairs", a.pairs, (h, w))
        out = a.work / "pred"
        record = watch(["predict", "--left", str(left), "--right", str(right), "--untrained",
                        "--model", "gwcnet-g", "--maxdisp", "16", "--device", "cpu", "--out",
                        str(out)], lambda: count_predicted(out), a.interval, env,
                       a.work / "predict.log")
        results["predict"] = {"size": a.size, **analyse(record, a.pairs, "pairs")}
    if a.only in (None, "train"):
        logdir = a.work / "train"
        # 6 epochs: epoch ends (their checkpoints, the loader's next pass) are part of it.
        record = watch(["train", "--logdir", str(logdir), *TINY_TRAIN, "--batch-size",
                        str(a.batch_size), "--synthetic-size",
                        str(max(a.steps * a.batch_size // 6, a.batch_size)),
                        "--max-steps", str(a.steps), "--epochs", "1000", "--save-every",
                        str(a.save_every), "--workers", "1"],
                       lambda: count_steps(logdir), a.interval, env, a.work / "train.log")
        results["train"] = analyse(record, a.steps, "steps")

    print(f"{'command':8} {'items':>6} {'wall s':>7} {'items/s':>8} {'RSS MiB half->end':>18} "
          f"{'slope MiB/1000':>15} {'fds (2nd half)':>15} {'threads (2nd half)':>19}")
    for name, r in results.items():
        unit = "pairs" if name == "predict" else "steps"
        slope = r[f"rss_slope_mib_per_1000_{unit}"]
        print(f"{name:8} {r[unit]:>6} {r['wall_s']:>7.0f} {r[f'{unit}_per_s'] or 0:>8.2f} "
              f"{r['rss_mib_at_half']:>8.1f} -> {r['rss_mib_at_end']:<7.1f} "
              f"{'n/a' if slope is None else f'{slope:+.2f}':>15} "
              f"{str(r['fds_second_half']):>15} {str(r['threads_second_half']):>19}")
    folder = a.results_dir or device_dir(device_name("cpu"))
    folder.mkdir(parents=True, exist_ok=True)
    meta = {"commit": source_commit(REPO),
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "command": " ".join(["python bench/soak.py",
                                 *(sys.argv[1:] if argv is None else argv)]),
            "cpu": device_name("cpu"), "cores": os.cpu_count(), "threads": a.threads,
            "python": platform.python_version(), "torch": importlib.metadata.version("torch"),
            "interval_s": a.interval,
            "load_average_at_end": [round(v, 2) for v in os.getloadavg()]}
    path = folder / "soak.json"
    path.write_text(json.dumps({"meta": meta, **results}, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
