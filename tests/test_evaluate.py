"""`gwcnet evaluate`: metrics against hand-computed values, reports, KITTI submissions."""

from __future__ import annotations

import io
import json
import os
import signal
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image
from torch import nn

from gwcnet import cli, load_model, predict, save_model
from gwcnet.inference import evaluate as ev
from gwcnet.data import io as gio
from gwcnet.data.datasets import ListDataset, StereoDataset, open_dataset
from gwcnet.data.lists import discover_kitti
from gwcnet.data.transforms import eval_transform, normalize
from gwcnet.inference.export import untrained_model
from gwcnet.inference.metrics import disparity_metrics
from gwcnet.signals import StopSignals
from data_trees import make_kitti_tree, make_middlebury_tree
from dtype_probe import ConvolutionDtypes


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
    """A reduced GwcNet-G (maxdisp 16) with the well-conditioned random weights of
    ``untrained_model``: with the default initialisation the soft-argmin is nearly an argmax,
    and bfloat16 rounding flips it by whole pixels (14 px seen), which no bound could tell from
    a broken autocast."""
    model = untrained_model("gwcnet-g", 16, "reference", base_channels=2)
    return save_model(model, tmp_path_factory.mktemp("ckpt") / "tiny.ckpt", step=0)


# KITTI 2015 validation images 1 and 6 (30x45): image 6's ground truth is dense, 5 px on its
# top 15 rows and 20 px (beyond maxdisp 16) on the bottom 15, so exactly half of it counts.
HALF_VALID = "000006_10.png"


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti")
    make_kitti_tree(root, 2015, train_ids=(1, 6), test_ids=(0, 1), h=30, w=45)
    gt = np.full((30, 45), 5.0)
    gt[15:] = 20.0
    for folder in ("disp_occ_0", "disp_noc_0"):
        gio.write_kitti_disparity(root / "training" / folder / HALF_VALID, gt)
    return root


def _evaluate(capsys, checkpoint, *argv) -> tuple[int, str, str]:
    """``gwcnet evaluate --loadckpt checkpoint ARGV`` in this process: (status, stdout,
    stderr)."""
    capsys.readouterr()
    code = cli.main(["evaluate", "--loadckpt", str(checkpoint), *map(str, argv), *TINY])
    out, err = capsys.readouterr()
    return code, out, err


def _report(folder: Path, name: str = "report_kitti2015_val.json") -> dict:
    return json.loads((folder / name).read_text())


def _submission(folder: Path) -> dict[str, np.ndarray]:
    """{member: its uint16 values} of ``folder/submission.zip``, read from the zip itself."""
    with zipfile.ZipFile(folder / "submission.zip") as zf:
        out = {}
        for name in zf.namelist():
            with Image.open(io.BytesIO(zf.read(name))) as img:
                out[name] = np.array(img).astype(np.int64)
    return out


def _padded_prediction(model, root: Path, name: str, size: tuple[int, int]) -> np.ndarray:
    """The model's disparity of KITTI training image ``name`` zero-padded on the top and right
    to ``size`` after normalisation (the kitti protocol), cropped back to the image."""
    images = [torch.from_numpy(gio.read_image(root / "training" / d / name)).permute(2, 0, 1)
              for d in ("image_2", "image_3")]
    h, w = images[0].shape[-2:]
    left, right = (F.pad(normalize(x.float()[None] / 255), (0, size[1] - w, size[0] - h, 0))
                   for x in images)
    with torch.no_grad():
        return model(left, right)[-1][0, size[0] - h:, :w].numpy()


def test_evaluate_reports_the_synthetic_validation_set(tmp_path, tiny_checkpoint, capsys):
    code, out, _ = _evaluate(capsys, tiny_checkpoint, "--synthetic-samples", "2",
                             "--synthetic-size", "32x64", "--out", tmp_path)
    assert code == 0
    assert "synthetic val: 2 images  EPE" in out
    report = _report(tmp_path, "report_synthetic_val.json")
    assert report["evaluated"] == 2 and report["weights"] == str(tiny_checkpoint)
    assert report["maxdisp"] == 16 and report["metrics"]["epe"] > 0
    assert (tmp_path / "report_synthetic_val.md").is_file()


def test_max_images_evaluates_the_first_n_samples(tmp_path, tiny_checkpoint, capsys):
    code, out, _ = _evaluate(capsys, tiny_checkpoint, "--synthetic-samples", "4",
                             "--synthetic-size", "32x64", "--max-images", "2", "--out", tmp_path)
    assert code == 0 and "on 2 synthetic val images" in out
    report = _report(tmp_path, "report_synthetic_val.json")
    assert report["images"] == report["images_total"] == report["evaluated"] == 2
    assert [e["name"] for e in report["per_image"]] == ["synthetic-val-1-000000",
                                                        "synthetic-val-1-000001"]


def test_min_valid_skips_an_image_with_a_smaller_valid_fraction(tmp_path, tiny_checkpoint,
                                                                 kitti_root, capsys):
    """Half of image 6's ground truth counts: kept at --min-valid 0.5 (the authors skip
    smaller fractions only), skipped at 0.55."""
    counts = {}
    for min_valid in ("0.5", "0.55"):
        out = tmp_path / min_valid
        code, _, _ = _evaluate(capsys, tiny_checkpoint, "--dataset", "kitti2015", "--datapath",
                               kitti_root, "--protocol", "pad16", "--min-valid", min_valid,
                               "--out", out)
        assert code == 0
        report = _report(out)
        assert report["images"] == 2 and report["per_image"][0]["name"].endswith("000001_10.png")
        counts[min_valid] = (report["evaluated"], report["skipped_low_valid"],
                             "skipped" in report["per_image"][1])
    assert counts == {"0.5": (2, 0, False), "0.55": (1, 1, True)}


def test_size_sets_the_padded_size_of_the_kitti_protocol(tmp_path, tiny_checkpoint, kitti_root,
                                                         capsys):
    """--protocol kitti --size 48x64: each image's metrics are those of the network run on it
    padded to 48x64 (not to the default 384x1248, nor to multiples of 16: 32x48)."""
    code, _, _ = _evaluate(capsys, tiny_checkpoint, "--dataset", "kitti2015", "--datapath",
                           kitti_root, "--protocol", "kitti", "--size", "48x64", "--out",
                           tmp_path)
    assert code == 0
    report = _report(tmp_path)
    assert report["protocol"] == "kitti" and report["evaluated"] == 2
    model = load_model(tiny_checkpoint, impl="reference")
    for entry in report["per_image"]:
        name = Path(entry["name"]).name
        gt, valid = gio.read_disparity(kitti_root / "training" / "disp_occ_0" / name)
        valid &= gt < 16
        expected = disparity_metrics(_padded_prediction(model, kitti_root, name, (48, 64)), gt,
                                     valid)
        assert entry["epe"] == pytest.approx(expected["epe"], rel=1e-6), name
        # The padding changes the result: the test tells 48x64 from the next size down.
        other = disparity_metrics(_padded_prediction(model, kitti_root, name, (32, 48)), gt,
                                  valid)
        assert abs(other["epe"] - expected["epe"]) > 1e-4, name


def test_kitti_submission_holds_each_prediction_times_256_rounded_at_the_image_size(
        tmp_path, tiny_checkpoint, kitti_root, capsys):
    out = tmp_path / "out"
    code, stdout, _ = _evaluate(capsys, tiny_checkpoint, "--dataset", "kitti2015", "--datapath",
                                kitti_root, "--split", "test", "--protocol", "pad16",
                                "--submission", "--out", out)
    assert code == 0
    sub = out / "submission_kitti2015_test"
    assert f"submission: {sub / 'submission.zip'}" in stdout
    pngs = _submission(sub)
    assert sorted(pngs) == ["disp_0/000000_10.png", "disp_0/000001_10.png"]
    model = load_model(tiny_checkpoint, impl="reference")
    for member, values in pngs.items():
        name = Path(member).name
        left, right = (gio.read_image(kitti_root / "testing" / d / name)
                       for d in ("image_2", "image_3"))
        # pad16 pads as predict() does: the same network input, the same disparity.
        disp = predict(model, left, right)
        assert values.shape == disp.shape == (30, 45)
        np.testing.assert_array_equal(values, np.round(disp * 256), err_msg=member)
    report = _report(out, "report_kitti2015_test.json")
    assert report["metrics"]["epe"] is None and report["images"] == 2
    code, _, err = _evaluate(capsys, tiny_checkpoint, "--dataset", "kitti2015", "--datapath",
                             tmp_path / "nothere", "--out", tmp_path)
    assert code == 2 and len(err.splitlines()) == 1 and "nothere" in err  # one line, no traceback


# Largest |bf16 - float32| disparity of the tiny network on the two 30x45 KITTI test images
# (outputs of about 7.5 px): 0.0084 px measured, 2/256 in the submission's units.  bfloat16
# keeps 8 significant bits (a rounding error of up to 2^-8 of each value) and the network adds
# the errors of its layers up; the PNG's rounding adds up to 1/256 px.
BF16_TOL_PX = 0.02


def test_amp_bf16_runs_the_network_in_bfloat16_close_to_float32(tmp_path, tiny_checkpoint,
                                                                kitti_root, capsys):
    runs = {}
    for amp in ("none", "bf16"):
        out = tmp_path / amp
        with ConvolutionDtypes() as convolutions:
            code, _, _ = _evaluate(capsys, tiny_checkpoint, "--dataset", "kitti2015",
                                   "--datapath", kitti_root, "--split", "test", "--protocol",
                                   "pad16", "--submission", "--amp", amp, "--out", out)
        assert code == 0
        assert _report(out, "report_kitti2015_test.json")["amp"] == amp
        runs[amp] = (convolutions.dtypes, _submission(out / "submission_kitti2015_test"))
    assert runs["none"][0] == {torch.float32} and runs["bf16"][0] == {torch.bfloat16}
    error = max(np.abs(runs["bf16"][1][m] - values).max() for m, values in runs["none"][1].items())
    assert error / 256 < BF16_TOL_PX, error / 256
