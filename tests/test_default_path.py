"""The commands as users run them: `train`, `predict`, `evaluate` and `demo` on their default
path (fused ops, the fast path, the shipped weights where a command defaults to them), checked
number for number against the reference path (`--impl reference --no-fast`: the authors'
formulas, layer by layer) on the same inputs, on the CPU and, where there is one, on CUDA.

The weights are export.untrained_model's (costs of order 1, the softmax not saturated) where a
command takes --loadckpt, so that a wrong fused op moves the outputs instead of hiding behind
an argmax.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import cli_helpers
from cli_helpers import run_batch
from conftest import DEVICES

import gwcnet
from gwcnet.data import io
from gwcnet.inference.export import untrained_model

REFERENCE = ["--impl", "reference", "--no-fast"]


@pytest.fixture(autouse=True)
def no_tf32(monkeypatch):
    """Full-precision CUDA convolutions in the commands' processes (cuDNN and cuBLAS read
    NVIDIA_TF32_OVERRIDE): the comparisons judge the ops, not TF32's 10-bit products."""
    monkeypatch.setitem(cli_helpers.ENV, "NVIDIA_TF32_OVERRIDE", "0")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A GwcNet-gc checkpoint (maxdisp 32, base_channels 4) with unsaturated weights."""
    path = tmp_path_factory.mktemp("ckpt") / "unsaturated.ckpt"
    return gwcnet.save_model(untrained_model("gwcnet-gc", 32, "reference", base_channels=4), path)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory) -> Path:
    """Three 45x70 pairs (sizes that need padding) of a textured plane 4 px away."""
    root = tmp_path_factory.mktemp("pairs")
    rng = np.random.default_rng(0)
    for i in range(3):
        texture = rng.integers(0, 256, (45, 74, 3), dtype=np.uint8)
        io.write_image(root / f"left_{i}.png", np.ascontiguousarray(texture[:, 4:]))
        io.write_image(root / f"right_{i}.png", np.ascontiguousarray(texture[:, :70]))
    return root


@pytest.mark.parametrize("device", DEVICES)
def test_predict_default_path_matches_reference(tmp_path, checkpoint, pairs, device):
    """`gwcnet predict` with no --impl and no --no-fast: the same disparities as the
    reference path, the default outputs."""
    common = ["predict", "--left", pairs / "left_*.png", "--right", pairs / "right_*.png",
              "--loadckpt", checkpoint, "--device", device]
    default, reference = run_batch(tmp_path, [*common, "--out", tmp_path / "default"],
                                   [*common, *REFERENCE, "--out", tmp_path / "reference"])
    for result in (default, reference):
        assert result.code == 0, result.stderr[-2000:]
    assert "impl fused" in default.stdout and "impl reference" in reference.stdout
    report = json.loads((tmp_path / "default" / "predictions.json").read_text())
    assert report["status"] == "completed" and len(report["pairs"]) == 3
    for i in range(3):
        names = sorted(p.name for p in (tmp_path / "default").glob(f"left_{i}_*"))
        assert names == [f"left_{i}_color.png", f"left_{i}_disp.pfm", f"left_{i}_disp.png"]
        fused = io.read_pfm(tmp_path / "default" / f"left_{i}_disp.pfm")
        ref = io.read_pfm(tmp_path / "reference" / f"left_{i}_disp.pfm")
        assert fused.shape == (45, 70) and ref.std() > 0.01  # unsaturated: it varies
        np.testing.assert_allclose(fused, ref, rtol=0, atol=1e-4)
        # The KITTI PNG holds the same map, x256 rounded.
        png, _ = io.read_kitti_disparity(tmp_path / "default" / f"left_{i}_disp.png")
        np.testing.assert_allclose(png, np.round(fused * 256) / 256, atol=1e-6)


@pytest.mark.parametrize("device", DEVICES)
def test_evaluate_default_path_matches_reference(tmp_path, checkpoint, device):
    """`gwcnet evaluate` on synthetic scenes, default path against reference: the same
    per-image metrics."""
    common = ["evaluate", "--loadckpt", checkpoint, "--device", device, "--synthetic-samples",
              "3", "--synthetic-size", "64x128", "--no-progress"]
    default, reference = run_batch(tmp_path, [*common, "--out", tmp_path / "default"],
                                   [*common, *REFERENCE, "--out", tmp_path / "reference"])
    reports = []
    for result, name in ((default, "default"), (reference, "reference")):
        assert result.code == 0, result.stderr[-2000:]
        (path,) = (tmp_path / name).glob("report_synthetic_val.json")
        reports.append(json.loads(path.read_text()))
    fused, ref = reports
    assert fused["impl"] == "fused" and ref["impl"] == "reference"
    assert fused["evaluated"] == ref["evaluated"] == 3
    for a, b in zip(fused["per_image"], ref["per_image"]):
        assert a["epe"] == pytest.approx(b["epe"], abs=1e-4)
        assert a["d1"] == pytest.approx(b["d1"], abs=1e-3)  # a pixel may cross 3 px
    assert fused["metrics"]["epe"] == pytest.approx(ref["metrics"]["epe"], abs=1e-4)


@pytest.mark.slow
def test_demo_default_path_matches_reference(tmp_path):
    """`gwcnet demo` as shipped (the pretrained weights, fused, fast) at a quarter of the
    size, against the reference path: the same disparity map and the same printed scores."""
    default, reference = run_batch(
        tmp_path, ["demo", "--scale", "0.25", "--device", "cpu", "--out", tmp_path / "default"],
        ["demo", "--scale", "0.25", "--device", "cpu", *REFERENCE, "--out",
         tmp_path / "reference"])
    for result in (default, reference):
        assert result.code == 0, result.stderr[-2000:]
        assert "using the pretrained weights gwcnet-gc-synthetic" in result.stderr
    assert "impl fused" in default.stdout
    fused = io.read_pfm(tmp_path / "default" / "motorcycle_disp.pfm")
    ref = io.read_pfm(tmp_path / "reference" / "motorcycle_disp.pfm")
    assert fused.shape == ref.shape == (500, 741)
    # Trained weights are sharper than the unsaturated ones: a near-tie can move a pixel by
    # a little more; 99.9% of them agree within 1e-3 px.
    diff = np.abs(fused - ref)
    assert np.quantile(diff, 0.999) < 1e-3 and diff.max() < 0.1, diff.max()

    def epe(out: str) -> float:
        return float(re.search(r"ground truth .*: EPE ([0-9.]+) px", out)[1])

    assert epe(default.stdout) == pytest.approx(epe(reference.stdout), abs=2e-3)


def _column(logdir: Path, name: str = "loss") -> list[float]:
    with open(logdir / "steps.csv", newline="") as f:
        return [float(row[name]) for row in csv.DictReader(f)]


TINY_TRAIN = ["--crop", "32x64", "--maxdisp", "16", "--model", "gwcnet-gc", "--base-channels",
              "2", "--batch-size", "2", "--synthetic-size", "16", "--no-val", "--no-progress",
              "--no-tensorboard"]


@pytest.mark.parametrize("device", DEVICES)
def test_train_default_path_matches_reference_and_resumes_exactly(tmp_path, device):
    """`gwcnet train` on its default path (fused, fast): the loss and gradient norm of the
    reference path on the same batches, and a run stopped after 2 steps and resumed gives the
    uninterrupted run's losses and weights exactly.  On a 2-core x86 CPU the first step's
    loss is 2e-8 apart (relative), its gradient norm 1e-7, the second step's loss 2e-6;
    after that Adam's first, sign-like updates amplify float32 rounding (4e-4 at step 3,
    2e-3 at step 4), so later steps are not compared."""
    base = ["train", *TINY_TRAIN, "--device", device]
    runs = run_batch(
        tmp_path,
        [*base, "--logdir", tmp_path / "default", "--max-steps", "4"],
        [*base, *REFERENCE, "--logdir", tmp_path / "reference", "--max-steps", "4"],
        [*base, "--logdir", tmp_path / "resumed", "--max-steps", "2"],
        [*base, "--logdir", tmp_path / "resumed", "--max-steps", "4", "--resume"])
    for result in runs:
        assert result.code == 0, result.stderr[-2000:]
    fused, ref = _column(tmp_path / "default"), _column(tmp_path / "reference")
    assert len(fused) == len(ref) == 4
    assert fused[0] == pytest.approx(ref[0], rel=1e-6)
    assert fused[1] == pytest.approx(ref[1], rel=1e-4)
    norms = [_column(tmp_path / name, "grad_norm")[0] for name in ("default", "reference")]
    assert norms[0] == pytest.approx(norms[1], rel=1e-4)
    assert _column(tmp_path / "resumed") == fused
    whole = gwcnet.read_checkpoint(tmp_path / "default" / "checkpoint_latest.ckpt")
    resumed = gwcnet.read_checkpoint(tmp_path / "resumed" / "checkpoint_latest.ckpt")
    assert whole.step == resumed.step == 4
    for key, value in whole.state_dict.items():
        assert torch.equal(value, resumed.state_dict[key]), key
    summary = json.loads((tmp_path / "default" / "summary.json").read_text())
    assert summary["status"] == "max_steps"
