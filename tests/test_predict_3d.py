"""``gwcnet predict`` from disparity to 3D: every new flag (calibration, depth, point cloud and
its picture, confidence and masks, threads) for its exit status, messages and files; bad
calibration input as one line before any work; sequences through the pipeline (order, rate,
faults in its threads, a stop); the demo's point-cloud picture.

A tiny GwcNet-gc (base_channels 2, maxdisp 16) whose BatchNorm statistics come from a
random batch (so that its entropy varies) runs on 24x40 pairs on the CPU.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from plyfile import PlyData

import gwcnet
from cli_helpers import assert_error, run_batch, start
from gwcnet import cli
from gwcnet.data import io
from gwcnet.data.calib import read_calibration
from gwcnet.inference import confidence, depth as depth_mod
from gwcnet.inference.pipeline import run_pipeline

H, W = 24, 40
# A Middlebury calib.txt for 40x24 images (baseline in mm).
MIDDLEBURY = ("cam0=[50 0 19.5; 0 50 11.5; 0 0 1]\ncam1=[50 0 21.5; 0 50 11.5; 0 0 1]\n"
              "doffs=2\nbaseline=100\nwidth=40\nheight=24\nndisp=16\n")
# A KITTI calib_cam_to_cam.txt for 40x24 images: f 50 px, baseline 0.4 m, cx 20, cy 12.
KITTI = ("calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
         "S_rect_02: 4.000000e+01 2.400000e+01\n"
         "P_rect_02: 5.0e+01 0 2.0e+01 1.0e+00 0 5.0e+01 1.2e+01 0 0 0 1 0\n"
         "P_rect_03: 5.0e+01 0 2.0e+01 -1.9e+01 0 5.0e+01 1.2e+01 0 0 0 1 0\n")


def _write_pair(folder: Path, name: str, seed: int = 0) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    texture = np.random.default_rng(seed).integers(0, 256, (H, W + 4, 3), dtype=np.uint8)
    left, right = folder / f"{name}_l.png", folder / f"{name}_r.png"
    io.write_image(left, np.ascontiguousarray(texture[:, 4:]))
    io.write_image(right, np.ascontiguousarray(texture[:, :W]))
    return left, right


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("predict_3d")
    torch.manual_seed(0)
    model = gwcnet.build_model("gwcnet-gc", maxdisp=16, impl="reference", base_channels=2)
    with torch.no_grad():  # BatchNorm statistics of a batch: a softer softmax
        x = torch.rand(2, 3, 32, 48)
        model(x, x.roll(2, -1))
    f = {"ckpt": gwcnet.save_model(model.eval(), root / "tiny.ckpt"), "root": root}
    f["left"], f["right"] = _write_pair(root, "a")
    f["middlebury"] = root / "calib.txt"
    f["middlebury"].write_text(MIDDLEBURY)
    f["kitti"] = root / "calib_cam_to_cam.txt"
    f["kitti"].write_text(KITTI)
    f["model"] = ["--loadckpt", f["ckpt"], "--impl", "reference", "--device", "cpu"]
    f["pair"] = ["--left", f["left"], "--right", f["right"]]
    return f


def _run(*argv) -> int:
    return cli.main([str(a) for a in argv])


def _predictor(files, **settings) -> gwcnet.StereoPredictor:
    model = gwcnet.load_model(files["ckpt"], impl="reference")
    return gwcnet.StereoPredictor(model, device="cpu", **settings)


def _images(files):
    return io.read_image(files["left"]), io.read_image(files["right"])


# ------------------------------------------------------------------------ one pair, each flag

def test_outputs_chooses_the_disparity_files_written(files, tmp_path, capsys):
    """--outputs writes just the files it names (the same bytes as the default run's), none
    of them with `none`; a bad name is refused in one line before any work."""
    full, some, bare = tmp_path / "full", tmp_path / "some", tmp_path / "bare"
    assert _run("predict", *files["pair"], *files["model"], "--out", full) == 0
    assert _run("predict", *files["pair"], *files["model"], "--outputs", "pfm,color",
                "--out", some) == 0
    assert sorted(p.name for p in some.glob("a_l_*")) == ["a_l_color.png", "a_l_disp.pfm"]
    for name in ("a_l_color.png", "a_l_disp.pfm"):
        assert (some / name).read_bytes() == (full / name).read_bytes(), name
    assert _run("predict", *files["pair"], *files["model"], "--outputs", "none", "--confidence",
                "--out", bare) == 0
    assert sorted(p.name for p in bare.glob("a_l_*")) == ["a_l_confidence.png",
                                                          "a_l_entropy.pfm"]
    report = json.loads((bare / "predictions.json").read_text())
    assert report["status"] == "completed" and len(report["pairs"]) == 1
    capsys.readouterr()
    (result,) = run_batch(tmp_path, ["predict", *files["pair"], *files["model"], "--outputs",
                                     "pfm,jpeg", "--out", tmp_path / "never"])
    assert_error(result, 2, "--outputs: expected a comma list of pfm, png, color, error, or none")
    assert not (tmp_path / "never").exists()


def test_depth_ply_render_confidence_and_keep(files, tmp_path, capsys):
    out, plain = tmp_path / "out", tmp_path / "plain"
    assert _run("predict", *files["pair"], *files["model"], "--out", plain) == 0
    assert _run("predict", *files["pair"], *files["model"], "--calib", files["middlebury"],
                "--depth", "--ply", "--render", "--confidence", "--keep", "0.7",
                "--max-depth", "3000", "--io-threads", "2", "--out", out) == 0
    stdout = capsys.readouterr().out
    assert (f"calibration {files['middlebury']}: focal 50 px, baseline 100 mm, doffs 2 px; "
            f"depth in mm") in stdout
    # The default outputs are those of a run without the new flags.
    for name in ("a_l_disp.pfm", "a_l_disp.png", "a_l_color.png"):
        assert (out / name).read_bytes() == (plain / name).read_bytes(), name
    calib = read_calibration(files["middlebury"])
    expected = _predictor(files, keep=0.7, calibration=calib, max_depth=3000.0)(*_images(files))
    disp = io.read_pfm(out / "a_l_disp.pfm")
    np.testing.assert_array_equal(disp, expected.disparity)
    np.testing.assert_array_equal(io.read_pfm(out / "a_l_entropy.pfm"), expected.entropy)
    assert io.read_image(out / "a_l_confidence.png").shape[0] >= H
    mask = io.read_image(out / "a_l_mask.png")[..., 0] == 255
    np.testing.assert_array_equal(mask, expected.mask)
    assert abs(mask.mean() - 0.7) < 0.05
    depth = io.read_pfm(out / "a_l_depth.pfm")
    want, valid = depth_mod.depth_from_disparity(disp, calib, mask, 3000.0)
    np.testing.assert_array_equal(np.isnan(depth), ~valid)
    np.testing.assert_allclose(depth[valid], want[valid], rtol=1e-6)
    assert valid.any() and (depth[valid] <= 3000).all()
    png = np.asarray(__import__("PIL.Image").Image.open(out / "a_l_depth.png"))
    np.testing.assert_array_equal(png, depth_mod.depth_png_values(depth, calib))
    assert (out / "a_l_depth_color.png").is_file()
    vertex = PlyData.read(str(out / "a_l.ply"))["vertex"]
    assert vertex.count == valid.sum()
    points = np.stack([vertex[k] for k in "xyz"], 1)
    np.testing.assert_allclose(points, depth_mod.points_from_depth(depth, calib, valid),
                               rtol=1e-6)
    np.testing.assert_array_equal(np.stack([vertex[k] for k in ("red", "green", "blue")], 1),
                                  io.read_image(files["left"])[valid])
    assert io.read_image(out / "a_l_cloud.png").shape == (H, W, 3)
    entry = json.loads((out / "predictions.json").read_text())["pairs"][0]
    assert entry["points"] == valid.sum() and entry["kept"] == pytest.approx(mask.mean())
    assert entry["valid_depth"] == pytest.approx(valid.mean())
    assert sorted(Path(p).name for p in entry["outputs"]) == sorted(
        p.name for p in out.iterdir() if p.name != "predictions.json")


def test_kitti_file_and_plain_numbers_give_one_depth(files, tmp_path, capsys):
    runs = {
        "kitti": ["--calib", files["kitti"]],
        "plain": ["--focal", "50", "--baseline", "0.4", "--cx", "20", "--cy", "12"],
        "plain_mm": ["--focal", "50", "--baseline", "400", "--cx", "20", "--cy", "12",
                     "--doffs", "0", "--unit", "mm"],
    }
    for name, calib in runs.items():
        assert _run("predict", *files["pair"], *files["model"], *calib, "--depth", "--ply",
                    "--out", tmp_path / name) == 0
    assert "calibration --focal/--baseline: focal 50 px, baseline 400 mm" in capsys.readouterr().out
    kitti = io.read_pfm(tmp_path / "kitti" / "a_l_depth.pfm")
    np.testing.assert_array_equal(kitti, io.read_pfm(tmp_path / "plain" / "a_l_depth.pfm"))
    np.testing.assert_allclose(io.read_pfm(tmp_path / "plain_mm" / "a_l_depth.pfm"),
                               kitti * 1000, rtol=1e-6)
    disp = io.read_pfm(tmp_path / "kitti" / "a_l_disp.pfm")
    finite = np.isfinite(kitti)
    np.testing.assert_allclose(kitti[finite], (0.4 * 50 / disp)[finite], rtol=1e-6)
    assert (~finite == (disp <= 0)).all()  # zero disparity: no depth, no point
    # The 16-bit PNG is in millimetres whatever the unit.
    for name in ("kitti", "plain_mm"):
        png = np.asarray(__import__("PIL.Image").Image.open(tmp_path / name / "a_l_depth.png"))
        np.testing.assert_array_equal(png[finite], np.round(kitti[finite] * 1000))


def test_lr_check_and_max_entropy(files, tmp_path):
    out = tmp_path / "out"
    assert _run("predict", *files["pair"], *files["model"], "--lr-check", "--lr-threshold",
                "0.5", "--max-entropy", "1.0", "--out", out) == 0
    expected = _predictor(files, lr_check=True, lr_threshold=0.5,
                          max_entropy=1.0)(*_images(files))
    mask = io.read_image(out / "a_l_mask.png")[..., 0] == 255
    np.testing.assert_array_equal(mask, expected.mask)
    lr = confidence.left_right_consistency(expected.disparity, expected.right_disparity, 0.5)
    np.testing.assert_array_equal(mask, lr & (expected.entropy <= 1.0))
    assert not mask[:, :1].any()  # the left edge has no match in the right view
    assert not (out / "a_l_entropy.pfm").exists()  # --confidence writes it


def test_mask_reports_epe_over_kept_pixels(files, tmp_path, capsys):
    gt = files["root"] / "a_gt.png"
    io.write_kitti_disparity(gt, np.full((H, W), 4.0, np.float32))
    out = tmp_path / "out"
    assert _run("predict", *files["pair"], "--gt", gt, *files["model"], "--keep", "0.5",
                "--out", out) == 0
    entry = json.loads((out / "predictions.json").read_text())["pairs"][0]
    disp = io.read_pfm(out / "a_l_disp.pfm")
    mask = io.read_image(out / "a_l_mask.png")[..., 0] == 255
    assert entry["epe_kept"] == pytest.approx(float(np.abs(disp - 4.0)[mask].mean()), rel=1e-5)
    assert f"kept {100 * entry['kept']:.1f}%: EPE {entry['epe_kept']:.3f} px" in (
        capsys.readouterr().out)


def test_bad_3d_options_and_calibration_files_fail_fast(files, tmp_path):
    root = files["root"]
    bad = {
        "no_baseline.txt": MIDDLEBURY.replace("baseline=100\n", ""),
        "doffs.txt": MIDDLEBURY.replace("doffs=2", "doffs=5"),
        "no_p3.txt": "\n".join(line for line in KITTI.splitlines()
                               if not line.startswith("P_rect_03")),
        "swapped.txt": KITTI.replace("-1.9e+01", "2.0e+01"),
        "other.txt": "hello: world\n",
        "wide.txt": MIDDLEBURY.replace("width=40", "width=80"),
    }
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
    out = tmp_path / "out"
    base = ["predict", *files["pair"], *files["model"], "--out", out]
    calib = ["--calib", files["middlebury"]]
    cases = [
        ([*base, "--depth"], "--depth need(s) a calibration: --calib FILE"),
        ([*base, "--ply", "--render", "--max-depth", "5"],
         "--ply and --render and --max-depth need(s) a calibration"),
        ([*base, *calib], "a calibration is given but nothing uses it: add --depth, --ply"),
        ([*base, *calib, "--focal", "50", "--depth"],
         "give --calib or --focal/--baseline, not both (got --calib and --focal)"),
        ([*base, "--focal", "50", "--depth"], "--focal without --baseline: a calibration is"),
        ([*base, "--baseline", "0.5", "--cx", "3", "--depth"],
         "--baseline, --cx without --focal"),
        ([*base, "--unit", "mm", "--depth"], "--unit without --focal and --baseline"),
        ([*base, "--calib", tmp_path / "absent.txt", "--depth"],
         f"--calib {tmp_path / 'absent.txt'}: file not found"),
        ([*base, "--calib", root, "--depth"], f"--calib {root}: is a folder"),
        ([*base, "--calib", tmp_path / "no_baseline.txt", "--depth"],
         f"--calib {tmp_path / 'no_baseline.txt'}: missing required keys ['baseline']"),
        ([*base, "--calib", tmp_path / "doffs.txt", "--ply"],
         "doffs=5 but cam1's cx - cam0's cx is 2: the fields disagree"),
        ([*base, "--calib", tmp_path / "no_p3.txt", "--ply"],
         f"--calib {tmp_path / 'no_p3.txt'}: missing P_rect_03"),
        ([*base, "--calib", tmp_path / "swapped.txt", "--ply"],
         "the right camera must lie to the right of the left one"),
        ([*base, "--calib", tmp_path / "other.txt", "--ply"],
         "neither a Middlebury calib.txt (cam0=, cam1=, doffs=, baseline=) nor a KITTI"),
        ([*base, "--calib", tmp_path / "wide.txt", "--depth"],
         f"is for 80x24 images but {files['left']} is 40x24"),
        ([*base, "--focal", "0", "--baseline", "1", "--depth"],
         "argument --focal: must be a positive number, got 0"),
        ([*base, "--focal", "5", "--baseline", "1", "--cx", "nan", "--depth"],
         "argument --cx: must be a finite number, got nan"),
        ([*base, "--focal", "5", "--baseline", "1", "--unit", "ft", "--depth"],
         "argument --unit: invalid choice: 'ft'"),
        ([*base, "--keep", "0"], "argument --keep: must be in (0, 1], got 0"),
        ([*base, "--keep", "1.5"], "argument --keep: must be in (0, 1], got 1.5"),
        ([*base, "--max-entropy", "-1"], "argument --max-entropy: must be >= 0, got -1"),
        ([*base, "--keep", "0.5", "--max-entropy", "1"], "give --max-entropy or --keep, not both"),
        ([*base, "--lr-threshold", "2"], "--lr-threshold needs --lr-check"),
        ([*base, "--lr-check", "--lr-threshold", "0"],
         "argument --lr-threshold: must be a positive number, got 0"),
        ([*base, "--io-threads", "0"], "argument --io-threads: must be a positive integer"),
    ]
    for result, (argv, message) in zip(run_batch(tmp_path, *(a for a, _ in cases)), cases):
        assert_error(result, 2, message)
        assert not result.stdout.strip(), result.stdout
    assert not out.exists()  # every command stopped before making its output folder


# ---------------------------------------------------------------------------------- sequences

def _frames(folder: Path, count: int) -> tuple[Path, Path]:
    left, right = folder / "left", folder / "right"
    left.mkdir(parents=True)
    right.mkdir()
    for k in range(count):
        lf, rf = _write_pair(folder / "pairs", f"{k:03d}", seed=k)
        lf.rename(left / f"{k:03d}.png")
        rf.rename(right / f"{k:03d}.png")
    return left, right


def test_sequence_runs_through_the_pipeline_in_order(files, tmp_path, capsys):
    left, right = _frames(tmp_path / "seq", 5)
    out = tmp_path / "out"
    assert _run("predict", "--left", left, "--right", right, *files["model"], "--calib",
                files["middlebury"], "--depth", "--ply", "--confidence", "--io-threads", "3",
                "--out", out) == 0
    stdout = capsys.readouterr().out
    assert "5 pair(s) in " in stdout and "pairs/s after the first" in stdout
    report = json.loads((out / "predictions.json").read_text())
    assert report["status"] == "completed"
    assert [p["left"] for p in report["pairs"]] == [str(left / f"{k:03d}.png") for k in range(5)]
    for k in range(5):
        for suffix in ("_disp.pfm", "_color.png", "_depth.pfm", "_depth.png", ".ply",
                       "_entropy.pfm", "_confidence.png"):
            assert (out / f"{k:03d}{suffix}").is_file()
    # A frame of the sequence is the same as the frame alone.
    alone = tmp_path / "alone"
    assert _run("predict", "--left", left / "003.png", "--right", right / "003.png",
                *files["model"], "--out", alone) == 0
    np.testing.assert_array_equal(io.read_pfm(out / "003_disp.pfm"),
                                  io.read_pfm(alone / "003_disp.pfm"))


def test_a_failed_write_in_a_worker_is_one_line_and_stops(files, tmp_path):
    left, right = _frames(tmp_path / "seq", 4)
    out = tmp_path / "out"
    (out / "002_depth.pfm").mkdir(parents=True)  # frame 2's depth cannot be written
    (result,) = run_batch(tmp_path, ["predict", "--left", left, "--right", right,
                                     *files["model"], "--focal", "50", "--baseline", "0.2",
                                     "--depth", "--out", out])
    assert_error(result, 1, str(out / "002_depth.pfm"), "Is a directory")
    report = json.loads((out / "predictions.json").read_text())
    assert report["status"] == "failed"
    done = [Path(p["left"]).stem for p in report["pairs"]]
    assert "002" not in done and {"000", "001"} <= set(done)
    for entry in report["pairs"]:  # each pair listed was written whole
        assert all(Path(p).is_file() for p in entry["outputs"])


def test_a_stopped_3d_sequence_lists_what_was_written(files, tmp_path):
    left, right = _frames(tmp_path / "seq", 30)
    out = tmp_path / "out"
    run = start(["predict", "--left", left, "--right", right, *files["model"], "--focal", "50",
                 "--baseline", "0.2", "--depth", "--ply", "--out", out], tmp_path)
    run.wait_until(lambda: any(out.glob("*.ply")), "the first cloud was written")
    run.proc.send_signal(signal.SIGINT)
    result = run.finish()
    report = json.loads((out / "predictions.json").read_text())
    done = len(report["pairs"])
    assert report["status"] == "interrupted" and 1 <= done < 30
    assert_error(result, 130, f"interrupted by SIGINT: {done} of 30 pair(s) done")
    for entry in report["pairs"]:
        assert all(Path(p).is_file() for p in entry["outputs"])


class Boom(RuntimeError):
    pass


def _threads() -> set:
    return {t for t in threading.enumerate() if t.name.startswith("gwcnet-")}


@pytest.mark.parametrize("where", ["read", "compute", "write", "interrupt"])
def test_pipeline_faults_stop_it_and_keep_what_was_written(where):
    written, recorded = [], []

    def read(item):
        if where == "read" and item == 6:
            raise Boom("read")
        return item * 10

    def compute(index, item, data):
        if where == "compute" and index == 6:
            raise Boom("compute")
        if where == "interrupt" and index == 6:
            raise KeyboardInterrupt
        return None if index == 2 else data

    def write(index, output):
        time.sleep(0.01 * (index % 3))  # out of order
        if where == "write" and index == 6:
            raise Boom("write")
        written.append(index)
        return output + 1

    def done(index, record):
        recorded.append((index, record))

    error = KeyboardInterrupt if where == "interrupt" else Boom
    with pytest.raises(error):
        run_pipeline(range(20), read, compute, write, done, readers=2, writers=3)
    assert _threads() == set()  # no thread left behind
    indices = [i for i, _ in recorded]
    assert indices == sorted(indices) and 2 not in indices and 6 not in indices
    assert set(indices) == set(written)  # what was recorded is what was written, and back
    assert all(record == i * 10 + 1 for i, record in recorded)
    assert {0, 1, 3, 4, 5} <= set(indices)
    if where != "write":
        assert max(indices) < 6


def test_pipeline_in_order_without_faults():
    recorded = []
    run_pipeline(list("abcdefg"), str.upper, lambda i, item, data: data * 2,
                 lambda i, out: (time.sleep(0.002 * (7 - i)), out)[1],
                 lambda i, rec: recorded.append(rec), readers=3, writers=4, backlog=2)
    assert recorded == ["AA", "BB", "CC", "DD", "EE", "FF", "GG"]
    with pytest.raises(ValueError, match="readers and writers must be >= 1"):
        run_pipeline([], str, str, str, str, readers=0)


# --------------------------------------------------------------------------------------- demo

def test_demo_writes_the_point_cloud_picture(files, tmp_path, capsys):
    out = tmp_path / "demo"
    assert _run("demo", "--scale", "0.125", "--maxdisp", "16", "--out", out,
                *files["model"]) == 0
    stdout = capsys.readouterr().out
    assert "over the 80% of pixels of lowest entropy: EPE" in stdout
    assert ("calibration: scikit-image's stereo_motorcycle (Middlebury 2014 / 4), focal "
            "994.978 px, baseline 193.001 mm, doffs 31.086 px") in stdout
    picture = io.read_image(out / "motorcycle_cloud.png")
    assert picture.shape == (500, 741, 3) and (picture != 255).any()
