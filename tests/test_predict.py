"""Tests of gwcnet.predict (API and ``gwcnet predict``), gwcnet.cli and ``gwcnet demo``.

The network-level tests use a reduced GwcNet (base_channels=2, maxdisp 16) on images of a few
dozen pixels, so that the whole file runs in seconds on a 2-core CPU.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

import gwcnet
from gwcnet import cli
from gwcnet.data import io
from gwcnet.inference import visualize
from gwcnet.inference.export import untrained_model
from gwcnet.inference.predict import predict
from gwcnet.errors import Interrupted
from gwcnet.signals import interrupts_deferred

# The authors' normalisation constants, written out independently of the package.
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


class EchoModel(nn.Module):
    """Returns the normalised left image's red channel as 'disparity' and records its call."""

    def __init__(self):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(()))
        self.calls = []

    def forward(self, left, right):
        self.calls.append({
            "left": left.clone(), "right": right.clone(), "training": self.training,
            "grad": torch.is_grad_enabled(), "autocast": torch.is_autocast_enabled("cpu"),
            "autocast_dtype": torch.get_autocast_dtype("cpu"),
        })
        out = [left[:, 0] + self.weight]
        return out * 4 if self.training else out


def _random_image(h, w, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def _normalised(img_uint8):
    return (img_uint8.astype(np.float32) / 255.0 - MEAN) / STD


# ------------------------------------------------------------------------ predict() mechanics


def test_padding_top_right_and_exact_crop():
    model = EchoModel()
    left, right = _random_image(37, 53, 0), _random_image(37, 53, 1)
    disp = predict(model, left, right)
    assert isinstance(disp, np.ndarray) and disp.dtype == np.float32 and disp.shape == (37, 53)
    np.testing.assert_allclose(disp, _normalised(left)[..., 0], rtol=1e-6, atol=1e-6)

    # The network saw the authors' layout: np.lib.pad of the normalised CHW image with
    # ((0, 0), (top_pad, 0), (0, right_pad)), constant 0.
    expected = np.pad(_normalised(left).transpose(2, 0, 1), ((0, 0), (48 - 37, 0), (0, 64 - 53)),
                      mode="constant", constant_values=0)
    seen = model.calls[0]["left"][0].numpy()
    assert seen.shape == (3, 48, 64)
    np.testing.assert_allclose(seen, expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(model.calls[0]["right"][0, :, 11:, :53].numpy(),
                               _normalised(right).transpose(2, 0, 1), rtol=1e-6, atol=1e-6)


def test_no_padding_for_multiples_of_16():
    model = EchoModel()
    predict(model, _random_image(32, 48), _random_image(32, 48))
    assert model.calls[0]["left"].shape == (1, 3, 32, 48)


def test_eval_no_grad_and_mode_restored():
    model = EchoModel().train()
    predict(model, _random_image(16, 16), _random_image(16, 16))
    call = model.calls[0]
    assert call["training"] is False and call["grad"] is False and call["autocast"] is False
    assert model.training  # restored
    model.eval()
    predict(model, _random_image(16, 16), _random_image(16, 16))
    assert not model.training


def test_bf16_autocast():
    model = EchoModel()
    disp = predict(model, _random_image(16, 16), _random_image(16, 16), amp="bf16")
    assert model.calls[0]["autocast"] and model.calls[0]["autocast_dtype"] == torch.bfloat16
    assert disp.dtype == np.float32
    with pytest.raises(ValueError, match="amp must be one of"):
        predict(model, _random_image(16, 16), _random_image(16, 16), amp="fp8")


def test_input_kinds_agree():
    model = EchoModel()
    left, right = _random_image(20, 30, 2), _random_image(20, 30, 3)
    ref = predict(model, left, right)
    as_float = predict(model, left / 255.0, right / 255.0)
    np.testing.assert_allclose(as_float, ref, atol=1e-5)

    chw = torch.from_numpy(left).permute(2, 0, 1)
    out = predict(model, chw, torch.from_numpy(right).permute(2, 0, 1))
    assert isinstance(out, torch.Tensor) and out.shape == (20, 30) and out.dtype == torch.float32
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-6)

    batch = torch.stack([chw, chw.flip(-1)])
    out = predict(model, batch, batch)
    assert out.shape == (2, 20, 30)
    np.testing.assert_allclose(out[0].numpy(), ref, atol=1e-6)

    out = predict(model, np.stack([left, left]), np.stack([right, right]))
    assert isinstance(out, np.ndarray) and out.shape == (2, 20, 30)


@pytest.mark.parametrize("left, right, error, message", [
    (np.zeros((8, 8)), np.zeros((8, 8)), ValueError, r"\[H, W, 3\]"),
    (torch.zeros(8, 8, 3), torch.zeros(8, 8, 3), ValueError, r"\[3, H, W\]"),
    (np.full((8, 8, 3), 255.0), np.full((8, 8, 3), 255.0), ValueError, r"\[0, 1\]"),
    (np.zeros((8, 8, 3), np.int32), np.zeros((8, 8, 3), np.int32), TypeError, "uint8"),
    (np.zeros((8, 8, 3), np.uint8), np.zeros((8, 9, 3), np.uint8), ValueError, "same shape"),
    ([[0]], [[0]], TypeError, "numpy array or a torch tensor"),
    (np.zeros((8, 0, 3), np.uint8), np.zeros((8, 0, 3), np.uint8), ValueError, "empty"),
    (torch.zeros(3, 0, 8), torch.zeros(3, 0, 8), ValueError, "empty"),
])
def test_bad_inputs(left, right, error, message):
    with pytest.raises(error, match=message):
        predict(EchoModel(), left, right)


def test_package_reexport_is_the_function():
    import importlib

    module = importlib.import_module("gwcnet.inference.predict")
    assert gwcnet.predict is module.predict


# --------------------------------------------------------------------------- real (tiny) model


def _stereo_pair(h, w, disparity, seed=0):
    """Left/right uint8 views of a fronto-parallel textured plane at an integer disparity."""
    texture = _random_image(h, w + disparity, seed)
    left = texture[:, disparity:]
    right = texture[:, :w]
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return gwcnet.build_model("gwcnet-gc", maxdisp=16, impl="reference", base_channels=2).eval()


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory, tiny_model):
    path = tmp_path_factory.mktemp("ckpt") / "tiny.ckpt"
    gwcnet.save_model(tiny_model, path)
    return path


def test_real_model_matches_authors_pipeline(tiny_model):
    left, right = _stereo_pair(37, 53, 5)
    disp = predict(tiny_model, left, right)
    assert disp.shape == (37, 53) and np.isfinite(disp).all()
    assert disp.min() >= 0 and disp.max() <= 15

    # The authors' test-time preprocessing, written out: normalise, np.lib.pad top/right.
    def prep(img):
        chw = _normalised(img).transpose(2, 0, 1)
        return torch.from_numpy(np.pad(chw, ((0, 0), (11, 0), (0, 11)), mode="constant"))[None]

    with torch.no_grad():
        full = tiny_model(prep(left), prep(right))[-1][0].numpy()
    np.testing.assert_allclose(disp, full[11:, :53], rtol=1e-5, atol=1e-5)


def test_fused_and_reference_agree_on_an_unsaturated_model():
    """predict() with either impl, on weights whose costs are of order 1
    (export.untrained_model; the default init saturates the softmax to an argmax, which hides
    a scaled volume): 3e-6 px apart on a 2-core x86 CPU, where a fused volume x4 moves the
    disparities by 1.9 px."""
    model = untrained_model("gwcnet-gc", 16, "reference", base_channels=2)
    left, right = _stereo_pair(32, 48, 3, seed=4)
    ref = predict(model, left, right)
    model.impl = "fused"
    fused = predict(model, left, right)
    assert ref.std() > 0.1  # not saturated: the disparities vary over the image
    np.testing.assert_allclose(fused, ref, rtol=0, atol=1e-4)


def test_bf16_prediction_is_float32_and_close_to_float32_inference():
    """amp="bf16" runs the network under bfloat16 autocast (8-bit mantissas: 0.10 px from
    float32 at most on this unsaturated model, both impls, a 2-core x86 CPU) and returns
    float32 disparities; amp ignored would give no difference at all."""
    model = untrained_model("gwcnet-gc", 16, "fused", base_channels=2)
    left, right = _stereo_pair(32, 48, 3)
    exact = predict(model, left, right)
    disp = predict(model, left, right, amp="bf16")
    assert disp.dtype == np.float32 and disp.shape == (32, 48)
    err = float(np.abs(disp - exact).max())
    assert 1e-4 < err < 0.15, err


# ------------------------------------------------------------------------------------- CLI


def _write_pair(folder, name, h=24, w=40, disparity=4, seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    left, right = _stereo_pair(h, w, disparity, seed)
    io.write_image(folder / f"{name}_l.png", left)
    io.write_image(folder / f"{name}_r.png", right)
    gt = np.full((h, w), float(disparity), np.float32)
    gt[:, :disparity] = 0  # no match in the right view: unknown, as in KITTI
    io.write_kitti_disparity(folder / f"{name}_gt.png", gt, gt > 0)
    return folder / f"{name}_l.png", folder / f"{name}_r.png", folder / f"{name}_gt.png"


def _model_args(ckpt):
    return ["--loadckpt", str(ckpt), "--impl", "reference", "--device", "cpu"]


def test_cli_single_pair_outputs(tmp_path, tiny_ckpt, tiny_model, capsys):
    left, right, gt = _write_pair(tmp_path / "data", "a")
    out = tmp_path / "out"
    rc = cli.main(["predict", "--left", str(left), "--right", str(right), "--gt", str(gt),
                   "--out", str(out), *_model_args(tiny_ckpt)])
    assert rc == 0
    stdout = capsys.readouterr().out
    assert "EPE" in stdout and "D1" in stdout and "bad-2" in stdout
    assert f"weights: {tiny_ckpt}" in stdout

    disp = io.read_pfm(out / "a_l_disp.pfm")
    expected = predict(tiny_model, io.read_image(left), io.read_image(right))
    np.testing.assert_allclose(disp, expected, rtol=1e-5, atol=1e-5)
    kitti, valid = io.read_kitti_disparity(out / "a_l_disp.png")
    assert valid.all() and np.abs(kitti - disp).max() <= 1 / 512 + 1e-6
    np.testing.assert_array_equal(io.read_image(out / "a_l_color.png"),
                                  visualize.disparity_image(disp))
    assert io.read_image(out / "a_l_error.png").shape[1] >= 40  # enlarged for its legend

    report = json.loads((out / "predictions.json").read_text())
    assert report["trained"] is True and report["model"] == "gwcnet-gc"
    metrics = report["pairs"][0]["metrics"]
    gt_disp, gt_valid = io.read_disparity(gt)
    assert metrics["epe"] == pytest.approx(float(np.abs(disp - gt_disp)[gt_valid].mean()),
                                           rel=1e-4)
    assert report["mean"]["epe"] == pytest.approx(metrics["epe"])


def test_cli_globs_and_list(tmp_path, tiny_ckpt, capsys):
    data = tmp_path / "data"
    pairs = [_write_pair(data, name, seed=i) for i, name in enumerate(["p0", "p1"])]
    out = tmp_path / "globbed"
    rc = cli.main(["predict", "--left", str(data / "*_l.png"), "--right", str(data / "*_r.png"),
                   "--out", str(out), *_model_args(tiny_ckpt)])
    assert rc == 0
    for name in ("p0", "p1"):
        assert (out / f"{name}_l_disp.pfm").is_file() and not (out / f"{name}_l_error.png").exists()
    globbed = io.read_pfm(out / "p1_l_disp.pfm")

    # --list with paths relative to --root; the third column is the ground truth.
    listing = tmp_path / "pairs.txt"
    listing.write_text("# left right gt\n" + "".join(
        f"{l.relative_to(data)} {r.relative_to(data)} {g.relative_to(data)}\n"
        for l, r, g in pairs) + "\n")
    out2 = tmp_path / "listed"
    rc = cli.main(["predict", "--list", str(listing), "--root", str(data), "--out", str(out2),
                   *_model_args(tiny_ckpt)])
    assert rc == 0
    assert "mean over 2 image(s)" in capsys.readouterr().out
    assert (out2 / "p0_l_error.png").is_file()
    np.testing.assert_array_equal(io.read_pfm(out2 / "p1_l_disp.pfm"), globbed)


def test_cli_repeated_stems_are_numbered(tmp_path, tiny_ckpt):
    a = _write_pair(tmp_path / "x", "im")
    b = _write_pair(tmp_path / "y", "im", seed=1)
    listing = tmp_path / "l.txt"
    listing.write_text(f"{a[0]} {a[1]}\n{b[0]} {b[1]}\n")
    out = tmp_path / "out"
    assert cli.main(["predict", "--list", str(listing), "--out", str(out),
                     *_model_args(tiny_ckpt)]) == 0
    assert (out / "000000_im_l_disp.pfm").is_file() and (out / "000001_im_l_disp.pfm").is_file()


def test_cli_without_checkpoint_warns_untrained(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    left, right, _ = _write_pair(tmp_path / "d", "a", h=16, w=16, disparity=2)
    rc = cli.main(["predict", "--left", str(left), "--right", str(right), "--maxdisp", "16",
                   "--model", "gwcnet-g", "--impl", "reference", "--untrained",
                   "--out", str(tmp_path / "o")])
    assert rc == 0
    captured = capsys.readouterr()
    assert "UNTRAINED" in captured.err and "meaningless" in captured.err
    assert json.loads((tmp_path / "o" / "predictions.json").read_text())["trained"] is False


def test_checkpoint_from_environment(tmp_path, tiny_ckpt, monkeypatch, capsys):
    monkeypatch.setenv("GWCNET_WEIGHTS", str(tiny_ckpt))
    left, right, _ = _write_pair(tmp_path / "d", "a")
    assert cli.main(["predict", "--left", str(left), "--right", str(right), "--impl",
                     "reference", "--out", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    assert f"weights: {tiny_ckpt}" in captured.out and "UNTRAINED" not in captured.err


def test_python_dash_m_entry_point(tmp_path, tiny_ckpt):
    left, right, _ = _write_pair(tmp_path / "d", "a")
    result = subprocess.run(
        [sys.executable, "-m", "gwcnet", "predict", "--left", str(left), "--right", str(right),
         "--out", str(tmp_path / "o"), *_model_args(tiny_ckpt)],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "o" / "a_l_disp.pfm").is_file()
    help_text = subprocess.run([sys.executable, "-m", "gwcnet", "--help"], capture_output=True,
                               text=True, timeout=60).stdout
    for command in cli.COMMANDS:
        assert command in help_text


# ----------------------------------------------------------------------------------------- demo


def test_demo_tiny(tmp_path, tiny_ckpt, capsys):
    out = tmp_path / "demo"
    rc = cli.main(["demo", "--scale", "0.125", "--maxdisp", "16", "--out", str(out),
                   *_model_args(tiny_ckpt)])
    assert rc == 0
    stdout = capsys.readouterr().out
    assert "gwc_ops build:" in stdout and "Middlebury bad-2.0:" in stdout and "EPE" in stdout
    assert f"trained checkpoint {tiny_ckpt}" in stdout
    disp = io.read_pfm(out / "motorcycle_disp.pfm")
    assert disp.shape == (500, 741)  # scored and written at the ground truth's resolution
    for name in ("color", "error", "gt_color"):
        assert (out / f"motorcycle_{name}.png").is_file()


def test_demo_untrained_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    rc = cli.main(["demo", "--scale", "0.125", "--maxdisp", "16", "--model", "gwcnet-g",
                   "--impl", "reference", "--untrained", "--out", str(tmp_path / "demo")])
    assert rc == 0
    captured = capsys.readouterr()
    assert "UNTRAINED" in captured.out and "MEANINGLESS" in captured.out
    assert "UNTRAINED" in captured.err
    assert cli.main(["demo", "--scale", "2"]) == 2
    assert "--scale must be in (0, 1], got 2.0" in capsys.readouterr().err


def test_interrupts_deferred_holds_a_signal_until_the_block_ends():
    # predict writes a pair's files and its report entry under it: a stop waits for both.
    previous = signal.getsignal(signal.SIGTERM)
    done = []
    with pytest.raises(Interrupted) as info:
        with interrupts_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            done.append("written")
    assert done == ["written"] and info.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is previous
    with interrupts_deferred():  # no signal: a plain block
        done.append("again")
    assert done == ["written", "again"]
