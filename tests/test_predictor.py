"""gwcnet.StereoPredictor and the model's entropy: numpy, PIL and torch images of odd sizes on
the CPU, through a tiny untrained GwcNet (base_channels 2, maxdisp 16): the same disparity as
gwcnet.predict, entropy from both operator implementations, the left-right check from the
mirrored pair, depth and points with a calibration, buffers kept across calls."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

import gwcnet
from gwcnet.data.calib import Calibration
from gwcnet.inference import confidence, depth as depth_mod
from gwcnet.inference.predict import predict

CALIB = Calibration(focal=60.0, baseline=0.3, unit="m")


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    net = gwcnet.build_model("gwcnet-g", maxdisp=16, base_channels=2).eval()
    # Tame the random network (its eval-mode costs are huge: one-hot softmaxes, entropy 0):
    # BatchNorm statistics from a batch give a softer, more telling distribution.
    net.train()
    with torch.no_grad():
        x = torch.rand(2, 3, 32, 48)
        net(x, x.roll(2, -1))
    return net.eval()


def _pair(h, w, shift=3, seed=0):
    texture = np.random.default_rng(seed).integers(0, 256, (h, w + shift, 3), dtype=np.uint8)
    return np.ascontiguousarray(texture[:, shift:]), np.ascontiguousarray(texture[:, :w])


@pytest.mark.parametrize("size", [(37, 53), (16, 16), (21, 70)])
def test_every_input_kind_gives_predicts_disparity(model, size):
    left, right = _pair(*size)
    expected = predict(model, left, right)
    predictor = gwcnet.StereoPredictor(model, device="cpu")
    kinds = {
        "numpy": (left, right),
        "read-only numpy": (np.asarray(Image.fromarray(left)), np.asarray(Image.fromarray(right))),
        "PIL": (Image.fromarray(left), Image.fromarray(right)),
        "float numpy": (left / 255.0, right / 255.0),
        "grey numpy": (left[..., 0], right[..., 0]),
    }
    for name, (lf, rf) in kinds.items():
        result = predictor(lf, rf)
        assert isinstance(result.disparity, np.ndarray), name
        assert result.disparity.shape == size and result.disparity.dtype == np.float32
        if name == "grey numpy":
            grey = predict(model, np.repeat(lf[..., None], 3, 2), np.repeat(rf[..., None], 3, 2))
            np.testing.assert_array_equal(result.disparity, grey)
        else:
            np.testing.assert_allclose(result.disparity, expected, atol=1e-4, err_msg=name)
    t = predictor(torch.from_numpy(left).permute(2, 0, 1), torch.from_numpy(right).permute(2, 0, 1))
    assert isinstance(t.disparity, torch.Tensor) and t.entropy.shape == size
    np.testing.assert_array_equal(t.disparity.numpy(), expected)
    assert t.mask.dtype == torch.bool and bool(t.mask.all())
    assert t.depth is None and t.points is None


def test_entropy_of_both_impls_and_its_range(model):
    left, right = _pair(32, 48, seed=1)
    pl = torch.from_numpy(np.ascontiguousarray(left)).permute(2, 0, 1)[None].float() / 255
    pr = torch.from_numpy(np.ascontiguousarray(right)).permute(2, 0, 1)[None].float() / 255
    with torch.no_grad():
        plain = model(pl, pr)[0]
        fused = model.disparity_and_entropy(pl, pr)
        model.impl = "reference"
        try:
            ref = model.disparity_and_entropy(pl, pr)
        finally:
            model.impl = "fused"
    np.testing.assert_array_equal(fused[0].numpy(), plain.numpy())  # unchanged disparity
    np.testing.assert_allclose(fused[0].numpy(), ref[0].numpy(), atol=1e-4)
    np.testing.assert_allclose(fused[1].numpy(), ref[1].numpy(), atol=1e-4)
    ent = fused[1]
    assert ent.shape == (1, 32, 48) and float(ent.min()) >= -1e-6
    assert float(ent.max()) <= math.log(16) + 1e-5 and float(ent.std()) > 0
    model.train()
    try:
        with pytest.raises(RuntimeError, match="needs eval mode"):
            model.disparity_and_entropy(pl, pr)
    finally:
        model.eval()


def test_masks_depth_and_points(model):
    left, right = _pair(29, 45, seed=2)
    predictor = gwcnet.StereoPredictor(model, device="cpu", keep=0.6, lr_check=True,
                                       calibration=CALIB, max_depth=20.0)
    result = predictor(left, right)
    by_entropy = confidence.entropy_mask(result.entropy, keep=0.6)
    assert abs(by_entropy.mean() - 0.6) < 0.02
    # The right view's disparity is the network's on the mirrored pair, flipped back.
    mirrored = predict(model, right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1]
    np.testing.assert_allclose(result.right_disparity, mirrored, atol=1e-4)
    lr = confidence.left_right_consistency(result.disparity, result.right_disparity)
    np.testing.assert_array_equal(result.mask, by_entropy & lr)
    depth, valid = depth_mod.depth_from_disparity(result.disparity, CALIB, result.mask, 20.0)
    np.testing.assert_array_equal(result.valid, valid)
    np.testing.assert_array_equal(np.isnan(result.depth), ~valid)
    assert result.points.shape == (valid.sum(), 3) and np.isfinite(result.points).all()
    assert (result.points[:, 2] <= 20.0).all()
    np.testing.assert_array_equal(result.colors, left[valid])
    # Float input: colours rounded back to 0..255.
    again = predictor(left / 255.0, right / 255.0)
    np.testing.assert_array_equal(again.colors, left[again.valid])


def test_buffers_and_model_kept_across_calls(model):
    predictor = gwcnet.StereoPredictor(model, device="cpu")
    assert predictor.model is model
    left, right = _pair(37, 53)
    first = predictor(left, right)
    buffers = predictor._buffers[(1, 37, 53)]
    ptrs = [b.data_ptr() for b in buffers]
    second = predictor(left, right)
    assert [b.data_ptr() for b in predictor._buffers[(1, 37, 53)]] == ptrs
    np.testing.assert_array_equal(first.disparity, second.disparity)
    assert not np.shares_memory(first.disparity, second.disparity)
    # Another size of the same padded size does not see the first one's pixels.
    small_l, small_r = _pair(35, 50, seed=3)
    np.testing.assert_allclose(predictor(small_l, small_r).disparity,
                               predict(model, small_l, small_r), atol=1e-4)
    for k in range(6):
        predictor(*_pair(16 + k, 20))
    assert len(predictor._buffers) == 4  # the most recent sizes only


def test_settings_loading_and_bad_input(model, tmp_path):
    left, right = _pair(16, 32)
    bf16 = gwcnet.StereoPredictor(model, device="cpu", amp="bf16")(left, right)
    assert bf16.disparity.dtype == np.float32 and np.isfinite(bf16.disparity).all()
    path = gwcnet.save_model(model, tmp_path / "tiny.ckpt")
    loaded = gwcnet.StereoPredictor(weights=path, device="cpu", impl="reference")
    assert loaded.model.impl == "reference" and not loaded.model.training
    np.testing.assert_allclose(loaded(left, right).disparity, predict(model, left, right),
                               atol=1e-4)
    calib_file = tmp_path / "calib.txt"  # a Middlebury file: depth in mm
    calib_file.write_text("cam0=[60 0 15.5; 0 60 7.5; 0 0 1]\ncam1=[60 0 15.5; 0 60 7.5; 0 0 1]\n"
                          "doffs=0\nbaseline=300\nwidth=32\nheight=16\nndisp=16\n")
    from_file = gwcnet.StereoPredictor(model, device="cpu", calibration=calib_file)(left, right)
    in_metres = gwcnet.StereoPredictor(model, device="cpu")(left, right, CALIB)
    np.testing.assert_allclose(from_file.depth, in_metres.depth * 1000, rtol=1e-6)
    with pytest.raises(ValueError, match="model or weights, not both"):
        gwcnet.StereoPredictor(model, weights=path, device="cpu")
    with pytest.raises(ValueError, match="amp must be one of"):
        gwcnet.StereoPredictor(model, device="cpu", amp="fp8")
    predictor = gwcnet.StereoPredictor(model, device="cpu", calibration=CALIB)
    for lf, rf, error, message in [
        (left, right[:, :-1], ValueError, "same size, got 32x16 and 31x16"),
        (left * 1.0, right * 1.0, ValueError, r"must lie in \[0, 1\]"),
        (left.astype(np.int32), right.astype(np.int32), TypeError, "uint8"),
        ([[0]], [[0]], TypeError, "PIL image, a numpy array or a torch tensor"),
        (left[:, :0], right[:, :0], ValueError, "empty"),
        (torch.zeros(16, 32, 3), torch.zeros(16, 32, 3), ValueError, r"\[3, H, W\]"),
    ]:
        with pytest.raises(error, match=message):
            predictor(lf, rf)
    sized = Calibration(focal=60.0, baseline=0.3, width=40, height=16, source="calib.txt")
    with pytest.raises(ValueError, match="calib.txt is for 40x16 images but the left image is "
                                         "32x16"):
        predictor(left, right, sized)

    class NoEntropy(nn.Module):
        def __init__(self):
            super().__init__()
            self.w = nn.Parameter(torch.zeros(()))

        def forward(self, left, right):
            return [left[:, 0] * 0]

    plain = gwcnet.StereoPredictor(NoEntropy(), device="cpu")
    assert plain(left, right).entropy is None
    plain.keep = 0.5
    with pytest.raises(ValueError, match="confidence needs a model with disparity_and_entropy"):
        plain(left, right)
