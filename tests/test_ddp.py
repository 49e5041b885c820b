"""`gwcnet train` under torchrun: 2 CPU processes (gloo) on 127.0.0.1."""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gwcnet import read_checkpoint
from gwcnet.cli import train
from gwcnet.training import LATEST, run_training

REPO = Path(__file__).resolve().parents[1]
TINY = ["--crop", "32x64", "--maxdisp", "16", "--model", "gwcnet-g", "--base-channels", "2",
        "--impl", "reference", "--no-progress", "--device", "cpu", "--no-tensorboard",
        "--synthetic-size", "4", "--batch-size", "2", "--max-steps", "2", "--val-samples", "2",
        "--save-every", "1"]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _losses(logdir: Path) -> list[list[float]]:
    with open(logdir / "steps.csv", newline="") as f:
        return [[float(r[k]) for k in ("loss", "loss0", "loss3", "grad_norm")]
                for r in csv.DictReader(f)]


def test_two_process_gloo_run_matches_one_process(tmp_path):
    """The 2-process run (1 sample per process) and a single process with the same global
    batch in 2 micro-batches (the same BatchNorm batches) compute the same losses and
    gradient norms; rank 0 alone writes the outputs."""
    ddp_dir = tmp_path / "ddp"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               GLOO_SOCKET_IFNAME="lo", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node",
           "2", "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), "-m",
           "gwcnet", "train", "--logdir", str(ddp_dir), *TINY]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((ddp_dir / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["global_batch"] == 2
    assert summary["step"] == 2 and len(summary["peak_memory_allocated_bytes"]) == 2
    assert summary["validation"]["images"] == 2
    assert "[rank 1]" not in (ddp_dir / "train.log").read_text()  # rank 0's log only

    # The same thread count as the workers (OMP_NUM_THREADS=1): on some CPUs the convolutions
    # reduce in a thread-count-dependent order, and two training steps amplify the rounding.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        single = run_training(train.parse_args(
            ["--logdir", str(tmp_path / "one"), *TINY, "--accum-steps", "2"]))
    finally:
        torch.set_num_threads(threads)
    assert single["world_size"] == 1
    ddp_rows, one_rows = _losses(ddp_dir), _losses(tmp_path / "one")
    assert len(ddp_rows) == len(one_rows) == 2
    for a, b in zip(ddp_rows, one_rows):
        assert a == pytest.approx(b, rel=1e-5)
    # Both wrote a checkpoint of the same model after the same steps.
    a = read_checkpoint(ddp_dir / LATEST)
    b = read_checkpoint(tmp_path / "one" / LATEST)
    assert a.step == b.step == 2 and a.extra["world_size"] == 2
    assert a.state_dict.keys() == b.state_dict.keys()
