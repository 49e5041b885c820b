"""The procedural stereo generator (gwcnet.data.synthetic): a pair as a function of its seed,
disparity range, occlusions, exact sub-pixel and integer warps, the fast grid renderer against
the exact point renderer, geometry with floors and thin structures, textures
(photographs, textureless, lattices) and the per-view camera.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gwcnet.data import skimage_data
from gwcnet.data import synthetic
from gwcnet.data.synthetic import (NATURAL_IMAGES, SyntheticConfig, SyntheticScene, _camera,
                                   _Texture, render_pair)

SMALL = SyntheticConfig(height=48, width=80, min_disp=1.0, max_disp=20.0)


@pytest.mark.parametrize("seed,other", [(7, 8), ([3, 17, 0], [3, 18, 0])], ids=["int", "list"])
def test_a_seed_gives_the_same_bytes_and_another_seed_another_scene(seed, other):
    """An int seed, or [seed, index, split] as the data sets pass it."""
    a, b, c = render_pair(seed, SMALL), render_pair(seed, SMALL), render_pair(other, SMALL)
    for field in ("left", "right", "disparity", "nonoccluded"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
    assert not np.array_equal(a.left, c.left) and not np.array_equal(a.disparity, c.disparity)
    assert a.left.shape == a.right.shape == (48, 80, 3)
    assert a.left.dtype == a.right.dtype == a.disparity.dtype == np.float32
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


def test_synthetic_subpixel_warp_is_close_where_visible_and_far_where_occluded():
    cfg = SyntheticConfig(height=64, width=96, max_disp=24.0, photometric=False)
    pair = render_pair(5, cfg)
    warped = _warp_right_to_left(pair.right, pair.disparity)
    m = pair.nonoccluded
    err = np.abs(warped[m] - pair.left[m])
    # Only interpolation error of a smooth texture remains (fine octaves are 1.5 px).
    assert err.mean() < 0.02, err.mean()
    assert np.abs(warped[~m] - pair.left[~m]).mean() > 5 * err.mean()


# Everything on: floors, many thin structures, slanted shapes.
BUSY = SyntheticConfig(height=64, width=112, min_disp=1.0, max_disp=32.0, max_thin=10,
                       floor_prob=1.0, slant_prob=0.8, photometric=False)


def _grid(cfg):
    ys, xs = np.mgrid[0:cfg.height, 0:cfg.width].astype(np.float64)
    return xs, ys


@pytest.mark.parametrize("seed", range(6))
def test_grid_renderer_equals_the_exact_point_renderer(seed):
    """render_pair (windowed z-buffers, texels once per layer) gives exactly what render() and
    visible() give at the pixel centres."""
    rng = np.random.default_rng(seed)
    scene = SyntheticScene(rng, BUSY)
    pair = scene.render_pair(rng)
    xs, ys = _grid(BUSY)
    left, disp, left_id = scene.render("left", xs, ys)
    right, _, _ = scene.render("right", xs, ys)
    np.testing.assert_array_equal(pair.left, left)
    np.testing.assert_array_equal(pair.right, right)
    np.testing.assert_array_equal(pair.disparity, disp.astype(np.float32))
    _, seen, _ = scene.visible("right", xs - disp, ys)
    np.testing.assert_array_equal(pair.nonoccluded, (seen == left_id) & (xs - disp >= 0))


@pytest.mark.parametrize("seed", range(4))
def test_right_view_matches_left_on_visible_points_with_floors_and_thin_structures(seed):
    rng = np.random.default_rng(100 + seed)
    scene = SyntheticScene(rng, BUSY)
    pair = scene.render_pair(rng)
    xs, ys = _grid(BUSY)
    disp, _, _ = scene.visible("left", xs, ys)  # float64: the exact matching point
    right_at, right_disp, _ = scene.render("right", xs - disp, ys)
    m = pair.nonoccluded
    assert 0.3 < m.mean() < 1.0
    np.testing.assert_allclose(right_at[m], pair.left[m], atol=1e-5)
    np.testing.assert_allclose(right_disp[m], disp[m], atol=1e-6)
    occ = ~m & (xs - disp >= 0)
    assert occ.any() and np.all(right_disp[occ] > disp[occ])


def test_floor_disparity_grows_down_the_image_and_stays_in_range():
    found = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        scene = SyntheticScene(rng, BUSY)
        pair = scene.render_pair(rng)
        floor = scene.layers[1]
        assert floor.shape is None and floor.gy > 0
        _, ids, _ = scene.visible("left", *_grid(BUSY))
        on_floor = ids == 1
        if on_floor.sum() < 50:
            continue
        found += 1
        both = on_floor[1:] & on_floor[:-1]
        assert np.all(np.diff(pair.disparity, axis=0)[both] > 0)
        assert pair.disparity.min() >= BUSY.min_disp - 1e-4
        assert pair.disparity.max() <= BUSY.max_disp + 1e-4
    assert found >= 3


def test_thin_structures_are_thin_and_grilles_have_gaps():
    kinds = set()
    for seed in range(10):
        rng = np.random.default_rng(seed)
        scene = SyntheticScene(rng, BUSY)
        _, ids, _ = scene.visible("left", *_grid(BUSY))
        xs, ys = _grid(BUSY)
        for i, layer in enumerate(scene.layers):
            shape = layer.shape
            if shape is None:
                continue
            kinds.add(shape.kind)
            if shape.kind == "bar" and (ids == i).any():
                # Every pixel of a bar lies within its half-width of the axis: 1-6 px wide.
                v = -shape.sin * (xs - shape.cx) + shape.cos * (ys - shape.cy)
                assert np.abs(v[ids == i]).max() <= shape.rb + 1e-9 and shape.rb <= 3.0
            if shape.kind == "grille":
                # In its own frame a grille is slats along one axis (a mesh: along both), so it
                # covers its rectangle partly: the rest is see-through.
                u1 = np.linspace(-shape.ra, shape.ra, 400)
                w1 = np.linspace(-shape.rb, shape.rb, 400)
                u, w = np.meshgrid(u1, w1)
                x = shape.cx + shape.cos * u - shape.sin * w
                y = shape.cy + shape.sin * u + shape.cos * w
                cover = shape.contains(x, y).mean()
                fu = (np.mod(u1 / shape.period + shape.phase, 1.0) < shape.duty).mean()
                fw = (np.mod(w1 / shape.period + shape.phase, 1.0) < shape.duty).mean()
                expected = 1 - (1 - fu) * (1 - fw) if shape.mesh else fu
                assert 0.0 < cover < 1.0 and abs(cover - expected) < 0.01
    assert {"bar", "arc", "grille"} <= kinds and {"ellipse", "polygon", "rectangle"} <= kinds


def test_natural_pool_has_no_stereo_pair_and_halving_levels():
    assert "stereo_motorcycle" not in NATURAL_IMAGES
    pool = synthetic._natural_pool()
    assert len(pool) == len(NATURAL_IMAGES)
    for levels in pool:
        assert max(levels[0].shape[:2]) <= 768 and levels[0].shape[2] in (1, 3)
        for fine, coarse in zip(levels, levels[1:]):
            assert coarse.shape[0] == fine.shape[0] // 2 and coarse.dtype == np.float32


def test_natural_images_are_read_from_the_files_or_a_copied_folder(tmp_path, monkeypatch):
    skdata = pytest.importorskip("skimage.data")
    monkeypatch.delenv(skimage_data.DATA_ENV, raising=False)
    pool = synthetic._natural_pool()
    for name, levels in zip(NATURAL_IMAGES, pool):
        original = np.asarray(getattr(skdata, name)())
        assert original.dtype == np.uint8
        if max(original.shape[:2]) <= 768:  # the larger ones are box-filtered down
            np.testing.assert_array_equal(
                np.round(levels[0] * 255).astype(np.uint8),
                original[..., None] if original.ndim == 2 else original[..., :3])
    # `python -m gwcnet.data.skimage_data DIR` copies them (and the Motorcycle pair); the same pool.
    assert skimage_data.main([str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [*skimage_data.NATURAL_FILES.values(), *skimage_data.MOTORCYCLE_FILES])
    monkeypatch.setenv(skimage_data.DATA_ENV, str(tmp_path))
    monkeypatch.setattr(synthetic, "_POOL", None)
    again = synthetic._natural_pool()
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(pool, again))
    # A missing one is named, with the way out.
    (tmp_path / "brick.png").unlink()
    monkeypatch.setattr(synthetic, "_POOL", None)
    cfg = SyntheticConfig(height=32, width=64, max_disp=8.0, natural_prob=1.0, flat_prob=0.0)
    with pytest.raises(RuntimeError, match="'brick' image .*brick.png is missing.*natural_prob=0"):
        render_pair(0, cfg)
    # Without photographs, no file is needed.
    render_pair(0, SyntheticConfig(height=32, width=64, max_disp=8.0, natural_prob=0.0))


def test_data_folder_errors(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(skimage_data.DATA_ENV, raising=False)
    monkeypatch.setattr(skimage_data.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(FileNotFoundError, match="scikit-image is not installed and "
                                                "\\$GWCNET_SKIMAGE_DATA is not set"):
        skimage_data.data_dir()
    assert skimage_data.main([str(tmp_path / "copy")]) == 2
    err = capsys.readouterr().err
    assert "gwcnet.data.skimage_data: error: scikit-image is not installed" in err


@pytest.mark.parametrize("kind,natural,flat", [("natural", 1.0, 0.0), ("flat", 0.0, 1.0),
                                               ("noise", 0.0, 0.0)])
def test_texels_are_pointwise_and_in_range(kind, natural, flat):
    cfg = SyntheticConfig(natural_prob=natural, flat_prob=flat)
    for seed in range(5):
        tex = _Texture(np.random.default_rng(seed), (-1.0, -1.0, 300.0, 200.0), cfg)
        assert tex.kind == kind
        whole = tex.texels(0, 0, 120, 80)
        assert whole.dtype == np.float32 and 0.0 <= whole.min() and whole.max() <= 1.0
        # Any window gives the same texels where it overlaps (render_pair relies on it).
        np.testing.assert_array_equal(tex.texels(37, 21, 90, 60), whole[21:61, 37:91])
        # T reads the texels exactly at integer points and interpolates between them.
        np.testing.assert_array_equal(tex(np.array([40.0, 41.0]), np.array([30.0, 30.0])),
                                      whole[30, 40:42])
        mid = tex(np.array([40.5]), np.array([30.0]))[0]
        np.testing.assert_allclose(mid, 0.5 * (whole[30, 40] + whole[30, 41]), atol=1e-6)
        if kind == "flat" and tex.pattern is None:
            # Textureless: a gentle shading ramp only.
            assert np.abs(np.diff(whole, axis=1)).max() < 2e-3
            assert np.abs(np.diff(whole, axis=0)).max() < 2e-3


def test_textures_vary_in_kind_at_the_default_mix():
    kinds = [_Texture(np.random.default_rng(s), (0.0, 0.0, 64.0, 64.0), SyntheticConfig()).kind
             for s in range(200)]
    share = {k: kinds.count(k) / len(kinds) for k in ("natural", "flat", "noise")}
    assert 0.5 < share["natural"] < 0.7 and 0.05 < share["flat"] < 0.2 and share["noise"] > 0.2


def test_camera_off_keeps_a_flat_image_flat_and_on_adds_noise_vignetting_quantisation():
    flat = np.full((48, 64, 3), 0.5, np.float32)
    shading = np.ones((48, 64), np.float32)
    off = SyntheticConfig(noise_std=0.0, max_blur=0.0, vignetting=0.0)
    out = _camera(np.random.default_rng(0), flat.copy(), shading, off)
    assert np.ptp(out.reshape(-1, 3), axis=0).max() == 0.0  # gain, offset, gamma: uniform
    np.testing.assert_array_equal(out * 255, np.round(out * 255))  # 8-bit values
    vignetted = SyntheticConfig(noise_std=0.0, max_blur=0.0, vignetting=0.9)
    darker = []
    for seed in range(4):
        v = _camera(np.random.default_rng(seed), flat.copy(), shading, vignetted)
        darker.append(v[0, 0].mean() < v[24, 32].mean())
    assert all(darker)
    noisy = _camera(np.random.default_rng(1), flat.copy(), shading,
                    SyntheticConfig(noise_std=0.05, max_blur=0.0, vignetting=0.0))
    assert noisy.std() > 0.003


def test_photometric_effects_leave_geometry_alone_and_differ_per_view():
    cfg = SyntheticConfig(height=64, width=128, max_disp=48.0)
    clean = render_pair(11, SyntheticConfig(height=64, width=128, max_disp=48.0,
                                            photometric=False))
    real = render_pair(11, cfg)
    np.testing.assert_array_equal(real.disparity, clean.disparity)
    np.testing.assert_array_equal(real.nonoccluded, clean.nonoccluded)
    np.testing.assert_array_equal(real.left * 255, np.round(real.left * 255))
    assert np.abs(real.left - clean.left).mean() > 0.005
    # Each view has its own exposure: their brightness ratio is not the scene's.
    ratio_clean = clean.left.mean() / clean.right.mean()
    ratio_real = real.left.mean() / real.right.mean()
    assert abs(ratio_real - ratio_clean) > 1e-3


def test_scenes_span_near_and_far_parts_of_the_range():
    cfg = SyntheticConfig(height=48, width=96, max_disp=60.0, photometric=False)
    tops = [render_pair(s, cfg).disparity.max() for s in range(24)]
    assert min(tops) < 0.6 * cfg.max_disp and max(tops) > 0.8 * cfg.max_disp
    assert all(t <= cfg.max_disp + 1e-4 for t in tops)


def test_config_rejects_values_out_of_range():
    with pytest.raises(ValueError, match="min_disp"):
        SyntheticConfig(min_disp=10, max_disp=5)
    with pytest.raises(ValueError, match="max_slant"):
        SyntheticConfig(max_slant=0.9)
    with pytest.raises(ValueError, match="max_thin"):
        SyntheticConfig(max_thin=-1)
    with pytest.raises(ValueError, match="min_range"):
        SyntheticConfig(min_range=0.0)
    with pytest.raises(ValueError, match="floor_prob"):
        SyntheticConfig(floor_prob=1.5)
    with pytest.raises(ValueError, match="natural_prob \\+ flat_prob"):
        SyntheticConfig(natural_prob=0.7, flat_prob=0.5)
    with pytest.raises(ValueError, match="vignetting"):
        SyntheticConfig(vignetting=1.0)
    with pytest.raises(ValueError, match="noise_std"):
        SyntheticConfig(noise_std=-0.1)
    assert math.isclose(SyntheticConfig().natural_prob + SyntheticConfig().flat_prob, 0.72)
