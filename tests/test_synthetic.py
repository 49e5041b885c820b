"""The procedural stereo generator: determinism, disparity range, occlusions, exact warps."""

from __future__ import annotations

import numpy as np
import pytest

from gwcnet.synthetic import SyntheticConfig, SyntheticScene, render_pair

SMALL = SyntheticConfig(height=48, width=80, min_disp=1.0, max_disp=20.0)


def test_synthetic_is_deterministic_and_seeded():
    a, b, c = render_pair(7, SMALL), render_pair(7, SMALL), render_pair(8, SMALL)
    for field in ("left", "right", "disparity", "nonoccluded"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.left, c.left)
    assert a.left.shape == (48, 80, 3) and a.left.dtype == np.float32
    assert a.disparity.shape == (48, 80) and a.nonoccluded.dtype == bool
    assert 0.0 <= a.left.min() and a.left.max() <= 1.0


def test_synthetic_disparity_range_occlusions_and_slants():
    cfg = SyntheticConfig(height=64, width=96, min_disp=2.0, max_disp=30.0, slant_prob=1.0)
    occluded = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        scene = SyntheticScene(rng, cfg)
        pair = scene.render_pair(rng)
        assert pair.disparity.min() >= 2.0 - 1e-4 and pair.disparity.max() <= 30.0 + 1e-4
        occluded.append(1.0 - pair.nonoccluded.mean())
        # Slanted surfaces: shapes have non-zero disparity gradients.
        assert any(layer.gx != 0.0 or layer.gy != 0.0 for layer in scene.layers[1:])
    # Shapes in front of the background hide some of it from the right view, never most of it.
    assert 0.0 < np.mean(occluded) < 0.5


def test_synthetic_right_view_is_left_view_shifted_by_gt_exactly():
    """right(x - d(x)) == left(x) on non-occluded pixels, evaluated at the exact sub-pixel
    positions (no resampling), with slanted surfaces and no photometric differences."""
    cfg = SyntheticConfig(height=48, width=80, max_disp=20.0, slant_prob=1.0, photometric=False)
    for seed in range(4):
        rng = np.random.default_rng(seed)
        scene = SyntheticScene(rng, cfg)
        pair = scene.render_pair(rng)
        ys, xs = np.mgrid[0:48, 0:80].astype(np.float64)
        right_at, right_disp, _ = scene.render("right", xs - pair.disparity.astype(np.float64), ys)
        m = pair.nonoccluded
        assert m.mean() > 0.5
        np.testing.assert_allclose(right_at[m], pair.left[m], atol=1e-5)
        # The right view's own disparity at the matched point is the same surface's.
        np.testing.assert_allclose(right_disp[m], pair.disparity[m], atol=1e-3)
        # Occluded (in-frame) pixels: the right view sees something closer there.
        occ = ~m & (xs - pair.disparity >= 0)
        assert np.all(right_disp[occ] > pair.disparity[occ])


def _warp_right_to_left(right: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """left_hat[y, x] = right[y, x - d] with linear interpolation along x."""
    h, w = disp.shape
    xs = np.arange(w)[None, :] - disp
    x0 = np.clip(np.floor(xs).astype(int), 0, w - 1)
    x1 = np.clip(x0 + 1, 0, w - 1)
    f = (xs - np.floor(xs))[..., None]
    rows = np.arange(h)[:, None]
    return right[rows, x0] * (1 - f) + right[rows, x1] * f


def test_synthetic_integer_disparity_warp_is_bit_exact():
    cfg = SyntheticConfig(height=48, width=80, max_disp=20.0, photometric=False,
                          integer_disparity=True)
    pair = render_pair(3, cfg)
    assert np.array_equal(pair.disparity, np.round(pair.disparity))
    warped = _warp_right_to_left(pair.right, pair.disparity)
    m = pair.nonoccluded
    assert m.mean() > 0.5
    np.testing.assert_array_equal(warped[m], pair.left[m])
    assert np.abs(warped[~m] - pair.left[~m]).mean() > 0.01  # occlusions really differ


def test_synthetic_subpixel_warp_is_close_and_photometric_views_differ():
    cfg = SyntheticConfig(height=64, width=96, max_disp=24.0, photometric=False)
    pair = render_pair(5, cfg)
    warped = _warp_right_to_left(pair.right, pair.disparity)
    m = pair.nonoccluded
    err = np.abs(warped[m] - pair.left[m])
    # Only interpolation error of a smooth texture remains (fine octaves are 1.5 px).
    assert err.mean() < 0.02, err.mean()
    assert np.abs(warped[~m] - pair.left[~m]).mean() > 5 * err.mean()
    noisy = render_pair(5, SyntheticConfig(height=64, width=96, max_disp=24.0))
    np.testing.assert_array_equal(noisy.disparity, pair.disparity)
    assert np.abs(noisy.left - pair.left).mean() > 0.005  # photometric changes per view
    assert np.abs(noisy.right - noisy.left).mean() > 0.0


def test_synthetic_config_rejects_bad_values():
    with pytest.raises(ValueError, match="min_disp"):
        SyntheticConfig(min_disp=10, max_disp=5)
    with pytest.raises(ValueError, match="max_slant"):
        SyntheticConfig(max_slant=0.9)
