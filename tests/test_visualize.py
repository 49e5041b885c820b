"""Tests of gwcnet.inference.visualize: colour maps, colour bar and error maps."""

from __future__ import annotations

import numpy as np
import pytest

from gwcnet.data import io
from gwcnet.inference import visualize


def test_colorize_ends_and_monotone_luminance_halves():
    rgb = visualize.colorize(np.linspace(0, 1, 101))
    assert rgb.shape == (101, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[0], [48, 18, 59])
    np.testing.assert_array_equal(rgb[-1], [122, 4, 3])
    # Out-of-range and NaN inputs are clipped rather than wrapping around.
    np.testing.assert_array_equal(visualize.colorize(np.array([-5.0, 7.0, np.nan])),
                                  [rgb[0], rgb[-1], rgb[0]])


def test_colorize_disparity_invalid_black_and_range():
    disp = np.array([[0.0, 5.0], [10.0, np.inf]])
    valid = np.array([[True, True], [True, True]])
    rgb = visualize.colorize_disparity(disp, valid)
    np.testing.assert_array_equal(rgb[1, 1], [0, 0, 0])      # non-finite -> black
    np.testing.assert_array_equal(rgb[1, 0], visualize.colorize(np.array(1.0)))  # max -> top
    rgb = visualize.colorize_disparity(disp, np.array([[True, False], [True, True]]), vmax=20)
    np.testing.assert_array_equal(rgb[0, 1], [0, 0, 0])
    np.testing.assert_array_equal(rgb[1, 0], visualize.colorize(np.array(0.5)))


@pytest.mark.parametrize("shape", [(128, 128), (160, 96), (375, 1242)])
def test_disparity_image_has_colour_bar(shape):
    disp = np.random.default_rng(0).uniform(0, 80, size=shape)
    out = visualize.disparity_image(disp)
    assert out.dtype == np.uint8 and out.shape[0] == shape[0] and out.shape[1] > shape[1]
    np.testing.assert_array_equal(out[:, : shape[1]], visualize.colorize_disparity(disp))


def _white(pixels: np.ndarray) -> bool:
    return bool((pixels == 255).all())


@pytest.mark.parametrize("shape", [(1, 1), (8, 8), (24, 40), (5, 300), (300, 3), (1, 3000)])
def test_small_maps_are_enlarged_so_that_bar_and_legend_fit(shape):
    """The colour bar and the error legend need room for their labels: small maps are enlarged
    by a whole factor (pixels become blocks), and nothing is drawn across the borders."""
    rng = np.random.default_rng(0)
    disp = rng.uniform(0, 47, size=shape)
    out = visualize.disparity_image(disp)
    h, w = shape
    factor = min(-(-128 // h), visualize.MAX_ENLARGED_SIDE // max(h, w)) if h < 128 else 1
    assert out.shape[0] >= 128
    picture = visualize.colorize_disparity(disp).repeat(factor, 0).repeat(factor, 1)
    np.testing.assert_array_equal(out[:h * factor, :w * factor], picture)
    panel = out[:, w * factor:]
    colours = {tuple(c) for c in panel.reshape(-1, 3)}
    # The bar is drawn, from its bottom colour to its top colour, with many levels between.
    assert {tuple(visualize.colorize(np.array(v))) for v in (0.0, 1.0)} <= colours
    assert len({c for c in colours if len(set(c)) > 1}) >= 50
    # The labels end inside the panel: white bottom row and right column.
    assert _white(panel[-1]) and _white(panel[:, -1])

    err = visualize.error_image(disp + rng.uniform(-9, 9, size=shape), disp,
                                np.ones(shape, bool))
    legend = err[-30:]  # its label and caption rows
    # Only the last bin's box may touch the right border; no label or caption crosses it.
    assert {tuple(c) for c in legend[:, -1]} <= {(255, 255, 255),
                                                 tuple(visualize._ERROR_COLOURS[-1])}
    assert _white(legend[-1])
    present = {tuple(c) for c in err.reshape(-1, 3)}
    assert all(tuple(c) in present for c in visualize._ERROR_COLOURS)  # every bin has its box


@pytest.mark.parametrize("lo, hi, count, expected", [
    (0, 47, 5, [0, 10, 20, 30, 40]),
    (0, 192, 6, [0, 50, 100, 150]),
    (0, 0.3, 5, [0, 0.1, 0.2, 0.3]),
    (3, 7.5, 6, [3, 4, 5, 6, 7]),
    (0, 255.996, 6, [0, 50, 100, 150, 200, 250]),
])
def test_colour_bar_ticks_are_round_numbers(lo, hi, count, expected):
    ticks, decimals = visualize.nice_ticks(lo, hi, count)
    np.testing.assert_allclose(ticks, expected)
    assert decimals == (1 if hi < 1 else 0)


def test_constant_and_empty_maps_do_not_fail():
    visualize.disparity_image(np.full((20, 20), 3.0))
    out = visualize.disparity_image(np.zeros((20, 20)), np.zeros((20, 20), bool))
    assert (out[:, :20] == 0).all()


def test_error_image_bins():
    gt = np.array([[100.0, 100.0, 10.0, 10.0, 10.0, 50.0]])
    # Normalised error |e| / max(3, 5% gt): 0, 0.8 (5 px is a D1 inlier at 100), 1.1, 20, -, 0.
    pred = gt + np.array([[0.0, 4.0, 3.3, 60.0, 0.0, 0.0]])
    valid = np.array([[True, True, True, True, False, True]])
    rgb = visualize.error_image(pred, gt, valid, legend=False)
    colours = visualize._ERROR_COLOURS
    np.testing.assert_array_equal(rgb[0, 0], colours[0])
    np.testing.assert_array_equal(rgb[0, 1], colours[4])   # (1/2, 1]: last inlier bin
    np.testing.assert_array_equal(rgb[0, 2], colours[5])   # (1, 2]: first outlier bin
    np.testing.assert_array_equal(rgb[0, 3], colours[9])   # > 16
    np.testing.assert_array_equal(rgb[0, 4], [0, 0, 0])    # invalid
    with_legend = visualize.error_image(pred, gt, valid)
    factor = with_legend.shape[1] // 6  # enlarged: 6 px are too narrow for the legend
    assert with_legend.shape[1] == 6 * factor and with_legend.shape[0] > factor
    np.testing.assert_array_equal(with_legend[:factor], rgb.repeat(factor, 0).repeat(factor, 1))


def test_error_image_nonfinite_gt_is_black():
    rgb = visualize.error_image(np.ones((1, 2)), np.array([[np.inf, 1.0]]),
                                np.ones((1, 2), bool), legend=False)
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 1], visualize._ERROR_COLOURS[0])


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        visualize.colorize_disparity(np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="valid has shape"):
        visualize.colorize_disparity(np.zeros((2, 2)), np.zeros((3, 2), bool))
    with pytest.raises(ValueError, match="gt has shape"):
        visualize.error_image(np.zeros((2, 2)), np.zeros((2, 3)), np.ones((2, 2), bool))


def test_writers_produce_pngs(tmp_path):
    disp = np.random.default_rng(1).uniform(0, 30, size=(40, 50))
    visualize.write_disparity_image(tmp_path / "d.png", disp)
    visualize.write_error_image(tmp_path / "e.png", disp + 1, disp, np.ones_like(disp, bool))
    np.testing.assert_array_equal(io.read_image(tmp_path / "d.png"),
                                  visualize.disparity_image(disp))
    np.testing.assert_array_equal(io.read_image(tmp_path / "e.png"),
                                  visualize.error_image(disp + 1, disp, np.ones_like(disp, bool)))
