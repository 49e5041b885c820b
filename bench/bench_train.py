"""End-to-end training benchmark: ``gwcnet train`` on the synthetic set, once per impl.

Each ``--impls`` entry runs ``python -m gwcnet train`` in a fresh process (its own CUDA context,
so peak memory is its own) with the same settings: ``--steps`` steps, then the synthetic
validation, its log folder and output under ``--out`` (default ``runs/bench_train``).  The
``summary.json`` of every run is collected into a table on stdout and ``train.json`` in
``bench/results/<device-slug>/`` or ``--results-dir``.  Before the runs, the synthetic data
pipeline alone is timed with the same number of workers (the ceiling on samples/s that the
data can feed).

Examples::

    python bench/bench_train.py --steps 100 --batch-size 8 --amp bf16   # both impls, CUDA
    python bench/bench_train.py --quick                                 # CPU smoke run
    python bench/bench_train.py --impls fused -- --model gwcnet-g       # extra train options
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

REPO = Path(__file__).resolve().parents[1]
# Benchmark the checkout this script lives in, installed or not.
sys.path.insert(0, str(REPO))

from gwcnet.data.datasets import SyntheticDataset, collate  # noqa: E402
from gwcnet.inference.evaluate import default_workers, synthetic_config  # noqa: E402
from gwcnet.data.sampler import ResumableSampler  # noqa: E402
from gwcnet.data.transforms import parse_size, train_transform  # noqa: E402
from result_files import device_dir, device_name, source_commit  # noqa: E402  (bench/, this folder)

COLUMNS = ("impl", "status", "steps", "steps_per_s", "samples_per_s", "peak_gib",
           "data_wait", "val_epe", "val_d1", "first_loss", "final_loss")


def data_throughput(crop: tuple[int, int], maxdisp: int, batch: int, workers: int,
                    seconds: float) -> float:
    """Samples/s of the synthetic training pipeline alone (``workers`` loader processes)."""
    ds = SyntheticDataset(100000, synthetic_config(*crop, maxdisp), train_transform(crop))
    sampler = ResumableSampler(len(ds), batch, seed=0)
    loader = DataLoader(ds, batch_size=batch, sampler=sampler, num_workers=workers,
                        collate_fn=collate)
    it = iter(loader)
    next(it)  # worker start-up is not throughput
    start, n = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        n += next(it)["left"].shape[0]
    return n / (time.perf_counter() - start)


def run_one(impl: str, args: argparse.Namespace, extra: list[str], out: Path) -> dict:
    logdir = out / f"train_{impl}"
    shutil.rmtree(logdir, ignore_errors=True)  # a new run, not a continuation of the last one
    cmd = [sys.executable, "-m", "gwcnet", "train", "--logdir", str(logdir), "--impl", impl,
           "--amp", args.amp, "--batch-size", str(args.batch_size), "--crop", args.crop,
           "--maxdisp", str(args.maxdisp), "--max-steps", str(args.steps),
           "--synthetic-size", str(max(args.steps * args.batch_size, 64)),
           "--val-samples", str(args.val_samples), "--no-progress", "--device", args.device,
           *extra]
    print("+", " ".join(cmd), flush=True)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    (out / f"train_{impl}.log").write_text(proc.stdout + proc.stderr)
    summary_path = logdir / "summary.json"
    if proc.returncode != 0 or not summary_path.is_file():
        print(proc.stderr[-3000:], file=sys.stderr)
        return {"impl": impl, "status": f"error (exit {proc.returncode})"}
    s = json.loads(summary_path.read_text())
    val = s.get("validation") or {}
    return {"impl": impl, "status": s["status"], "steps": s["steps_this_run"],
            "steps_per_s": s["steps_per_s"], "samples_per_s": s["samples_per_s"],
            "peak_gib": s["peak_memory_allocated_gib_max"],
            "data_wait": s["data_wait_fraction"], "val_epe": val.get("epe"),
            "val_d1": val.get("d1"), "first_loss": (s["first_losses"] or [None])[0],
            "final_loss": s["final_loss"], "device": s["device"], "summary": s}


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "-" if value is None else str(value)


def main() -> int:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--impls", nargs="+", default=["fused", "reference"])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--amp", default="bf16", choices=("none", "bf16", "fp16"))
    p.add_argument("--crop", default="256x512")
    p.add_argument("--maxdisp", type=int, default=192)
    p.add_argument("--val-samples", type=int, default=32)
    p.add_argument("--device", default="auto")
    p.add_argument("--data-seconds", type=float, default=10.0,
                   help="time the data pipeline alone this long first (0: skip)")
    p.add_argument("--out", type=Path, default=REPO / "runs" / "bench_train",
                   help="folder of the runs' log folders and output")
    p.add_argument("--results-dir", type=Path, help="default: bench/results/<device-slug>")
    p.add_argument("--quick", action="store_true",
                   help="CPU smoke run: tiny model, 3 steps, crop 32x64")
    args = p.parse_args(argv)
    if args.quick:
        args.steps, args.batch_size, args.crop, args.maxdisp = 3, 2, "32x64", 16
        args.amp, args.device, args.val_samples, args.data_seconds = "none", "cpu", 2, 1.0
        extra = ["--model", "gwcnet-g", "--base-channels", "2", *extra]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available()
                          else "cpu" if args.device == "auto" else args.device)
    workers = default_workers(None, device)
    settings = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    result = {"settings": settings | {"extra": extra, "workers": workers},
              "commit": source_commit(REPO), "runs": []}
    if args.data_seconds > 0:
        rate = data_throughput(parse_size(args.crop), args.maxdisp, args.batch_size, workers,
                               args.data_seconds)
        result["data_samples_per_s"] = rate
        print(f"synthetic data pipeline alone: {rate:.1f} samples/s with {workers} workers")
    for impl in args.impls:
        result["runs"].append(run_one(impl, args, extra, out))
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for r in result["runs"]:
        print("| " + " | ".join(_fmt(r.get(c)) for c in COLUMNS) + " |")
    results_dir = args.results_dir or device_dir(device_name(device.type))
    results_dir.mkdir(parents=True, exist_ok=True)
    path = results_dir / "train.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"results: {path}")
    return 0 if all(not r["status"].startswith("error") for r in result["runs"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
