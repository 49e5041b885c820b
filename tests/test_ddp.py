"""`gwcnet train` under torchrun: 2 CPU processes (gloo) on 127.0.0.1."""

from __future__ import annotations

import csv
import itertools
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from gwcnet import read_checkpoint
from gwcnet.cli import train
from gwcnet.training import LATEST, run_training, trainer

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


def _first_micro_batch_updates_batchnorm_statistics(monkeypatch) -> None:
    """In the single-process runs that follow, only the first of the two micro-batches of each
    step updates the BatchNorm running statistics (momentum 0 for the second), as in the
    2-process run: there each process updates them with its own sample and DDP broadcasts rank
    0's before each forward, so rank 0's checkpoint holds the statistics of the first half of
    every global batch.  The forward, and so the loss and gradients, are unchanged."""
    real = trainer.training_model

    def training_model(args, rt, resumed):
        net, model = real(args, rt, resumed)
        norms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
        momenta = [m.momentum for m in norms]
        forwards = itertools.count()

        def before_forward(module, inputs):
            if module.training:
                first = next(forwards) % 2 == 0
                for norm, momentum in zip(norms, momenta):
                    norm.momentum = momentum if first else 0.0

        net.register_forward_pre_hook(before_forward)
        return net, model

    monkeypatch.setattr(trainer, "training_model", training_model)


def test_two_process_run_trains_the_weights_of_one_process_in_two_micro_batches(tmp_path,
                                                                                monkeypatch):
    """The 2-process run (1 sample per process) and a single process with the same global
    batch in 2 micro-batches (the same BatchNorm batches) train the same weights and, the
    single process's statistics following its first micro-batches as rank 0's follow its
    samples, the same BatchNorm statistics, with the same losses and gradient norms; rank 0
    alone writes the outputs."""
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
    _first_micro_batch_updates_batchnorm_statistics(monkeypatch)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        single = run_training(train.parse_args(
            ["--logdir", str(tmp_path / "one"), *TINY, "--accum-steps", "2"]))
    finally:
        torch.set_num_threads(threads)
    assert single["world_size"] == 1

    # Both wrote a checkpoint of the same network after the same steps.
    a = read_checkpoint(ddp_dir / LATEST)
    b = read_checkpoint(tmp_path / "one" / LATEST)
    assert a.step == b.step == 2 and a.extra["world_size"] == 2
    assert a.state_dict.keys() == b.state_dict.keys()
    for name, ddp in a.state_dict.items():
        one = b.state_dict[name]
        if name.endswith("num_batches_tracked"):  # counts forwards: the single process ran 2x
            assert 2 * ddp == one, name
        else:
            # Weights and running statistics: equal bits measured.  Rounding-level
            # differences (another summation order) would move a statistic by a relative
            # 1e-6 or so, and a weight by far less than 1e-6: Adam's step is
            # lr * m / (sqrt(v) + eps), with lr 1e-3, a smooth function of the gradient.
            torch.testing.assert_close(ddp, one, rtol=1e-5, atol=1e-6, msg=lambda m: f"{name}: {m}")
    ddp_rows, one_rows = _losses(ddp_dir), _losses(tmp_path / "one")
    assert len(ddp_rows) == len(one_rows) == 2
    for ddp_row, one_row in zip(ddp_rows, one_rows):
        assert ddp_row == pytest.approx(one_row, rel=1e-5)
    # Validation runs on the running statistics: the same metrics.
    metrics = ("images", "epe", "d1", "thres1", "thres2", "thres3")
    assert [summary["validation"][k] for k in metrics] == pytest.approx(
        [single["validation"][k] for k in metrics], rel=1e-5)
