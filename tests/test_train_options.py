"""``gwcnet train`` options on the CPU: ``--amp``, ``--sync-bn`` (refused), ``--deterministic``,
a data set read from a list file, ``--max-bad-samples``.  A tiny network on 32x64 crops of
synthetic scenes or small KITTI trees: each run takes a second or two."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import torch

from cli_helpers import Result, assert_error
from data_trees import make_kitti_tree
from dtype_probe import ConvolutionDtypes
from gwcnet import cli
from gwcnet.data.lists import ListEntry, write_list
from gwcnet.training import LATEST
from gwcnet.training import step as training_step

TINY = ["--crop", "32x64", "--maxdisp", "16", "--model", "gwcnet-g", "--base-channels", "2",
        "--impl", "reference", "--no-progress", "--device", "cpu", "--no-tensorboard",
        "--no-val", "--batch-size", "1"]


def _train(capsys, logdir: Path, *argv) -> Result:
    """``gwcnet train --logdir logdir TINY ARGV`` in this process."""
    capsys.readouterr()
    command = ["train", "--logdir", str(logdir), *TINY, *map(str, argv)]
    code = cli.main(command)
    out, err = capsys.readouterr()
    return Result(command, code, out, err)


def _summary(logdir: Path) -> dict:
    return json.loads((logdir / "summary.json").read_text())


def _kitti(root: Path, ids, unreadable=()) -> Path:
    """A KITTI 2015 tree of training images ``ids`` (48x80), the left view of each of
    ``unreadable`` not an image."""
    make_kitti_tree(root, 2015, train_ids=ids, test_ids=(), h=48, w=80)
    for i in unreadable:
        (root / "training" / "image_2" / f"{i:06d}_10.png").write_bytes(b"not a png")
    return root


# |first loss - float32's| / float32's of a step on the same synthetic scene: 0.72% measured
# for bf16 (8 significant bits), 0.073% for fp16 (11): the forward's rounding, amplified by the
# network's saturated soft-argmin at its initial weights.
AMP_LOSS_RTOL = {"bf16": 2e-2, "fp16": 2e-3}


def test_amp_trains_in_its_dtype_with_a_first_loss_close_to_float32(tmp_path, capsys):
    dtypes, losses = {}, {}
    for amp in ("none", "bf16", "fp16"):
        with ConvolutionDtypes() as convolutions:
            result = _train(capsys, tmp_path / amp, "--amp", amp, "--max-steps", "1",
                            "--synthetic-size", "1")
        assert result.code == 0, result.stderr[-3000:]
        dtypes[amp] = convolutions.dtypes
        with open(tmp_path / amp / "steps.csv", newline="") as f:
            (row,) = csv.DictReader(f)
        losses[amp] = float(row["loss"])
    assert dtypes == {"none": {torch.float32}, "bf16": {torch.bfloat16},
                      "fp16": {torch.float16}}
    for amp, rtol in AMP_LOSS_RTOL.items():
        error = abs(losses[amp] / losses["none"] - 1)
        assert 0 < error < rtol, (amp, losses)


def test_sync_bn_on_the_cpu_is_refused_in_one_line(tmp_path, capsys):
    result = _train(capsys, tmp_path / "run", "--sync-bn", "--max-steps", "1",
                    "--synthetic-size", "1")
    assert_error(result, 2, "--sync-bn needs CUDA devices")
    assert not (tmp_path / "run" / LATEST).exists()


def test_deterministic_turns_deterministic_algorithms_on_during_the_steps(tmp_path, capsys,
                                                                          monkeypatch):
    """What each step runs under, with and without --deterministic (warn only: an operation
    without a deterministic implementation warns instead of ending the run)."""
    seen = []
    real_step = training_step.TrainStep.__call__

    def step(self, *args, **kwargs):
        seen.append((torch.are_deterministic_algorithms_enabled(),
                     torch.is_deterministic_algorithms_warn_only_enabled(),
                     torch.backends.cudnn.benchmark))
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(training_step.TrainStep, "__call__", step)
    before = (torch.are_deterministic_algorithms_enabled(),
              torch.is_deterministic_algorithms_warn_only_enabled(), torch.backends.cudnn.benchmark)
    try:
        torch.use_deterministic_algorithms(False)
        for flag in ([], ["--deterministic"]):
            result = _train(capsys, tmp_path / str(len(flag)), *flag, "--max-steps", "1",
                            "--synthetic-size", "1")
            assert result.code == 0, result.stderr[-3000:]
    finally:  # the run leaves the process-wide switches as it set them
        torch.use_deterministic_algorithms(before[0], warn_only=before[1])
        torch.backends.cudnn.benchmark = before[2]
    assert seen == [(False, False, before[2]), (True, True, False)]


def test_training_on_a_list_file_reads_the_listed_samples_only(tmp_path, capsys):
    """The list names images 0 and 1 (a validation image: discovery leaves it out of the
    training split); image 2, which discovery would add, is unreadable.  One epoch is two steps
    and reads no bad sample."""
    root = _kitti(tmp_path / "kitti", ids=(0, 1, 2), unreadable=(2,))
    listed = [ListEntry(f"training/image_2/{i:06d}_10.png", f"training/image_3/{i:06d}_10.png",
                        f"training/disp_occ_0/{i:06d}_10.png") for i in (1, 0)]
    write_list(tmp_path / "train.txt", listed)
    logdir = tmp_path / "run"
    result = _train(capsys, logdir, "--dataset", "kitti2015", "--datapath", root,
                    "--trainlist", tmp_path / "train.txt", "--epochs", "1")
    assert result.code == 0, result.stderr[-3000:]
    summary = _summary(logdir)
    assert summary["dataset"] == "kitti2015" and summary["status"] == "completed"
    assert summary["step"] == 2 and summary["bad_samples"] == 0


def test_max_bad_samples_stops_the_run_after_more_than_n(tmp_path, capsys):
    """Training images 0, 2, 3, 4; 2 and 4 are unreadable, so an epoch replaces two samples
    (each by the next one): --max-bad-samples 2 finishes the epoch, 1 stops the run with the
    documented error at the second."""
    root = _kitti(tmp_path / "kitti", ids=(0, 2, 3, 4), unreadable=(2, 4))
    common = ["--dataset", "kitti2015", "--datapath", root, "--epochs", "1"]
    done = _train(capsys, tmp_path / "two", *common, "--max-bad-samples", "2")
    assert done.code == 0, done.stderr[-3000:]
    summary = _summary(tmp_path / "two")
    assert summary["status"] == "completed" and summary["step"] == 4
    assert summary["bad_samples"] == 2
    log = (tmp_path / "two" / "train.log").read_text()
    assert all(f"{i:06d}_10.png" in log for i in (2, 4))  # the log names each file

    stopped = _train(capsys, tmp_path / "one", *common, "--max-bad-samples", "1")
    assert_error(stopped, 1, "2 unreadable samples so far, more than --max-bad-samples 1",
                 "the log names each file")
