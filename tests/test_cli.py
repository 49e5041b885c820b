"""The command line under bad input and faults, as a new user meets it (CPU, subprocesses).

Every failure is checked for its exit status (:mod:`gwcnet.cli`'s convention: 2 for a usage or
input error found before any work, 1 for a failure once the work had started, 128 + the signal
number after SIGINT/SIGTERM), for one ``gwcnet <command>: error: ...`` line on stderr (after
the log lines of ``train``, if any) and no traceback, and for the files already there being
left as they were.

Command lines run in batches: ``tests/cli_batch.py``, one child process, runs each through
``gwcnet.cli.main`` as ``python -m gwcnet`` does, with its own stdout, stderr and status, so
that Python and torch start once per batch.  Signals go to real ``python -m gwcnet``
processes.  The network is tiny (base_channels 2, maxdisp 16) and images are 24x40.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

import gwcnet
from cli_helpers import ENV, assert_error, run_batch, start, without_permission_override
from data_trees import make_kitti_tree, make_middlebury_tree, make_sceneflow_tree
from gwcnet import cli
from gwcnet.data import io
from gwcnet.data.lists import read_list
# train: tiny crops, no validation, no TensorBoard; TRAIN adds a tiny network.
TRAIN_DATA = ["--crop", "32x64", "--maxdisp", "16", "--impl", "reference", "--no-progress",
              "--device", "cpu", "--batch-size", "1", "--synthetic-size", "3", "--no-val",
              "--no-tensorboard"]
TRAIN = [*TRAIN_DATA, "--model", "gwcnet-gc", "--base-channels", "2"]


# ------------------------------------------------------------------------------------ helpers

def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` with its bytes and modification time."""
    return {p.relative_to(folder): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def write_pair(folder: Path, name: str, h: int = 24, w: int = 40, seed: int = 0,
               gt_size: tuple[int, int] | None = None) -> tuple[Path, Path, Path]:
    """``folder/{name}_l.png``, ``_r.png`` and KITTI ground truth ``_gt.png`` (of ``gt_size``,
    default the image's)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, size=(h, w + 4, 3), dtype=np.uint8)
    paths = folder / f"{name}_l.png", folder / f"{name}_r.png", folder / f"{name}_gt.png"
    io.write_image(paths[0], np.ascontiguousarray(texture[:, 4:]))
    io.write_image(paths[1], np.ascontiguousarray(texture[:, :w]))
    gh, gw = gt_size or (h, w)
    io.write_kitti_disparity(paths[2], np.full((gh, gw), 4.0, np.float32))
    return paths


def _damage(path: Path, data: bytes) -> None:
    """Overwrite bytes in the middle of the largest tensor of a checkpoint (stored
    uncompressed in its zip)."""
    with zipfile.ZipFile(path) as zf:
        info = max(zf.infolist(), key=lambda i: i.file_size)
    with open(path, "r+b") as f:
        f.seek(info.header_offset + 26)
        name_len, extra_len = np.frombuffer(f.read(4), "<u2")
        f.seek(info.header_offset + 30 + int(name_len) + int(extra_len) + info.file_size // 2)
        f.write(data)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    """A tiny checkpoint, checkpoints that are broken in every way, and a 24x40 pair."""
    root = tmp_path_factory.mktemp("cli_files")
    torch.manual_seed(0)
    model = gwcnet.build_model("gwcnet-gc", maxdisp=16, impl="reference", base_channels=2)
    f = {"ckpt": gwcnet.save_model(model, root / "tiny.ckpt")}
    f["left"], f["right"], f["gt"] = write_pair(root, "a")
    (root / "empty.ckpt").write_bytes(b"")
    (root / "text.ckpt").write_text("model: gwcnet\n")
    (root / "folder.ckpt").mkdir()
    torch.save(nn.Sequential(nn.Linear(2, 2), nn.Linear(2, 2)).state_dict(), root / "other.ckpt")
    shutil.copy(f["ckpt"], root / "damaged.ckpt")
    _damage(root / "damaged.ckpt", b"\x01\x02")
    # A file written before checksums existed, with an infinite weight.
    obj = torch.load(f["ckpt"], weights_only=True)
    del obj["sha256"]
    obj["state_dict"]["dres0.0.0.weight"][0, 0, 0, 0, 0] = float("inf")
    torch.save(obj, root / "nonfinite.ckpt")
    # A GwcNet file whose recorded variant does not match its weights.
    obj = torch.load(f["ckpt"], weights_only=True)
    obj["variant"]["base_channels"] = 4
    torch.save(obj, root / "misfit.ckpt")
    for name in ("empty", "text", "folder", "other", "damaged", "nonfinite", "misfit"):
        f[name] = root / f"{name}.ckpt"
    f["model"] = ["--loadckpt", f["ckpt"], "--impl", "reference", "--device", "cpu"]
    return f


# ------------------------------------------------------------------------- fail-fast errors

def test_bad_options_fail_fast(files, tmp_path):
    """Values that argparse or the command refuse before any work: maxdisp 0 (once silently
    192), sizes 0 (once ZeroDivisionError), unknown or absent devices (once tracebacks), a
    maxdisp wider than the image (once minutes of work), base_channels 3 (once blamed on
    num_groups), a folder without images, a zero-width image (once a conv error)."""
    pair = ["--left", files["left"], "--right", files["right"]]
    out = tmp_path / "out"
    log = tmp_path / "logs"
    (tmp_path / "no_images").mkdir()
    (tmp_path / "zero.ppm").write_bytes(b"P6\n0 24\n255\n")  # a zero-width image
    (tmp_path / "cut.pfm").write_bytes(b"Pf\n40 24\n-1\n" + bytes(10))
    cases = [
        (["predict", *pair, "--maxdisp", "0", "--out", out],
         "argument --maxdisp: must be a positive multiple of 16 (the network's stride), got 0"),
        (["demo", "--maxdisp", "0", "--out", out], "argument --maxdisp"),
        (["evaluate", "--maxdisp", "0", "--out", out], "argument --maxdisp"),
        (["train", "--logdir", log / "a", *TRAIN, "--maxdisp", "0"], "argument --maxdisp"),
        (["train", "--logdir", log / "b", *TRAIN, "--batch-size", "0"],
         "argument --batch-size: must be a positive integer, got 0"),
        (["train", "--logdir", log / "c", *TRAIN, "--accum-steps", "0"],
         "argument --accum-steps: must be a positive integer, got 0"),
        (["train", "--logdir", log / "d", *TRAIN, "--lr", "nan"],
         "argument --lr: must be a finite number"),
        (["train", "--logdir", log / "e", *TRAIN, "--base-channels", "3"],
         "base_channels 3 gives num_groups 3"),
        (["evaluate", "--batch-size", "0", "--out", out], "argument --batch-size"),
        (["predict", *pair, *files["model"], "--device", "tpu0", "--out", out],
         "--device 'tpu0': not a device name (expected cpu, cuda, cuda:N or auto)"),
        (["predict", *pair, *files["model"], "--device", "cuda:99", "--out", out],
         "--device cuda:99: "),
        (["demo", *files["model"], "--device", "cuda:99", "--out", out], "--device cuda:99: "),
        (["evaluate", *files["model"], "--device", "cuda:99", "--out", out],
         "--device cuda:99: "),
        (["train", "--logdir", log / "f", *TRAIN, "--device", "cuda:99"], "--device cuda:99: "),
        (["predict", *pair, *files["model"], "--maxdisp", "64", "--out", out],
         f"--maxdisp 64 is wider than {files['left']} (40 px wide, 48 after padding to a "
         f"multiple of 16): it must not exceed the padded image width; no pair was run"),
        (["demo", *files["model"], "--scale", "0.125", "--maxdisp", "112", "--out", out],
         "--maxdisp 112 is wider than the Motorcycle pair at --scale 0.125 (93 px wide, 96"),
        (["evaluate", *files["model"], "--synthetic-size", "32x64", "--maxdisp", "80", "--out",
          out], "--maxdisp 80 is wider than the synthetic images under the pad16 protocol (64"),
        (["train", "--logdir", log / "g", *TRAIN, "--maxdisp", "80"],
         "--maxdisp 80 is wider than the training crop 32x64 (64 px)"),
        (["predict", "--left", tmp_path / "no_images", "--right", files["right"], "--out", out],
         f"--left {tmp_path / 'no_images'} is a folder without .png/.jpg"),
        (["predict", "--left", files["left"], "--out", out], "give --left and --right"),
        (["predict", "--list", tmp_path / "x.txt", "--left", files["left"], "--out", out],
         "give either --list or --left/--right[/--gt], not both"),
        (["predict", "--left", files["left"].parent / "*.png", "--right", files["right"],
          "--out", out], "--left, --right and --gt must name as many files each; got 3 left, "
                         "1 right"),
        (["predict", "--left", tmp_path / "*.jpg", "--right", files["right"], "--out", out],
         f"--left pattern '{tmp_path / '*.jpg'}' matches no file"),
        (["predict", *pair, "--gt", tmp_path / "cut.pfm", *files["model"], "--out", out],
         f"{tmp_path / 'cut.pfm'}: truncated PFM"),
        (["predict", "--left", tmp_path / "zero.ppm", "--right", tmp_path / "zero.ppm",
          "--out", out], f"{tmp_path / 'zero.ppm'}: not an image Pillow can decode; no pair"),
        (["make-lists", "kitti2015", tmp_path / "nowhere", "-o", out],
         f"data set root folder {tmp_path / 'nowhere'} not found"),
        (["nosuchcommand"], "argument COMMAND: invalid choice: 'nosuchcommand'"),
    ]
    for result, (argv, message) in zip(run_batch(tmp_path, *(a for a, _ in cases)), cases):
        assert_error(result, 2, message)
        assert not result.stdout.strip(), result.stdout
    assert not out.exists()  # every command stopped before making its output folder


def test_a_real_process_reports_the_same_way(files, tmp_path):
    """``python -m gwcnet`` itself: the status and the one line of the convention."""
    proc = subprocess.run([sys.executable, "-m", "gwcnet", "predict", "--left", files["left"],
                           "--right", files["right"], "--maxdisp", "0"],
                          capture_output=True, text=True, env=ENV, cwd=tmp_path, timeout=300)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == ("gwcnet predict: error: argument --maxdisp: must be a positive "
                           "multiple of 16 (the network's stride), got 0 (see 'gwcnet predict "
                           "-h')\n")


def test_missing_command_module_is_reported(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "nothing", ("gwcnet._no_such_module", "x"))
    assert cli.main(["nothing"]) == 1
    assert capsys.readouterr().err == ("gwcnet: error: the 'nothing' command is not available "
                                       "in this installation (module gwcnet._no_such_module is "
                                       "missing)\n")


def test_outputs_that_cannot_be_written_are_refused_before_any_work(files, tmp_path):
    """A file where the output folder should be, or on its way: refused before the model is
    loaded (evaluate once ran every image first and then lost the metrics)."""
    blocker = tmp_path / "blocker"
    blocker.write_text("an earlier result\n")
    make_kitti_tree(tmp_path / "kitti", 2015, train_ids=(0,), test_ids=())
    pair = ["--left", files["left"], "--right", files["right"]]
    cases = [
        (["predict", *pair, *files["model"], "--out", blocker], f"--out {blocker} is a file"),
        (["predict", *pair, *files["model"], "--out", blocker / "sub"],
         f"--out {blocker / 'sub'} is under the file {blocker}, not a folder"),
        (["evaluate", *files["model"], "--out", blocker], f"--out {blocker} is a file"),
        (["demo", *files["model"], "--out", blocker / "sub"], f"is under the file {blocker}"),
        (["train", "--logdir", blocker, *TRAIN], f"--logdir {blocker} is a file, not a folder"),
        (["make-lists", "kitti2015", tmp_path / "kitti", "-o", blocker],
         f"--out {blocker} is a file"),
    ]
    for result, (argv, message) in zip(run_batch(tmp_path, *(a for a, _ in cases)), cases):
        assert_error(result, 2, message)
    assert blocker.read_text() == "an earlier result\n"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux capabilities")
def test_read_only_output_folder_is_refused(files, tmp_path):
    """Also as root (CI): the command runs without the capability that lets root write
    anywhere, as a user would."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        (result,) = run_batch(tmp_path, ["predict", "--left", files["left"], "--right",
                                         files["right"], *files["model"], "--out", folder],
                              preexec_fn=without_permission_override)
    finally:
        folder.chmod(0o755)
    assert_error(result, 2, f"--out {folder}: cannot write there (Permission denied)")


def test_checkpoints_that_are_not_gwcnet_or_are_damaged(files, tmp_path):
    """One message per kind of bad file, the same in predict, evaluate and train --loadckpt
    (train once gave a raw load_state_dict traceback); a damaged or non-finite file is never
    used."""
    why = {
        "empty": f"not a GwcNet checkpoint: {files['empty']} (the file is empty)",
        "text": f"not a GwcNet checkpoint: {files['text']} (not a file written by torch.save",
        "folder": f"not a GwcNet checkpoint: {files['folder']} (a folder)",
        "other": f"not a GwcNet checkpoint: {files['other']} (its 4 tensors are another "
                 f"network's",
        "damaged": f"checkpoint {files['damaged']} is damaged: its tensors do not match the "
                   f"sha256 stored in it",
        "nonfinite": f"checkpoint {files['nonfinite']} is unusable: 1 tensor(s) hold "
                     f"non-finite values (NaN or inf): state_dict['dres0.0.0.weight']",
        "misfit": f"checkpoint {files['misfit']} does not fit gwcnet-gc",
    }
    pair = ["--left", files["left"], "--right", files["right"]]
    common = ["--impl", "reference", "--device", "cpu", "--out", tmp_path / "out"]
    cases = []
    for name, message in why.items():
        cases += [(["predict", *pair, "--loadckpt", files[name], *common], message),
                  (["evaluate", "--loadckpt", files[name], *common], message),
                  (["train", "--logdir", tmp_path / f"log_{name}", *TRAIN_DATA, "--loadckpt",
                    files[name]], message)]
    cases += [
        (["train", "--logdir", tmp_path / "log_g", *TRAIN_DATA, "--model", "gwcnet-g",
          "--loadckpt", files["ckpt"]],
         f"--model gwcnet-g but checkpoint {files['ckpt']} holds gwcnet-gc"),
        (["predict", *pair, "--model", "gwcnet-g", "--loadckpt", files["ckpt"], *common],
         f"--model gwcnet-g but checkpoint {files['ckpt']} holds a gwcnet-gc"),
        (["predict", *pair, "--loadckpt", tmp_path / "none.ckpt", *common],
         f"checkpoint file not found: {tmp_path / 'none.ckpt'}"),
    ]
    before = snapshot(files["ckpt"].parent)
    for result, (argv, message) in zip(run_batch(tmp_path, *(a for a, _ in cases)), cases):
        assert_error(result, 2, message)
    assert snapshot(files["ckpt"].parent) == before
    assert not (tmp_path / "out").exists()


# -------------------------------------------------------------------------------- predict

def test_batch_predict_checks_every_pair_before_running_any(files, tmp_path):
    """A bad pair in the middle of a batch once stopped it after earlier outputs were
    overwritten, with a stale predictions.json; now nothing runs and nothing is touched."""
    data = tmp_path / "data"
    for name, seed in (("a", 0), ("b", 1), ("c", 2)):
        write_pair(data, name, seed=seed, gt_size=(24, 36) if name == "c" else None)
    write_pair(tmp_path / "wide", "b", w=44)
    shutil.copy(tmp_path / "wide" / "b_r.png", data / "b_r.png")  # b: 40 vs 44 px wide
    out = tmp_path / "out"
    out.mkdir()
    (out / "predictions.json").write_text('{"an": "earlier run"}')
    (out / "a_l_disp.pfm").write_bytes(b"an earlier result")
    before = snapshot(out)
    listing = tmp_path / "list.txt"
    listing.write_text("a_l.png a_r.png\nmissing_l.png a_r.png\n")
    (bad_globs, bad_list) = run_batch(
        tmp_path,
        ["predict", "--left", data / "*_l.png", "--right", data / "*_r.png", "--gt",
         data / "*_gt.png", *files["model"], "--out", out],
        ["predict", "--list", listing, "--root", data, *files["model"], "--out", out])
    assert_error(bad_globs, 2, f"{data / 'b_l.png'} is 40x24 but {data / 'b_r.png'} is 44x24 "
                               f"(and 1 more bad pair(s)); no pair was run")
    assert_error(bad_list, 2, f"file not found: {data / 'missing_l.png'}; no pair was run")
    assert snapshot(out) == before


def test_predict_accepts_folders_and_reports_a_pair_that_fails_to_decode(files, tmp_path):
    """Folders of pairs are matched in sorted order; a file whose header is fine but whose
    data is not is skipped and reported, and predictions.json says what was done."""
    left, right = tmp_path / "left", tmp_path / "right"
    for name, seed in (("a", 0), ("b", 1)):
        lf, rf, _ = write_pair(tmp_path / "pairs", name, seed=seed)
        left.mkdir(exist_ok=True)
        right.mkdir(exist_ok=True)
        shutil.copy(lf, left / f"{name}.png")
        shutil.copy(rf, right / f"{name}.png")
    whole = (left / "b.png").read_bytes()
    (left / "b.png").write_bytes(whole[:len(whole) // 2])  # the header survives
    out = tmp_path / "out"
    (result,) = run_batch(tmp_path, ["predict", "--left", left, "--right", right,
                                     *files["model"], "--out", out])
    line = assert_error(result, 1, f"1 of 2 pair(s) failed, first: {left / 'b.png'}: ",
                        f"the others were written, see {out / 'predictions.json'}")
    assert "gwcnet predict: warning: b skipped" in result.stderr.replace(line, "")
    report = json.loads((out / "predictions.json").read_text())
    assert report["status"] == "failed" and report["pairs_total"] == 2
    assert [p["left"] for p in report["pairs"]] == [str(left / "a.png")]
    assert len(report["failed"]) == 1 and str(left / "b.png") in report["failed"][0]
    assert (out / "a_disp.pfm").is_file() and not (out / "b_disp.pfm").exists()


def test_interrupted_predict_and_evaluate_write_what_was_done(files, tmp_path):
    """SIGTERM during a batch predict and Ctrl-C during evaluate: each stops with 128 + the
    signal, writes the JSON of the pairs / images done (evaluate: beside the report of an
    earlier complete run), and says so in one line."""
    data = tmp_path / "data"
    data.mkdir()
    for k in range(40):
        shutil.copy(files["left"], data / f"p{k:02d}.png")
    out = tmp_path / "pred"
    run = start(["predict", "--left", data, "--right", data, *files["model"], "--out", out],
                tmp_path)
    run.wait_until(lambda: any(out.glob("*_color.png")), "the first pair was written")
    run.proc.send_signal(signal.SIGTERM)
    result = run.finish()
    report = json.loads((out / "predictions.json").read_text())
    done = len(report["pairs"])
    assert report["status"] == "interrupted" and 1 <= done < 40
    assert_error(result, 143, f"interrupted by SIGTERM: {done} of 40 pair(s) done; their "
                              f"outputs and {out / 'predictions.json'} were written")

    out = tmp_path / "eval"
    out.mkdir()
    (out / "report_synthetic_val.json").write_text("an earlier complete report")
    run = start(["evaluate", *files["model"], "--synthetic-samples", "2000",
                 "--synthetic-size", "32x64", "--no-progress", "--out", out], tmp_path)
    run.wait_until(lambda: any(line.startswith("evaluating ") for line in run.stdout),
                   "the evaluation started")
    time.sleep(1.0)
    run.proc.send_signal(signal.SIGINT)
    result = run.finish()
    partial = out / "report_synthetic_val_interrupted.json"
    report = json.loads(partial.read_text())
    assert report["interrupted"] == signal.SIGINT and report["images_total"] == 2000
    assert report["images"] < 2000
    assert "**interrupted**" in partial.with_suffix(".md").read_text()
    assert (out / "report_synthetic_val.json").read_text() == "an earlier complete report"
    assert_error(result, 130, f"interrupted by SIGINT: {report['images']} of 2000 images "
                              f"evaluated; partial report in {partial}")


# ------------------------------------------------------------------------------- evaluate

def test_evaluate_prints_the_metrics_before_writing_the_report(files, tmp_path):
    """A report that cannot be written (a folder in its place) fails after the run, with
    status 1, but the metrics are already on stdout."""
    out = tmp_path / "out"
    (out / "report_synthetic_val.json").mkdir(parents=True)
    (result,) = run_batch(tmp_path, ["evaluate", *files["model"], "--synthetic-samples", "2",
                                     "--synthetic-size", "32x64", "--no-progress", "--out", out])
    assert_error(result, 1, f"{out / 'report_synthetic_val.json'}: Is a directory")
    assert re.search(r"synthetic val: 2 images  EPE \d+\.\d+ px  D1", result.stdout)
    assert not list(out.glob(".*.tmp"))


# ----------------------------------------------------------------------------- make-lists

def test_make_lists_leaves_out_and_counts_incomplete_samples(tmp_path):
    """KITTI pairs whose right view or ground truth is missing (once listed), a Scene Flow
    frame without disparity (once dropped without a count), a Middlebury scene without
    calib.txt (once listed)."""
    kitti, flow, midd = tmp_path / "kitti", tmp_path / "sceneflow", tmp_path / "middlebury"
    make_kitti_tree(kitti, 2015, train_ids=(0, 1, 2, 6))
    (kitti / "training" / "image_3" / "000001_10.png").unlink()
    (kitti / "training" / "disp_occ_0" / "000002_10.png").unlink()
    make_sceneflow_tree(flow)
    (flow / "disparity" / "TRAIN" / "A" / "0000" / "left" / "0007.pfm").unlink()
    make_middlebury_tree(midd)
    (midd / "trainingQ" / "Motorcycle" / "calib.txt").unlink()
    lists = tmp_path / "lists"
    results = run_batch(tmp_path, ["make-lists", "kitti2015", kitti, "-o", lists],
                        ["make-lists", "sceneflow", flow, "-o", lists],
                        ["make-lists", "middlebury", midd, "-o", lists])
    warnings = {  # the first incomplete sample of the first list (kitti: train, val, ...)
        "kitti2015": "left out 2 incomplete sample(s) with missing files, e.g. "
                     "training/image_2/000002_10.png: missing "
                     "training/disp_occ_0/000002_10.png",
        "sceneflow": "left out 1 incomplete sample(s) with missing files, e.g. "
                     "frames_finalpass/TRAIN/A/0000/left/0007.png: missing "
                     "disparity/TRAIN/A/0000/left/0007.pfm",
        "middlebury": "left out 1 incomplete sample(s) with missing files, e.g. "
                      "trainingQ/Motorcycle: missing trainingQ/Motorcycle/calib.txt",
    }
    for result in results:
        assert result.code == 0, result.stderr
        assert result.stderr == f"gwcnet make-lists: warning: {warnings[result.argv[1]]}\n"
    trainval = [e.left for e in read_list(lists / "kitti15_trainval.txt")]
    assert trainval == ["training/image_2/000000_10.png", "training/image_2/000006_10.png"]
    assert f"{lists / 'kitti15_trainval.txt'}: 2 samples" in results[0].stdout
    assert len(read_list(lists / "sceneflow_finalpass_train.txt")) == 5
    assert [e.left for e in read_list(lists / "middleburyQ_train.txt")] == [
        "trainingQ/Adirondack/im0.png"]


# ---------------------------------------------------------------------------------- train

@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A run of 2 steps (a checkpoint after each), by a real ``python -m gwcnet train``."""
    logdir = tmp_path_factory.mktemp("cli_train") / "run"
    proc = subprocess.run([sys.executable, "-m", "gwcnet", "train", "--logdir", str(logdir),
                           *TRAIN, "--max-steps", "2", "--save-every", "1"],
                          capture_output=True, text=True, env=ENV, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return logdir


def test_train_reports_peak_memory_on_the_cpu(trained):
    """Once "peak memory 0.00 GiB": on the CPU the run reports its resident memory."""
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["peak_memory_kind"] == "process RSS" and summary["peak_memory_gib"] > 0.05
    assert summary["peak_rss_bytes"][0] > 50 * 2 ** 20
    line = [ln for ln in (trained / "train.log").read_text().splitlines() if "done (" in ln][-1]
    assert re.search(r"peak memory (\d+\.\d\d) GiB \(process RSS\)", line)
    assert "peak memory 0.00 GiB" not in line


def test_train_resume_limits_damage_and_leftovers(trained, tmp_path):
    """--resume with --max-steps below the run's step (once "nan steps/s" and a new
    summary.json), at its step (nothing to do), from a damaged checkpoint (once trained on
    and saved NaN over it), and over leftovers of a killed checkpoint write (once never
    cleaned)."""
    runs = {}
    for name in ("below", "at_end", "damaged", "leftovers"):
        runs[name] = tmp_path / name
        shutil.copytree(trained, runs[name])
    _damage(runs["damaged"] / "checkpoint_latest.ckpt", b"\xff" * 8)  # NaN bytes
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    stale = [runs["leftovers"] / f".checkpoint_latest.ckpt.{dead}.0123abcd.tmp",
             runs["leftovers"] / f".summary.json.{dead}.89abcdef.tmp"]
    for path in stale:
        path.write_bytes(b"half a checkpoint")
    alive = runs["leftovers"] / f".checkpoint_latest.ckpt.{os.getpid()}.fedcba98.tmp"
    alive.write_bytes(b"being written by a live process")
    before = {name: snapshot(path) for name, path in runs.items()}

    results = run_batch(
        tmp_path,
        ["train", "--logdir", runs["below"], *TRAIN, "--resume", "--max-steps", "1"],
        ["train", "--logdir", runs["at_end"], *TRAIN, "--resume", "--max-steps", "2"],
        ["train", "--logdir", runs["damaged"], *TRAIN, "--resume", "--max-steps", "3"],
        ["train", "--logdir", runs["leftovers"], *TRAIN, "--resume", "--max-steps", "3"])
    below, at_end, damaged, leftovers = results

    assert_error(below, 2, f"--resume: --max-steps 1 is below step 2, where the run in "
                           f"{runs['below']} already is")
    assert at_end.code == 0 and "nothing to do" in at_end.stderr, at_end.stderr
    assert_error(damaged, 2, f"checkpoint {runs['damaged'] / 'checkpoint_latest.ckpt'} is "
                             f"damaged")
    for name in ("below", "at_end", "damaged"):
        now = snapshot(runs[name])
        for path in ("checkpoint_latest.ckpt", "summary.json"):
            assert now[Path(path)] == before[name][Path(path)], (name, path)

    assert leftovers.code == 0, leftovers.stderr
    assert not any(p.exists() for p in stale) and alive.exists()
    for path in stale:
        assert f"removed {path}, left by a process killed while writing it" in leftovers.stderr
    assert gwcnet.read_checkpoint(runs["leftovers"] / "checkpoint_latest.ckpt").step == 3
