"""Depth, points and their files: calibration files (Middlebury calib.txt, KITTI
calib_cam_to_cam.txt) from the formats' documented examples, planes at known depths
reconstructed from their exact disparity, invalid pixels, PLY round trips, the confidence
masks and the point-cloud picture.  numpy and the tiny stand-in models only: seconds on a CPU.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from plyfile import PlyData
from torch import nn

import gwcnet
from data_trees import MIDDLEBURY_CALIB_SAMPLE
from gwcnet.data import io
from gwcnet.data.calib import Calibration, read_calibration
from gwcnet.data.io import CalibFileError
from gwcnet.inference import confidence, depth as depth_mod, pointcloud

# KITTI raw data, 2011_09_26/calib_cam_to_cam.txt (the devkit's layout: calib_time, corner_dist,
# then S, K, D, R, T, S_rect, R_rect, P_rect of cameras 00 to 03); cameras 00 and 01 shortened
# to their rectified projections, which this reader does not use.
KITTI_CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_02: 1.392000e+03 5.120000e+02
K_02: 9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_02: -3.691481e-01 1.968681e-01 1.353473e-03 5.677587e-04 -6.770705e-02
R_02: 9.999758e-01 -5.267463e-03 -4.552439e-03 5.251945e-03 9.999804e-01 -3.413835e-03 4.570332e-03 3.389843e-03 9.999838e-01
T_02: 5.956621e-02 2.900141e-04 2.577209e-03
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_03: 1.392000e+03 5.120000e+02
K_03: 9.037596e+02 0.000000e+00 6.957519e+02 0.000000e+00 9.019653e+02 2.242509e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_03: -3.639558e-01 1.788651e-01 6.029694e-04 -3.922424e-04 -5.382460e-02
R_03: 9.995599e-01 1.699522e-02 -2.431313e-02 -1.704422e-02 9.998531e-01 -1.809756e-03 2.427880e-02 2.223358e-03 9.997028e-01
T_03: -4.731050e-01 5.551470e-03 -5.250882e-03
S_rect_03: 1.242000e+03 3.750000e+02
R_rect_03: 9.998321e-01 -7.193136e-03 1.685599e-02 7.232804e-03 9.999712e-01 -2.293585e-03 -1.683901e-02 2.415116e-03 9.998553e-01
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""  # noqa: E501 - KITTI's lines as they are

# KITTI object / odometry layout: P0..P3, R0_rect, Tr_velo_to_cam (the same drive's numbers).
KITTI_OBJECT = """P0: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P1: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P2: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P3: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
"""  # noqa: E501 - KITTI's lines as they are

KITTI_BASELINE = (4.485728e+01 + 3.395242e+02) / 7.215377e+02  # 0.5327 m


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------ calibration

def test_middlebury_sample_calib(tmp_path):
    calib = read_calibration(_write(tmp_path, "calib.txt", MIDDLEBURY_CALIB_SAMPLE))
    assert (calib.focal, calib.cx, calib.cy) == (3997.684, 1176.728, 1011.728)
    assert (calib.doffs, calib.baseline, calib.unit) == (131.111, 193.001, "mm")
    assert (calib.width, calib.height) == (2964, 1988)
    # Middlebury's formula: Z = baseline * f / (d + doffs), in mm.
    assert calib.depth_of(100.0) == pytest.approx(193.001 * 3997.684 / 231.111)
    # The test pairs' files hold only the first 7 lines.
    short = "\n".join(MIDDLEBURY_CALIB_SAMPLE.splitlines()[:7]) + "\n"
    assert read_calibration(_write(tmp_path, "short.txt", short)) == calib.__class__(
        **{**calib.to_dict(), "source": str(tmp_path / "short.txt")})


@pytest.mark.parametrize("text", [KITTI_CAM_TO_CAM, KITTI_OBJECT])
def test_kitti_calib(tmp_path, text):
    calib = read_calibration(_write(tmp_path, "calib_cam_to_cam.txt", text))
    assert calib.focal == 721.5377 and (calib.cx, calib.cy) == (609.5593, 172.854)
    assert calib.baseline == pytest.approx(KITTI_BASELINE, rel=1e-12)
    assert calib.baseline == pytest.approx(0.5327, abs=1e-4)  # KITTI's ~0.54 m stereo rig
    assert calib.doffs == 0.0 and calib.unit == "m"
    size = (1242, 375) if text is KITTI_CAM_TO_CAM else (None, None)
    assert (calib.width, calib.height) == size


def _replace(text, old, new):
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize("text, message", [
    (_replace(MIDDLEBURY_CALIB_SAMPLE, "baseline=193.001\n", ""), "missing required keys ['baseline']"),
    (_replace(MIDDLEBURY_CALIB_SAMPLE, "doffs=131.111", "doffs=13.1"),
     "doffs=13.1 but cam1's cx - cam0's cx is 131.111"),
    (_replace(MIDDLEBURY_CALIB_SAMPLE, "cam1=[3997.684 0 1307.839; 0 3997.684",
              "cam1=[3990 0 1307.839; 0 3990"), "different focal lengths"),
    (_replace(MIDDLEBURY_CALIB_SAMPLE, "0 3997.684 1011.728; 0 0 1]\ncam1",
              "0 3997.684 1011.728; 0 1 1]\ncam1"), "cam0 must be [f 0 cx; 0 f cy; 0 0 1]"),
    (_replace(MIDDLEBURY_CALIB_SAMPLE, "baseline=193.001", "baseline=-193.001"), "baseline=-193.001"),
    (_replace(MIDDLEBURY_CALIB_SAMPLE, "baseline=193.001", "baseline=far"),
     "baseline must be a number, got 'far'"),
    ("\n".join(line for line in KITTI_CAM_TO_CAM.splitlines()
               if not line.startswith("P_rect_03")), "missing P_rect_03"),
    (_replace(KITTI_CAM_TO_CAM, "-3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 "
              "0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03",
              "-3.395242e+02 0.000000e+00"), "P_rect_03 must be 12 finite numbers, got 5"),
    (_replace(KITTI_OBJECT, "P3: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02",
              "P3: 7.215377e+02 0.000000e+00 6.095593e+02 3.395242e+02"),
     "the right camera must lie to the right of the left one"),
    (_replace(KITTI_OBJECT, "P3: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 "
              "0.000000e+00 7.215377e+02 1.728540e+02",
              "P3: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 "
              "0.000000e+00 7.215377e+02 1.828540e+02"), "different cy"),
    (_replace(KITTI_CAM_TO_CAM, "S_rect_02: 1.242000e+03 3.750000e+02",
              "S_rect_02: 1.242500e+03 3.750000e+02"), "S_rect_02 must be a width and a height"),
    ("width=3\nheight=4\n", "neither a Middlebury calib.txt"),
    ("P_rect_02 7 0 6\n", "neither a Middlebury calib.txt"),
])
def test_bad_calibration_files(tmp_path, text, message):
    path = _write(tmp_path, "bad.txt", text)
    with pytest.raises(CalibFileError) as info:
        read_calibration(path)
    line = str(info.value)
    assert line.startswith(f"{path}: ") and message in line and "\n" not in line


def test_calibration_file_kinds_and_fields(tmp_path):
    (tmp_path / "folder").mkdir()
    with pytest.raises(CalibFileError, match="is a folder"):
        read_calibration(tmp_path / "folder")
    (tmp_path / "binary").write_bytes(b"\xff\xfe\x00\x89PNG")
    with pytest.raises(CalibFileError, match="not a text file"):
        read_calibration(tmp_path / "binary")
    with pytest.raises(FileNotFoundError):
        read_calibration(tmp_path / "absent.txt")
    for bad, message in [({"focal": 0.0}, "focal length"), ({"baseline": -1.0}, "baseline"),
                         ({"cx": math.inf}, "cx must be a finite"), ({"unit": "ft"}, "unit")]:
        with pytest.raises(ValueError, match=message):
            Calibration(**{"focal": 100.0, "baseline": 0.5, **bad})
    calib = Calibration(100.0, 0.5, width=40, height=24, source="x")
    calib.check_size(24, 40, "img")
    with pytest.raises(ValueError, match="x is for 40x24 images but img is 41x24"):
        calib.check_size(24, 41, "img")
    assert Calibration(100.0, 0.5).principal_point(24, 40) == (19.5, 11.5)


# ------------------------------------------------------------------------- planes and depth

CALIB = Calibration(focal=500.0, baseline=0.12, cx=31.3, cy=20.7, doffs=1.5, unit="m")


def _planes(h=48, w=64, calib=CALIB):
    """Exact depth, points and disparity of a scene of three planes seen by the left camera:
    a wall at 6 m, a box face at 2.5 m (a rectangle in the middle) and a floor rising from the
    bottom rows (y = 1.2 m below the camera)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    cx, cy = calib.principal_point(h, w)
    rays = np.stack([(u - cx) / calib.focal, (v - cy) / calib.focal, np.ones_like(u)], -1)
    z = np.full((h, w), 6.0)
    box = (slice(h // 4, h // 2), slice(w // 3, 2 * w // 3))
    z[box] = 2.5
    floor_z = np.divide(1.2, rays[..., 1], out=np.full((h, w), np.inf), where=rays[..., 1] > 0)
    z = np.minimum(z, floor_z)
    points = rays * z[..., None]
    disparity = calib.baseline * calib.focal / z - calib.doffs
    return z, points, disparity.astype(np.float32)


def test_planes_at_known_depths_from_exact_disparity():
    z, points, disp = _planes()
    depth, valid = depth_mod.depth_from_disparity(disp, CALIB)
    assert valid.all() and depth.dtype == np.float32
    assert np.abs(depth / z - 1).max() < 1e-2  # the target; float32 gives ~1e-6
    assert np.abs(depth / z - 1).max() < 1e-5
    assert set(np.round(depth[:6].ravel(), 3)) == {6.0}  # the wall, above the box
    pts = depth_mod.points_from_depth(depth, CALIB, valid)
    assert pts.shape == (z.size, 3) and pts.dtype == np.float32
    np.testing.assert_allclose(pts, points.reshape(-1, 3), rtol=1e-5, atol=1e-6)
    floor = pts[:, 2] < 6.0 - 1e-3
    floor &= ~np.isclose(pts[:, 2], 2.5, atol=1e-4)
    np.testing.assert_allclose(pts[floor, 1], 1.2, rtol=1e-5)  # the floor is flat
    # Torch in, torch out, the same numbers.
    d_t, v_t = depth_mod.depth_from_disparity(torch.from_numpy(disp), CALIB)
    assert isinstance(d_t, torch.Tensor) and v_t.dtype == torch.bool
    np.testing.assert_array_equal(d_t.numpy(), depth)


class PlaneModel(nn.Module):
    """Returns the exact disparity of :func:`_planes` wherever the pair sits in the padded
    input (bottom-left, as gwcnet pads): a network with perfect disparity."""

    def __init__(self, disp):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(()))
        self.disp = torch.from_numpy(disp)

    def forward(self, left, right):
        out = torch.zeros(left.shape[0], *left.shape[2:])
        h, w = self.disp.shape
        out[:, -h:, :w] = self.disp
        return [out]


def test_predictor_reconstructs_the_planes_within_one_percent():
    z, points, disp = _planes(h=45, w=61)
    image = np.random.default_rng(0).integers(0, 256, (45, 61, 3), dtype=np.uint8)
    predictor = gwcnet.StereoPredictor(PlaneModel(disp), device="cpu", calibration=CALIB)
    result = predictor(image, image)
    assert result.entropy is None  # the stand-in has no entropy
    assert np.abs(result.depth / z - 1).max() < 1e-2
    np.testing.assert_allclose(result.points, points.reshape(-1, 3), rtol=1e-2, atol=1e-3)
    np.testing.assert_array_equal(result.colors, image.reshape(-1, 3))


def test_invalid_pixels_are_never_points(tmp_path):
    disp = np.full((4, 5), 10.0, np.float32)
    doffs_calib = Calibration(focal=100.0, baseline=0.5, doffs=0.0)
    disp[0, 0] = 0.0  # infinitely far: d + doffs = 0
    disp[0, 1] = -3.0  # behind the camera
    disp[0, 2] = np.nan
    disp[0, 3] = np.inf
    disp[0, 4] = 1e-30  # finite disparity, depth beyond float32
    disp[1, 0] = 0.5  # 100 m: beyond max_depth
    mask = np.ones((4, 5), bool)
    mask[1, 1] = False  # masked by confidence
    depth, valid = depth_mod.depth_from_disparity(disp, doffs_calib, mask, max_depth=50.0)
    expected = np.ones((4, 5), bool)
    expected[0, :] = False
    expected[1, :2] = False
    np.testing.assert_array_equal(valid, expected)
    assert np.isnan(depth[~valid]).all() and np.allclose(depth[valid], 5.0)
    pts = depth_mod.points_from_depth(depth, doffs_calib, valid)
    assert len(pts) == expected.sum() and np.isfinite(pts).all()
    png = depth_mod.depth_png_values(depth, doffs_calib)
    assert (png[~valid] == 0).all() and (png[valid] == 5000).all()
    paths = depth_mod.write_depth(tmp_path, "x", depth, valid, doffs_calib)
    assert [p.name for p in paths] == ["x_depth.pfm", "x_depth.png", "x_depth_color.png"]
    back = io.read_pfm(paths[0])
    np.testing.assert_array_equal(np.isnan(back), ~valid)
    kitti_style, known = io.read_kitti_disparity(paths[1])  # any 16-bit PNG reads this way
    np.testing.assert_array_equal(known, valid)
    np.testing.assert_array_equal((kitti_style * 256).astype(np.uint16), png)
    with pytest.raises(ValueError, match="points must be finite"):
        pointcloud.write_ply(tmp_path / "x.ply", np.array([[0, 0, np.inf]], np.float32))


def test_depth_png_in_millimetres():
    calib = Calibration(focal=1.0, baseline=1.0, unit="m")
    depth = np.array([[0.0004, 0.0016, 1.2344, 65.535, 65.536, np.nan]], np.float32)
    np.testing.assert_array_equal(depth_mod.depth_png_values(depth, calib),
                                  [[1, 2, 1234, 65535, 0, 0]])
    mm = Calibration(focal=1.0, baseline=1.0, unit="mm")
    np.testing.assert_array_equal(depth_mod.depth_png_values(np.array([[2.6]]), mm), [[3]])


# --------------------------------------------------------------------------------------- PLY

def test_ply_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(257, 3)).astype(np.float32)
    cols = rng.integers(0, 256, (257, 3), dtype=np.uint8)
    path = pointcloud.write_ply(tmp_path / "c.ply", pts, cols, comments=["unit m"])
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\ncomment unit m")
    ply = PlyData.read(str(path))
    vertex = ply["vertex"]
    assert vertex.count == 257 and "unit m" in ply.comments
    np.testing.assert_array_equal(np.stack([vertex[k] for k in "xyz"], 1), pts)
    np.testing.assert_array_equal(np.stack([vertex[k] for k in ("red", "green", "blue")], 1),
                                  cols)
    assert [p.name for p in vertex.properties] == ["x", "y", "z", "red", "green", "blue"]
    assert not list(tmp_path.glob(".*.tmp"))
    pointcloud.write_ply(tmp_path / "bare.ply", pts[:0])  # an empty cloud is a valid file
    assert PlyData.read(str(tmp_path / "bare.ply"))["vertex"].count == 0
    with pytest.raises(ValueError, match=r"colors must be uint8"):
        pointcloud.write_ply(tmp_path / "x.ply", pts, cols[:3])


# ------------------------------------------------------------------------------- confidence

def test_entropy_mask_and_threshold():
    entropy = np.arange(100, dtype=np.float32).reshape(10, 10)
    entropy[0, 0] = np.nan
    mask = confidence.entropy_mask(entropy, keep=0.8)
    assert mask.sum() == round(0.8 * 99) and not mask[0, 0] and mask[1, 0] and not mask[9, 9]
    np.testing.assert_array_equal(confidence.entropy_mask(entropy, max_entropy=10.0),
                                  np.isfinite(entropy) & (entropy <= 10))
    assert confidence.entropy_mask(entropy).sum() == 99
    assert confidence.entropy_threshold(entropy, 1.0) == 99.0
    with pytest.raises(ValueError, match="not both"):
        confidence.entropy_mask(entropy, max_entropy=1.0, keep=0.5)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        confidence.entropy_threshold(entropy, 0.0)


def test_left_right_consistency():
    # A plane at disparity 4: the right view's disparity is 4 too; left pixels x < 4 see
    # nothing in the right view.
    h, w = 3, 12
    left = np.full((h, w), 4.0, np.float32)
    right = np.full((h, w), 4.0, np.float32)
    left[1, 7] = 6.5  # a mismatch
    right[2, 5] = 5.2  # seen by left pixel (2, 9): off by 1.2 px
    ok = confidence.left_right_consistency(left, right, threshold=1.0)
    expected = np.ones((h, w), bool)
    expected[:, :4] = False
    expected[1, 7] = False
    expected[2, 9] = False
    np.testing.assert_array_equal(ok, expected)
    assert confidence.left_right_consistency(left, right, threshold=1.5)[2, 9]
    # Between pixels: the right disparity is interpolated.
    left2 = np.full((1, 8), 2.5, np.float32)
    right2 = np.array([[0, 0, 0, 2, 3, 0, 0, 0]], np.float32)
    assert confidence.left_right_consistency(left2, right2, 0.01)[0, 6]  # reads 2.5 at x=3.5


def test_keep_ratio_curve():
    error = np.array([5.0, 1.0, 3.0, 0.0, 9.0])
    score = np.array([0.4, 0.1, 0.3, 0.2, 0.5])
    rows = confidence.keep_ratio_curve(error, score, [1.0, 0.6, 0.2])
    assert [r["pixels"] for r in rows] == [5, 3, 1]
    assert [r["epe"] for r in rows] == pytest.approx([18 / 5, 4 / 3, 1.0])
    assert rows[0]["bad2"] == pytest.approx(3 / 5) and rows[2]["threshold"] == pytest.approx(0.1)
    rejected = np.array([False, True, False, False, False])  # ranked last whatever its score
    rows = confidence.keep_ratio_curve(error, score, [0.4], rejected)
    assert rows[0]["epe"] == pytest.approx(1.5)  # errors 0 and 3


# ------------------------------------------------------------------------------ the picture

def test_render_point_cloud_views_and_z_buffer():
    # A fronto-parallel plane with a horizontal colour ramp, seen from its own camera (yaw =
    # pitch = 0): red grows from left to right, as in the image.
    h, w = 30, 40
    v, u = np.mgrid[0:h, 0:w]
    calib = Calibration(focal=50.0, baseline=0.1)
    depth = np.full((h, w), 2.0, np.float32)
    pts = depth_mod.points_from_depth(depth, calib)
    cols = np.stack([u * 6, np.full_like(u, 100), v * 8], -1).astype(np.uint8).reshape(-1, 3)
    picture = pointcloud.render_point_cloud(pts, cols, (h, w), yaw=0.0, pitch=0.0)
    assert picture.shape == (h, w, 3) and picture.dtype == np.uint8
    row = picture[h // 2, 5:-5, 0].astype(int)
    assert (np.diff(row) >= 0).all() and row[-1] > row[0] + 100
    column = picture[5:-5, w // 2, 2].astype(int)
    assert (np.diff(column) >= 0).all()
    # Two points on one ray: the nearer one is drawn.
    near_far = np.array([[0, 0, 1.0], [0, 0, 2.0], [0.5, 0.5, 2.0], [-0.5, -0.5, 2.0]])
    colours = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [0, 0, 255]], np.uint8)
    pic = pointcloud.render_point_cloud(near_far, colours, (21, 21), yaw=0.0, pitch=0.0, splat=1)
    drawn = {tuple(c) for c in pic.reshape(-1, 3)}
    assert (255, 0, 0) in drawn and (0, 255, 0) not in drawn
    # Another viewpoint still frames the cloud; no point at all gives a blank picture.
    side = pointcloud.render_point_cloud(pts, cols, (h, w))
    assert (side != 255).any(axis=2).mean() > 0.2
    blank = pointcloud.render_point_cloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), (4, 5))
    assert (blank == 255).all()
