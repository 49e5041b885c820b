"""`gwcnet evaluate`: metrics against hand-computed values, reports, KITTI submissions."""

from __future__ import annotations

import json
import os
import signal
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from gwcnet import build_model, save_model
from gwcnet import cli
from gwcnet.inference import evaluate as ev
from gwcnet.data import io as gio
from gwcnet.data.datasets import ListDataset, StereoDataset, open_dataset
from gwcnet.data.lists import discover_kitti
from gwcnet.data.transforms import eval_transform
from gwcnet.signals import StopSignals
from data_trees import make_kitti_tree, make_middlebury_tree


class FixedModel(nn.Module):
    """Stands in for GwcNet: predicts ``fn(B, H, W)`` whatever the images."""

    def __init__(self, fn, maxdisp: int = 192):
        super().__init__()
        self.fn, self.maxdisp = fn, maxdisp
        self.calls = []

    def forward(self, left, right):
        self.calls.append(tuple(left.shape))
        b, _, h, w = left.shape
        return [self.fn(b, h, w)]


def constant(value: float):
    return lambda b, h, w: torch.full((b, h, w), value)


def _hand_metrics(pred: float, gt: np.ndarray, maxdisp: float) -> dict | None:
    """The authors' definitions, written out with numpy on one image."""
    positive = gt > 0
    mask = positive & (gt < maxdisp)
    if mask.sum() / positive.sum() < 0.1:
        return None
    err = np.abs(pred - gt[mask].astype(np.float64))
    return {"epe": err.mean(), "d1": ((err > 3) & (err > 0.05 * gt[mask])).mean(),
            "thres1": (err > 1).mean(), "thres2": (err > 2).mean(), "thres3": (err > 3).mean()}


def test_metrics_match_hand_computation_with_kitti_protocol(tmp_path):
    written = make_kitti_tree(tmp_path, 2015, train_ids=(1, 6, 26), test_ids=())
    # Image 26: most ground truth beyond maxdisp, so < 10% of it counts: skipped.
    gt26 = written[26].copy()
    beyond = gt26 > 0
    beyond[::20] = False  # keep every 20th row
    gt26[beyond] = 200.0
    gio.write_kitti_disparity(tmp_path / "training/disp_occ_0/000026_10.png", gt26, gt26 > 0)
    written[26] = np.round(gt26 * 256) / 256
    ds = ListDataset(tmp_path, discover_kitti(tmp_path, 2015, "val"),
                     eval_transform("kitti"), on_error="skip")
    model = FixedModel(constant(5.0))
    report = ev.evaluate_dataset(model, ds, device=torch.device("cpu"), batch_size=2)
    assert model.calls == [(2, 3, 384, 1248), (1, 3, 384, 1248)]  # padded as the authors do
    expected = [_hand_metrics(5.0, written[i], 192) for i in (1, 6, 26)]
    assert expected[2] is None and report["skipped_low_valid"] == 1
    assert report["images"] == 3 and report["evaluated"] == 2
    for name in ("epe", "d1", "thres1", "thres2", "thres3"):
        mean = (expected[0][name] + expected[1][name]) / 2
        assert report["metrics"][name] == pytest.approx(mean, rel=1e-9), name
        assert report["per_image"][0][name] == pytest.approx(expected[0][name], rel=1e-9)
    assert "skipped" in report["per_image"][2]
    assert report["timing"]["mean_s"] >= 0 and report["per_image"][0]["time_s"] >= 0


def test_d1_needs_both_thresholds():
    """D1 counts an error only if it is > 3 px and > 5% of the true disparity."""
    gt = torch.tensor([[[10.0, 100.0, 100.0, 50.0]]])
    pred = gt + torch.tensor([[[4.0, 4.0, 6.0, 2.9]]])  # outlier, 4% (no), 6% (yes), < 3 px

    class One(StereoDataset):
        def __len__(self):
            return 1

        def sample_name(self, index):
            return "one"

        def load(self, index):
            return {"left": torch.zeros(3, 1, 4), "right": torch.zeros(3, 1, 4),
                    "disp": gt[0], "valid": torch.ones(1, 4, dtype=torch.bool), "name": "one"}

    report = ev.evaluate_dataset(FixedModel(lambda b, h, w: pred), One(),
                                 device=torch.device("cpu"))
    m = report["metrics"]
    assert m["d1"] == pytest.approx(0.5) and m["thres3"] == pytest.approx(0.75)
    assert m["epe"] == pytest.approx((4 + 4 + 6 + 2.9) / 4)
    assert m["thres1"] == pytest.approx(1.0) and m["thres2"] == pytest.approx(1.0)


def test_a_stop_signal_ends_the_run_after_the_batch_in_progress():
    """SIGTERM while sample 3 loads (batches of 2): the batch holding it is finished and the
    report covers 4 images, with the signal; the previous handler comes back."""

    class Ten(StereoDataset):
        def __len__(self):
            return 10

        def sample_name(self, index):
            return f"s{index}"

        def load(self, index):
            if index == 3:
                os.kill(os.getpid(), signal.SIGTERM)
            return {"left": torch.zeros(3, 1, 4), "right": torch.zeros(3, 1, 4),
                    "disp": torch.ones(1, 4), "valid": torch.ones(1, 4, dtype=torch.bool),
                    "name": f"s{index}"}

    previous = signal.getsignal(signal.SIGTERM)
    report = ev.evaluate_dataset(FixedModel(constant(1.0)), Ten(), device=torch.device("cpu"),
                                 batch_size=2, stop_on_interrupt=True)
    assert report["interrupted"] == signal.SIGTERM
    assert report["images"] == 4 and report["images_total"] == 10
    assert signal.getsignal(signal.SIGTERM) is previous


def test_stop_signals_records_one_and_a_second_ctrl_c_raises():
    previous = signal.getsignal(signal.SIGINT)
    with StopSignals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is previous


def test_submission_writer_format(tmp_path):
    d = np.array([[-1.0, 0.0, 1.5, 300.0, np.nan, 12.34567]])
    out = tmp_path
    zip_path = ev.write_kitti_submission([("testing/image_2/000007_10.png", d)], out)
    with Image.open(out / "disp_0" / "000007_10.png") as img:
        assert img.mode in ("I;16", "I;16B", "I;16L") and img.size == (6, 1)
        values = np.array(img).astype(np.int64)
    # round(d * 256), clipped to the uint16 range; 0 is stored as 1/256 (still valid).
    assert values.tolist() == [[1, 1, 384, 65535, 1, round(12.34567 * 256)]]
    with zipfile.ZipFile(zip_path) as zf:
        assert zf.namelist() == ["disp_0/000007_10.png"]
    with pytest.raises(ValueError, match="no predictions"):
        ev.write_kitti_submission([], out / "empty")


def test_submission_crops_padding_back_to_original_size(tmp_path):
    make_kitti_tree(tmp_path, 2015, train_ids=(), test_ids=(0, 1), h=30, w=45)
    ds = ListDataset(tmp_path, discover_kitti(tmp_path, 2015, "test"),
                     eval_transform("kitti"))
    ramp = lambda b, h, w: (0.25 * torch.arange(w).view(1, 1, w) + 0.5 * torch.arange(h).view(
        1, h, 1) + 0.3).expand(b, h, w)  # noqa: E731
    preds = []
    report = ev.evaluate_dataset(FixedModel(ramp), ds, device=torch.device("cpu"),
                                 on_prediction=lambda name, d: preds.append((name, d)))
    assert report["images"] == 2 and np.isnan(report["metrics"]["epe"])  # no ground truth
    zip_path = ev.write_kitti_submission(preds, tmp_path / "sub")
    top = 384 - 30
    y, x = np.mgrid[0:30, 0:45]
    expected = np.round((0.25 * x + 0.5 * (y + top) + 0.3) * 256)
    for name in ("000000_10.png", "000001_10.png"):
        with Image.open(tmp_path / "sub" / "disp_0" / name) as img:
            got = np.array(img).astype(np.int64)
        assert got.shape == (30, 45)
        np.testing.assert_array_equal(got, expected)
    with zipfile.ZipFile(zip_path) as zf:
        assert sorted(zf.namelist()) == ["disp_0/000000_10.png", "disp_0/000001_10.png"]


def test_crop_protocol_cannot_make_a_submission(tmp_path):
    make_kitti_tree(tmp_path, 2015, train_ids=(), test_ids=(0,), h=40, w=60)
    ds = ListDataset(tmp_path, discover_kitti(tmp_path, 2015, "test"),
                     eval_transform("sceneflow", (32, 48)))
    with pytest.raises(ValueError, match="padding protocol"):
        ev.evaluate_dataset(FixedModel(constant(1.0)), ds, device=torch.device("cpu"),
                            on_prediction=lambda name, d: None)


def test_middlebury_report_with_unreadable_sample(tmp_path):
    make_middlebury_tree(tmp_path / "MiddEval3", "eval3")
    (tmp_path / "MiddEval3/trainingQ/Motorcycle/im1.png").write_bytes(b"broken")
    ds = open_dataset("middlebury", root=tmp_path, split="train",
                      transform=eval_transform("pad16"), on_error="skip")
    report = ev.evaluate_dataset(FixedModel(constant(3.0)), ds, device=torch.device("cpu"))
    assert report["images"] == 1 and len(report["unreadable"]) == 1
    assert "Motorcycle/im1.png" in report["unreadable"][0]
    full = {"dataset": "middlebury", "split": "train", "protocol": "pad16", "weights": "x",
            "maxdisp": 192, "amp": "none", "impl": "reference", "device": "cpu", **report}
    json_path, md_path = ev.write_report(full, tmp_path / "out")
    loaded = json.loads(json_path.read_text())
    assert loaded["metrics"]["thres2"] == pytest.approx(report["metrics"]["thres2"])
    md = md_path.read_text()
    assert ">2px (bad-2.0)" in md and "Unreadable samples" in md and "Adirondack" in md


TINY = ["--impl", "reference", "--device", "cpu", "--no-progress"]


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = build_model("gwcnet-g", 16, "reference", base_channels=2)
    return save_model(model, tmp_path_factory.mktemp("ckpt") / "tiny.ckpt", step=0)


def test_evaluate_command_on_synthetic(tmp_path, tiny_checkpoint, capsys):
    rc = cli.main(["evaluate", "--loadckpt", str(tiny_checkpoint), "--synthetic-samples", "2",
                   "--synthetic-size", "32x64", "--out", str(tmp_path), *TINY])
    assert rc == 0
    out = capsys.readouterr().out
    assert "synthetic val: 2 images  EPE" in out
    report = json.loads((tmp_path / "report_synthetic_val.json").read_text())
    assert report["evaluated"] == 2 and report["weights"] == str(tiny_checkpoint)
    assert report["maxdisp"] == 16 and report["metrics"]["epe"] > 0
    assert (tmp_path / "report_synthetic_val.md").is_file()


def test_evaluate_command_kitti_submission(tmp_path, tiny_checkpoint):
    make_kitti_tree(tmp_path / "kitti", 2015, train_ids=(1,), test_ids=(0, 1), h=30, w=45)
    rc = cli.main(["evaluate", "--loadckpt", str(tiny_checkpoint), "--dataset", "kitti2015",
                   "--datapath", str(tmp_path / "kitti"), "--split", "test", "--protocol",
                   "pad16", "--submission", "--out", str(tmp_path / "out"), *TINY])
    assert rc == 0
    sub = tmp_path / "out" / "submission_kitti2015_test"
    with zipfile.ZipFile(sub / "submission.zip") as zf:
        assert sorted(zf.namelist()) == ["disp_0/000000_10.png", "disp_0/000001_10.png"]
    with Image.open(sub / "disp_0" / "000001_10.png") as img:
        assert img.size == (45, 30)
    report = json.loads((tmp_path / "out" / "report_kitti2015_test.json").read_text())
    assert report["metrics"]["epe"] is None and report["images"] == 2
    rc = cli.main(["evaluate", "--loadckpt", str(tiny_checkpoint), "--dataset", "kitti2015",
                   "--datapath", str(tmp_path / "nothere"), "--out", str(tmp_path), *TINY])
    assert rc == 2  # a clear one-line error, no traceback
