"""gwcnet.inference.baselines: the invalid-pixel fill, the scores over finite ground truth,
OpenCV SGBM on the Motorcycle pair (skipped without OpenCV) and the demo's comparison table."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

import gwcnet
from gwcnet.inference import baselines
from gwcnet import cli
from gwcnet.inference.demo import load_motorcycle

needs_cv2 = pytest.mark.skipif(not baselines.opencv_available(),
                               reason="OpenCV is not installed (pip install 'gwcnet[sgbm]')")


def test_fill_from_left_takes_the_nearest_valid_pixel_on_the_left():
    disp = np.array([[5, 1, 2, 7, 3],
                     [4, 8, 9, 6, 2]], np.float32)
    invalid = np.array([[1, 0, 1, 1, 0],
                        [0, 1, 1, 0, 1]], bool)
    filled = baselines.fill_from_left(disp, invalid)
    # No valid pixel on the left of (0, 0): 0.
    np.testing.assert_array_equal(filled, [[0, 1, 1, 1, 3], [4, 4, 4, 6, 6]])
    assert filled.dtype == np.float32
    np.testing.assert_array_equal(baselines.fill_from_left(disp, np.zeros_like(invalid)), disp)
    with pytest.raises(ValueError, match="same shape"):
        baselines.fill_from_left(disp, invalid[:, :3])


def test_motorcycle_files_read_as_scikit_image_loads_them():
    skdata = pytest.importorskip("skimage.data")
    left, right, gt = load_motorcycle()
    ref_left, ref_right, ref_gt = skdata.stereo_motorcycle()
    np.testing.assert_array_equal(left, ref_left)
    np.testing.assert_array_equal(right, ref_right)
    np.testing.assert_array_equal(gt, ref_gt)
    assert left.shape == (500, 741, 3) and gt.dtype == np.float32
    assert 0.9 < np.isfinite(gt).mean() < 1.0


def test_scores_count_only_finite_ground_truth():
    gt = np.array([[1.0, np.inf, 3.0], [np.nan, 5.0, 6.0]], np.float32)
    pred = np.array([[1.5, 100.0, 6.0], [100.0, 5.0, 6.0]], np.float32)
    s = baselines.scores(pred, gt)
    assert s["pixels"] == 4
    assert s["epe"] == pytest.approx((0.5 + 3.0 + 0 + 0) / 4)
    assert s["bad2"] == pytest.approx(0.25) and s["bad1"] == pytest.approx(0.25)


@needs_cv2
def test_sgbm_on_motorcycle_reproduces_the_reference_numbers():
    left, right, gt = load_motorcycle()
    disp = baselines.sgbm(left, right)
    assert disp.shape == gt.shape and disp.dtype == np.float32
    assert np.isfinite(disp).all() and disp.min() >= 0 and disp.max() < 64
    s = baselines.scores(disp, gt)
    assert s["pixels"] == int(np.isfinite(gt).sum())
    # EPE 3.51 px and bad-2.0 16.1% (the numbers, and MOTORCYCLE_SGBM).
    assert s["epe"] == pytest.approx(baselines.MOTORCYCLE_SGBM["epe"], abs=0.01)
    assert s["bad2"] == pytest.approx(baselines.MOTORCYCLE_SGBM["bad2"], abs=0.001)


@needs_cv2
def test_sgbm_rejects_bad_images():
    left, right, _ = load_motorcycle()
    with pytest.raises(ValueError, match="uint8 images of one shape"):
        baselines.sgbm(left, right[:100])
    with pytest.raises(ValueError, match="uint8"):
        baselines.sgbm(left.astype(np.float32), right)


def test_demo_prints_network_and_sgbm_scores(tmp_path, capsys):
    model = gwcnet.build_model("gwcnet-g", 16, "reference", base_channels=2)
    ckpt = gwcnet.save_model(model, tmp_path / "tiny.ckpt")
    rc = cli.main(["demo", "--scale", "0.125", "--loadckpt", str(ckpt), "--impl", "reference",
                   "--device", "cpu", "--out", str(tmp_path / "demo")])
    assert rc == 0
    out = capsys.readouterr().out
    n = int(np.isfinite(load_motorcycle()[2]).sum())
    assert f"scores over the {n} pixels with ground truth:" in out
    assert f"GwcNet ({ckpt})" in out
    if baselines.opencv_available():
        assert re.search(r"OpenCV SGBM \(HH, 64 disparities, block 5\)\s+3\.511\s+16\.12%", out)
    else:
        assert "pip install 'gwcnet[sgbm]'" in out


def test_demo_says_when_opencv_is_missing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(baselines, "opencv_available", lambda: False)
    model = gwcnet.build_model("gwcnet-g", 16, "reference", base_channels=2)
    ckpt = gwcnet.save_model(model, tmp_path / "tiny.ckpt")
    with torch.no_grad():
        rc = cli.main(["demo", "--scale", "0.125", "--loadckpt", str(ckpt), "--impl",
                       "reference", "--device", "cpu", "--out", str(tmp_path / "demo")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "OpenCV SGBM: not installed (pip install 'gwcnet[sgbm]' to compare)" in out
    assert "OpenCV SGBM (HH" not in out
