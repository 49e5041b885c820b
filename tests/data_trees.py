"""Fake data set trees (Scene Flow, KITTI 2012/2015, Middlebury) for the data set, list and
evaluation tests, written in the real formats with gwcnet.data.io's writers; images are small
synthetic pairs so that the content is meaningful."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gwcnet.data import io as gio
from gwcnet.data.lists import _KITTI_LAYOUT
from gwcnet.data.synthetic import SyntheticConfig, render_pair


def _pair(seed: int, h: int = 32, w: int = 48):
    pair = render_pair(seed, SyntheticConfig(height=h, width=w, max_disp=12.0))
    to8 = lambda a: np.round(a * 255).astype(np.uint8)  # noqa: E731
    return to8(pair.left), to8(pair.right), pair.disparity


def make_sceneflow_tree(root: Path, pass_: str = "finalpass") -> dict[str, list[str]]:
    """FlyingThings3D TRAIN + TEST, Driving and Monkaa sequences, 2 frames each.

    Returns ``{"train": [left paths], "test": [...]}`` (relative to ``root``)."""
    seqs = {"train": ["TRAIN/A/0000", "15mm_focallength/scene_backwards/fast",
                      "a_rain_of_stones_x2"],
            "test": ["TEST/A/0001"]}
    out: dict[str, list[str]] = {"train": [], "test": []}
    seed = 0
    for split, names in seqs.items():
        for seq in names:
            for frame in ("0006", "0007"):
                left, right, disp = _pair(seed)
                seed += 1
                base = root / f"frames_{pass_}" / seq
                for view, img in (("left", left), ("right", right)):
                    (base / view).mkdir(parents=True, exist_ok=True)
                    gio.write_image(base / view / f"{frame}.png", img)
                dd = root / "disparity" / seq / "left"
                dd.mkdir(parents=True, exist_ok=True)
                gio.write_pfm(dd / f"{frame}.pfm", disp)
                out[split].append(f"frames_{pass_}/{seq}/left/{frame}.png")
    return out


def make_kitti_tree(root: Path, year: int = 2015, train_ids=(0, 1, 6, 180), test_ids=(0, 1),
                    h: int = 30, w: int = 45) -> dict[int, np.ndarray]:
    """KITTI training (sparse 16-bit PNG ground truth, occ and a sparser noc) and testing.

    Returns the float disparity written for each training id (0 where invalid)."""
    left_dir, right_dir, gt_dirs = _KITTI_LAYOUT[year]
    written = {}
    for sub, ids in (("training", train_ids), ("testing", test_ids)):
        for d in (left_dir, right_dir):
            (root / sub / d).mkdir(parents=True, exist_ok=True)
        for i in ids:
            left, right, disp = _pair(100 + i, h, w)
            name = f"{i:06d}_10.png"
            gio.write_image(root / sub / left_dir / name, left)
            gio.write_image(root / sub / right_dir / name, right)
            if sub == "testing":
                continue
            rng = np.random.default_rng(i)
            occ = rng.random(disp.shape) < 0.6  # KITTI ground truth is sparse
            noc = occ & (rng.random(disp.shape) < 0.8)
            for gt, valid in (("occ", occ), ("noc", noc)):
                (root / sub / gt_dirs[gt]).mkdir(parents=True, exist_ok=True)
                gio.write_kitti_disparity(root / sub / gt_dirs[gt] / name, disp, valid)
            written[i] = np.where(occ, np.round(disp * 256) / 256, 0.0)
    return written


CALIB = """cam0=[100 0 20; 0 100 15; 0 0 1]
cam1=[100 0 22; 0 100 15; 0 0 1]
doffs=2
baseline=160
width={w}
height={h}
ndisp={ndisp}
vmin=1
vmax=20
"""


def make_middlebury_tree(root: Path, layout: str = "eval3") -> None:
    """MiddEval3 (trainingQ with disp0GT.pfm holding inf, testQ) or 2014 (<scene>-perfect)."""
    scenes = {"eval3": [("trainingQ/Adirondack", True), ("trainingQ/Motorcycle", True),
                        ("testQ/Australia", False)],
              "2014": [("Adirondack-perfect", True), ("Jadeplant-perfect", True)]}[layout]
    for k, (scene, has_gt) in enumerate(scenes):
        left, right, disp = _pair(200 + k)
        d = root / scene
        d.mkdir(parents=True)
        gio.write_image(d / "im0.png", left)
        gio.write_image(d / "im1.png", right)
        h, w = disp.shape
        (d / "calib.txt").write_text(CALIB.format(w=w, h=h, ndisp=32 + k))
        if has_gt:
            gt = disp.copy()
            gt[:3, :5] = np.inf  # unknown
            gio.write_pfm(d / ("disp0GT.pfm" if layout == "eval3" else "disp0.pfm"), gt)


# The sample calib.txt of the Middlebury 2014 stereo page ("for one of the full-size training
# image pairs"), for the calibration readers' tests.
MIDDLEBURY_CALIB_SAMPLE = """cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
isint=0
vmin=31
vmax=257
dyavg=0.918
dymax=1.516
"""
