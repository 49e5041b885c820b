"""`gwcnet train` on the CPU: overfitting, exact resume, non-finite steps, logging, signals."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import sys
import time
from pathlib import Path

import pytest
import torch

from cli_helpers import start
from gwcnet import cli, read_checkpoint
from gwcnet.cli import train
from gwcnet.training import LATEST, Trainer, TrainingError, run_training
from gwcnet.training import step as training_step
from gwcnet.model.network import LOSS_WEIGHTS
from gwcnet.training.schedule import learning_rate, parse_lrepochs

# A tiny network on tiny crops: a step takes a fraction of a second on the CPU.
TINY = ["--crop", "32x64", "--maxdisp", "16", "--model", "gwcnet-g", "--base-channels", "2",
        "--impl", "reference", "--no-progress", "--device", "cpu"]


def run(tmp_path: Path, name: str, *extra: str) -> dict:
    args = train.parse_args(["--logdir", str(tmp_path / name), *TINY, *extra])
    return run_training(args)


def steps_csv(logdir: Path) -> list[dict]:
    with open(logdir / "steps.csv", newline="") as f:
        return list(csv.DictReader(f))


def weights(path: Path) -> dict:
    return read_checkpoint(path).state_dict


def test_lrepochs_schedule():
    milestones, factor = parse_lrepochs("10,12,14,16:2")
    assert (milestones, factor) == ([10, 12, 14, 16], 2.0)
    lrs = [learning_rate(1e-3, e, milestones, factor) for e in (0, 9, 10, 12, 15, 16)]
    assert lrs == pytest.approx([1e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5])
    assert learning_rate(1e-3, 250, *parse_lrepochs("200:10")) == pytest.approx(1e-4)
    for bad in ("10,12", "a:2", "10:0", ":2"):
        with pytest.raises(ValueError, match="--lrepochs"):
            parse_lrepochs(bad)


def test_paper_defaults():
    a = train.parse_args(["--logdir", "x"])
    assert (a.lr, a.lrepochs, a.epochs, a.batch_size, a.crop, a.dataset, a.amp) == (
        1e-3, "10,12,14,16:2", 16, 16, "256x512", "synthetic", "none")
    assert LOSS_WEIGHTS == (0.5, 0.5, 0.7, 1.0)


def test_overfits_a_fixed_batch_and_logs(tmp_path):
    """Two synthetic scenes form the only batch: the loss must fall clearly."""
    summary = run(tmp_path, "fit", "--batch-size", "2", "--synthetic-size", "2", "--lr", "1e-2",
                  "--max-steps", "10", "--epochs", "100", "--lrepochs", "100:2",
                  "--log-every", "5", "--image-every", "10", "--val-samples", "2",
                  "--save-every", "1000")
    logdir = tmp_path / "fit"
    losses = [float(r["loss"]) for r in steps_csv(logdir)]
    assert len(losses) == 10 and summary["step"] == 10 and summary["status"] == "max_steps"
    assert losses[-1] < 0.5 * losses[0], losses
    assert summary["first_losses"] == pytest.approx(losses)
    assert summary["steps_per_s"] > 0 and summary["world_size"] == 1
    assert summary["validation"]["images"] == 2 and summary["validation"]["epe"] > 0
    on_disk = json.loads((logdir / "summary.json").read_text())
    assert on_disk["step"] == 10 and on_disk["peak_memory_allocated_bytes"] == [0]
    # Every epoch (one step each here) leaves the authors' per-epoch checkpoint.
    assert (logdir / "checkpoint_000009.ckpt").is_file()
    assert os.path.samefile(logdir / "checkpoint_000009.ckpt", logdir / LATEST)
    # TensorBoard scalars (losses, metrics, lr) and images.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(logdir), size_guidance={"images": 0}).Reload()
    tags = acc.Tags()
    for tag in ("train/loss", "train/loss3", "train/lr", "train/epe", "train/d1",
                "train/thres1", "train/thres3", "val/epe", "val/d1"):
        assert tag in tags["scalars"], tag
    assert [e.step for e in acc.Scalars("train/loss")] == [1, 5, 10]
    assert {"train/left", "train/disp_est", "train/error"} <= set(tags["images"])
    assert "validation after step 10" in (logdir / "train.log").read_text()


def _same_state(a: Path, b: Path) -> None:
    ca, cb = read_checkpoint(a), read_checkpoint(b)
    assert ca.step == cb.step
    for key, value in ca.state_dict.items():
        assert torch.equal(value, cb.state_dict[key]), key
    sa, sb = ca.extra["optimizer"]["state"], cb.extra["optimizer"]["state"]
    for i in sa:
        for k in sa[i]:
            assert torch.equal(sa[i][k], sb[i][k]), (i, k)


RESUME = ["--batch-size", "1", "--synthetic-size", "3", "--epochs", "3", "--lrepochs", "1:2",
          "--save-every", "2", "--no-val", "--no-tensorboard"]


def test_crash_and_resume_match_an_uninterrupted_run(tmp_path, monkeypatch):
    """3 steps per epoch, lr halved after epoch 0.  A run that crashes in step 5 (its last
    checkpoint: step 4, in the middle of epoch 1), is resumed to step 5 (a clean --max-steps
    stop) and again to step 6 ends bit-identical to a run that never stopped (and that loaded
    its data in 2 worker processes, the others in this one)."""
    run(tmp_path, "whole", *RESUME, "--max-steps", "6", "--workers", "2")

    real_step = Trainer.train_step
    calls = []

    def crashing(self, batch, stop):
        calls.append(1)
        if len(calls) == 5:
            raise RuntimeError("simulated crash")
        return real_step(self, batch, stop)

    monkeypatch.setattr(Trainer, "train_step", crashing)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(tmp_path, "broken", *RESUME, "--max-steps", "6")
    monkeypatch.setattr(Trainer, "train_step", real_step)
    broken = tmp_path / "broken"
    assert read_checkpoint(broken / LATEST).extra["batch_in_epoch"] == 1
    assert len(steps_csv(broken)) == 4
    first = run(tmp_path, "broken", *RESUME, "--max-steps", "5", "--resume")
    assert first["start_step"] == 4 and first["step"] == 5 and first["status"] == "max_steps"
    second = run(tmp_path, "broken", *RESUME, "--max-steps", "6", "--resume")
    assert second["start_step"] == 5 and second["steps_this_run"] == 1
    _same_state(tmp_path / "whole" / LATEST, broken / LATEST)
    whole_rows, broken_rows = steps_csv(tmp_path / "whole"), steps_csv(broken)
    assert [r["step"] for r in broken_rows] == [str(i) for i in range(1, 7)]
    assert [r["loss"] for r in broken_rows] == [r["loss"] for r in whole_rows]
    assert [r["lr"] for r in whole_rows] == ["0.001"] * 3 + ["0.0005"] * 3


def test_resume_refuses_changed_data_settings(tmp_path):
    run(tmp_path, "r", *RESUME, "--max-steps", "1")
    with pytest.raises(TrainingError, match="--seed"):
        run(tmp_path, "r", *RESUME, "--max-steps", "2", "--resume", "--seed", "5")


def test_nonfinite_loss_skips_the_step(tmp_path, monkeypatch):
    """Step 2's loss is NaN: its update is not applied (weights, BatchNorm statistics and Adam
    state equal those after step 1); always-NaN losses stop the run with a clear error."""
    base = ["--batch-size", "1", "--synthetic-size", "4", "--no-val", "--no-tensorboard",
            "--save-every", "1000"]
    run(tmp_path, "one", *base, "--max-steps", "1")
    real_loss = training_step.disparity_loss
    calls = []

    def nan_in_step_2(preds, gt, maxdisp, weights):
        calls.append(1)
        loss = real_loss(preds, gt, maxdisp, weights)
        # 4 outputs per step: calls 5..8 belong to step 2.
        return loss * float("nan") if 5 <= len(calls) <= 8 else loss

    monkeypatch.setattr(training_step, "disparity_loss", nan_in_step_2)
    summary = run(tmp_path, "two", *base, "--max-steps", "2")
    assert summary["skipped_nonfinite"] == 1
    rows = steps_csv(tmp_path / "two")
    assert rows[1]["skipped"] == "1" and rows[0]["skipped"] == "0"
    one, two = read_checkpoint(tmp_path / "one" / LATEST), read_checkpoint(
        tmp_path / "two" / LATEST)
    for key, value in one.state_dict.items():
        assert torch.equal(value, two.state_dict[key]), key  # includes BN running stats
    assert two.extra["optimizer"]["state"][0]["step"] == 1


def test_nonfinite_limit_message(tmp_path, monkeypatch, capsys):
    real_loss = training_step.disparity_loss
    monkeypatch.setattr(training_step, "disparity_loss", lambda *a: real_loss(*a) * float("inf"))
    assert cli.main(["train", "--logdir", str(tmp_path / "nan"), *TINY, "--batch-size", "1",
                     "--synthetic-size", "4", "--no-val", "--no-tensorboard", "--max-steps",
                     "5", "--max-nonfinite", "1"]) == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("gwcnet train: error: 2 consecutive steps had a non-finite loss")
    assert "--max-nonfinite 1" in last
    assert len(steps_csv(tmp_path / "nan")) == 2


def test_amp_modes_and_missing_tensorboard(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails
    for amp in ("bf16", "fp16"):
        summary = run(tmp_path, amp, "--batch-size", "1", "--synthetic-size", "2",
                      "--max-steps", "1", "--no-val", "--amp", amp)
        assert summary["amp"] == amp and summary["step"] == 1
        log = (tmp_path / amp / "train.log").read_text()
        assert "TensorBoard logging is off" in log and "tensorboard" in log
        assert not list((tmp_path / amp).glob("events.out.tfevents*"))
    ckpt = read_checkpoint(tmp_path / "fp16" / LATEST)
    assert ckpt.extra["scaler"]["scale"] > 0


def test_finetune_from_checkpoint_and_argument_errors(tmp_path):
    run(tmp_path, "pre", *RESUME, "--max-steps", "1")
    pre = tmp_path / "pre" / LATEST
    summary = run(tmp_path, "ft", *RESUME, "--max-steps", "1", "--loadckpt", str(pre),
                  "--lr", "1e-4")
    assert summary["start_step"] == 0  # weights only: a new schedule
    with pytest.raises(ValueError, match="--base-channels 4 but checkpoint"):
        run(tmp_path, "ft2", *RESUME, "--max-steps", "1", "--loadckpt", str(pre),
            "--base-channels", "4")
    with pytest.raises(ValueError, match="divisible"):
        run(tmp_path, "bad", "--batch-size", "3", "--accum-steps", "2")
    with pytest.raises(ValueError, match="multiples of 16"):
        run(tmp_path, "bad", "--crop", "30x64")


def _start_training(tmp_path: Path, logdir: Path, *extra: str):
    """``python -m gwcnet train`` in the background, its output collected as it comes."""
    return start(["train", "--logdir", logdir, *TINY, "--batch-size", "1", "--synthetic-size",
                  "50", "--no-val", "--no-tensorboard", *extra], tmp_path)


def test_sigterm_stops_after_the_step_in_progress(tmp_path):
    """A real process gets SIGTERM mid-run: it finishes the step in progress (or, between
    steps, stops at once), as its message says -- not one step later --, writes the checkpoint
    of that step and exits with 143."""
    logdir = tmp_path / "sig"
    run = _start_training(tmp_path, logdir, "--save-every", "1000")
    run.wait_until(lambda: (logdir / "steps.csv").is_file() and len(steps_csv(logdir)) >= 1,
                   "the first step")
    run.proc.send_signal(signal.SIGTERM)
    result = run.finish()
    out = result.stderr
    assert result.code == 143 and "Traceback" not in out, out[-3000:]
    said = re.search(r"received SIGTERM (?:during step (\d+): stopping when it ends|after step "
                     r"(\d+), between steps: stopping now)", out)
    assert said, out[-3000:]
    step = int(said[1] or said[2])
    assert f"stopped by SIGTERM after step {step}; checkpoint" in out
    assert read_checkpoint(logdir / LATEST).step == step == len(steps_csv(logdir))
    assert json.loads((logdir / "summary.json").read_text())["status"] == "interrupted"


# Step 2 waits for the first Ctrl-C, then stays in the step for a minute: the second Ctrl-C
# always lands in a step, and a run that ignored it would end a minute later, orderly.
_HOLD_STEP_TWO = """
import time
from gwcnet.training.trainer import Trainer
_step = Trainer.train_step
def held(self, batch, stop_requested):
    if self.step == 1:
        deadline = time.monotonic() + 60
        while not stop_requested() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(60)
    return _step(self, batch, stop_requested)
Trainer.train_step = held
"""


def test_a_second_ctrl_c_stops_at_once_without_a_traceback(tmp_path):
    """The first Ctrl-C asks for a stop after the step; a second one, during that step, stops
    at once: status 130 within seconds, one line saying what is on disk (step 1's checkpoint),
    no temporary file left."""
    logdir = tmp_path / "twice"
    run = start(["train", "--logdir", logdir, *TINY, "--batch-size", "1", "--synthetic-size",
                 "50", "--no-val", "--no-tensorboard", "--save-every", "1"], tmp_path,
                preamble=_HOLD_STEP_TWO)
    run.wait_until(lambda: (logdir / LATEST).is_file(), "the first step's checkpoint")
    run.proc.send_signal(signal.SIGINT)
    run.wait_until(lambda: any("received SIGINT during step 2" in line for line in run.stderr),
                   "the first Ctrl-C was taken")
    sent = time.monotonic()
    run.proc.send_signal(signal.SIGINT)
    result = run.finish()
    assert time.monotonic() - sent < 30, "the second Ctrl-C did not stop the run at once"
    out = result.stderr
    assert result.code == 130 and "Traceback" not in out, out[-3000:]
    last = out.strip().splitlines()[-1]
    assert re.fullmatch(r"gwcnet train: interrupted by SIGINT: second SIGINT: stopped at once "
                        r"with 1 step\(s\) done; the last checkpoint is .*checkpoint_latest"
                        r"\.ckpt \(step 1\)", last), last
    assert read_checkpoint(logdir / LATEST).step == 1
    assert not list(logdir.glob(".*.tmp"))


def test_weights_that_became_non_finite_are_never_saved(tmp_path, monkeypatch, capsys):
    """A step that leaves NaN weights (not caught by the non-finite loss and gradient checks)
    ends the run with status 1 and keeps the last good checkpoint."""
    real_step = Trainer.train_step

    def poisoning(self, batch, stop):
        result = real_step(self, batch, stop)
        if self.step == 1:  # in the second step
            with torch.no_grad():
                next(self.net.parameters()).fill_(float("nan"))
        return result

    monkeypatch.setattr(Trainer, "train_step", poisoning)
    logdir = tmp_path / "nan"
    rc = cli.main(["train", "--logdir", str(logdir), *TINY, *RESUME, "--max-steps", "3",
                   "--save-every", "1"])
    assert rc == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"gwcnet train: error: step 2: refusing to write checkpoint "
                           f"{logdir / LATEST}: 1 tensor(s) hold non-finite values (NaN or inf)"), last
    assert last.endswith(f"the last good state is in {logdir / LATEST} (step 1)")
    assert read_checkpoint(logdir / LATEST).step == 1


def test_new_run_refuses_a_used_logdir(tmp_path):
    run(tmp_path, "used", *RESUME, "--max-steps", "1")
    with pytest.raises(TrainingError, match="already holds a run.*--resume"):
        run(tmp_path, "used", *RESUME, "--max-steps", "1")
