"""Tests of gwcnet.inference.metrics against hand-computed values and the authors' formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gwcnet.inference import metrics


def _authors_metrics(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> dict[str, float]:
    """The formulas of the authors' utils/metrics.py, written out independently."""
    e, g = (pred[mask] - gt[mask]).abs(), gt[mask]
    return {
        "epe": float(torch.nn.functional.l1_loss(pred[mask], gt[mask])),
        "d1": float(((e > 3) & (e / g.abs() > 0.05)).float().mean()),
        "thres1": float((e > 1).float().mean()),
        "thres2": float((e > 2).float().mean()),
        "thres3": float((e > 3).float().mean()),
    }


def test_hand_computed():
    gt = np.array([[10.0, 100.0, 50.0, 20.0, 5.0, 7.0]])
    pred = gt + np.array([[0.5, 4.0, 4.0, 2.9, -1.5, 100.0]])
    valid = np.array([[True, True, True, True, True, False]])
    m = metrics.disparity_metrics(pred, gt, valid)
    # Errors on valid pixels: 0.5, 4, 4, 2.9, 1.5.  D1: 4 > 3 but 4 < 5% of 100 -> inlier;
    # 4 > 3 and 4 > 2.5 -> outlier.
    assert m["epe"] == pytest.approx((0.5 + 4 + 4 + 2.9 + 1.5) / 5)
    assert m["d1"] == pytest.approx(1 / 5)
    assert m["thres1"] == pytest.approx(4 / 5)
    assert m["thres2"] == pytest.approx(3 / 5)
    assert m["thres3"] == pytest.approx(2 / 5)
    assert set(m) == set(metrics.METRIC_NAMES)


def test_thresholds_are_strict():
    gt = np.full((1, 3), 100.0)
    pred = gt + np.array([[1.0, 2.0, 3.0]])
    m = metrics.disparity_metrics(pred, gt, np.ones((1, 3), bool))
    assert (m["thres1"], m["thres2"], m["thres3"]) == pytest.approx((2 / 3, 1 / 3, 0.0))


def test_matches_authors_formulas_numpy_and_torch():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 150, size=(2, 24, 40)).astype(np.float32)
    pred = (gt + rng.normal(scale=4, size=gt.shape)).astype(np.float32)
    valid = (gt < 120) & (rng.random(gt.shape) > 0.2)
    for i in range(2):
        expected = _authors_metrics(torch.from_numpy(pred[i]), torch.from_numpy(gt[i]),
                                    torch.from_numpy(valid[i]))
        got_np = metrics.disparity_metrics(pred[i], gt[i], valid[i])
        got_t = metrics.disparity_metrics(torch.from_numpy(pred[i]), torch.from_numpy(gt[i]),
                                          torch.from_numpy(valid[i]))
        for name in metrics.METRIC_NAMES:
            assert got_np[name] == pytest.approx(expected[name], rel=1e-5, abs=1e-7)
            assert got_t[name] == got_np[name]


def test_no_valid_pixels_gives_nan():
    m = metrics.disparity_metrics(np.ones((2, 2)), np.ones((2, 2)), np.zeros((2, 2), bool))
    assert all(math.isnan(v) for v in m.values())


def test_shape_and_dtype_errors():
    with pytest.raises(ValueError, match="same shape"):
        metrics.disparity_metrics(np.ones((2, 2)), np.ones((2, 3)), np.ones((2, 2), bool))
    with pytest.raises(ValueError, match="boolean"):
        metrics.disparity_metrics(np.ones((2, 2)), np.ones((2, 2)), np.ones((2, 2)))


def test_valid_mask():
    gt = np.array([0.0, -1.0, 5.0, 191.9, 192.0, np.inf, np.nan])
    np.testing.assert_array_equal(metrics.valid_mask(gt),
                                  [False, False, True, True, True, False, False])
    np.testing.assert_array_equal(metrics.valid_mask(gt, maxdisp=192),
                                  [False, False, True, True, False, False, False])
    t = metrics.valid_mask(torch.from_numpy(gt), maxdisp=192)
    assert isinstance(t, torch.Tensor) and t.tolist() == [False, False, True, True, False, False,
                                                           False]


def test_valid_ratio():
    gt = np.array([[0.0, 1.0, 2.0, 3.0]])
    assert metrics.valid_ratio(gt, np.array([[False, True, False, False]])) == pytest.approx(1 / 3)
    assert metrics.valid_ratio(np.zeros((2, 2)), np.zeros((2, 2), bool)) == 0.0


def test_averager_per_image_mean_and_skip():
    gt = np.full((3, 10, 10), 50.0)
    pred = gt.copy()
    pred[0] += 1.0   # image 0: EPE 1
    pred[1] += 3.0   # image 1: EPE 3 on a single valid pixel... but that is < 10%: skipped
    pred[2] += 5.0   # image 2: EPE 5
    valid = np.ones(gt.shape, bool)
    valid[1] = False
    valid[1, 0, :5] = True  # 5% of the positive-gt pixels
    valid[2, :5] = False    # 50% valid: kept, and weighs as much as image 0 despite fewer pixels
    avg = metrics.MetricAverager()
    results = avg.update(torch.from_numpy(pred), torch.from_numpy(gt), torch.from_numpy(valid))
    assert results[1] is None and results[0]["epe"] == pytest.approx(1.0)
    summary = avg.summary()
    assert summary["epe"] == pytest.approx(3.0)  # (1 + 5) / 2, per image, not per pixel
    assert summary["thres3"] == pytest.approx(0.5)
    assert (summary["images"], summary["skipped"]) == (2, 1)

    avg.update(pred[0], gt[0], valid[0])  # [H, W] input
    assert avg.count == 3 and avg.summary()["epe"] == pytest.approx(7 / 3)


def test_averager_empty_and_bad_input():
    avg = metrics.MetricAverager()
    assert math.isnan(avg.summary()["epe"]) and avg.summary()["images"] == 0
    with pytest.raises(ValueError, match=r"\[H, W\] or \[B, H, W\]"):
        avg.update(np.ones(4), np.ones(4), np.ones(4, bool))
    with pytest.raises(ValueError, match="min_valid_ratio"):
        metrics.MetricAverager(min_valid_ratio=2.0)
