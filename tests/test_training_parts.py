"""The parts of a training run tested alone, on the CPU: the schedule, the state of a
checkpoint (RNG states, optimizer, resume checks, writing), the step (a non-finite step
leaves the model and optimizer as they were), its limits, the step log and the summary."""

from __future__ import annotations

import argparse
import csv
import logging
import math
import random

import numpy as np
import pytest
import torch

from gwcnet.model.network import build_model
from gwcnet.training import step as training_step
from gwcnet.training.distributed import Runtime
from gwcnet.training.logs import STEP_FIELDS, RunLog, truncate_logs
from gwcnet.training.schedule import final_step
from gwcnet.training.state import (LATEST, Checkpoints, TrainingError, check_resume,
                                   restore_training_state, rng_state, set_rng_state,
                                   training_state)
from gwcnet.training.step import StepLimits, TrainStep
from gwcnet.training.summary import memory_summary, throughput

CPU = Runtime(rank=0, world_size=1, local_rank=0, device=torch.device("cpu"))


def _draw() -> tuple:
    return random.random(), float(np.random.rand()), float(np.random.randn()), torch.rand(3)


def test_final_step_and_its_limits(tmp_path):
    assert final_step(3, 4, None, 0, tmp_path) == 12
    assert final_step(3, 4, 5, 5, tmp_path) == 5
    assert final_step(3, 4, 50, 0, tmp_path) == 12  # the epochs end first
    with pytest.raises(ValueError, match=r"--max-steps 5 is below step 6"):
        final_step(3, 4, 5, 6, tmp_path)
    with pytest.raises(ValueError, match=r"--epochs 1 \(4 steps\) is below step 6"):
        final_step(1, 4, None, 6, tmp_path)


def test_rng_state_round_trip():
    np.random.randn()  # a cached Gaussian is part of NumPy's state
    state = rng_state()
    first = _draw()
    set_rng_state(state)
    again = _draw()
    assert first[:3] == again[:3] and torch.equal(first[3], again[3])


def _optimizer_after_one_step() -> torch.optim.Optimizer:
    layer = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(layer.parameters(), lr=1e-3)
    layer(torch.ones(1, 2)).sum().backward()
    opt.step()
    return opt


def test_training_state_round_trip():
    args = argparse.Namespace(seed=1, crop=(32, 64), func=print)
    opt, scaler = _optimizer_after_one_step(), torch.amp.GradScaler("cpu", enabled=False)
    counts = {"bad_samples": 2}
    extra = training_state(args, 1, opt, scaler, counts, epoch=3, batch_in_epoch=1, step=13)
    assert extra["kind"] == "gwcnet-train" and extra["scaler"] is None
    assert extra["args"] == {"seed": 1, "crop": [32, 64]}  # as a checkpoint stores them
    expected = _draw()
    fresh = torch.optim.Adam(torch.nn.Linear(2, 2).parameters(), lr=1e-3)
    counts_now = {"bad_samples": 0, "amp_overflow": 0}
    assert restore_training_state(extra, fresh, scaler, counts_now) == (3, 1, 13)
    assert counts_now == {"bad_samples": 2, "amp_overflow": 0}
    assert fresh.state_dict()["state"][0]["step"] == 1
    assert _draw()[:3] == expected[:3]  # the RNGs are back where the state was taken


def test_check_resume_refuses_fixed_and_warns_on_other_changes(caplog):
    ckpt = argparse.Namespace(path="run.ckpt", extra={"args": {"seed": 1, "lr": 1e-3}})
    with caplog.at_level(logging.WARNING, "gwcnet"):
        check_resume(ckpt, argparse.Namespace(seed=1, lr=1e-4))
    assert "--lr changed from 0.001 to 0.0001" in caplog.text
    with pytest.raises(TrainingError, match="--seed was 1 .* and is 2 now"):
        check_resume(ckpt, argparse.Namespace(seed=2, lr=1e-3))


def test_checkpoints_link_the_epoch_file_and_refuse_non_finite_weights(tmp_path):
    net = build_model("gwcnet-g", 16, "reference", base_channels=2)
    ckpts = Checkpoints(tmp_path, True, 0)
    ckpts.write(net, 4, lambda: {"step": 4}, epoch_done=0)
    assert (tmp_path / "checkpoint_000000.ckpt").samefile(tmp_path / LATEST)
    assert ckpts.last_saved_step == 4
    with torch.no_grad():
        next(net.parameters()).fill_(math.nan)
    with pytest.raises(TrainingError, match=r"step 5: .*non-finite.*\(step 4\)$"):
        ckpts.write(net, 5, lambda: {"step": 5})
    assert ckpts.last_saved_step == 4


def _tiny_step():
    torch.manual_seed(0)
    net = build_model("gwcnet-g", 16, "reference", base_channels=2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    scaler = torch.amp.GradScaler("cpu", enabled=False)
    step = TrainStep(net, net, opt, scaler, CPU, maxdisp=16, amp="none", accum_steps=2)
    batch = {"left": torch.randn(2, 3, 32, 64), "right": torch.randn(2, 3, 32, 64),
             "disp": torch.rand(2, 32, 64) * 15, "bad": []}
    return net, opt, step, batch


def _snapshot(net, opt):
    return ([t.detach().clone() for t in net.state_dict().values()],
            {i: {k: v.clone() for k, v in s.items()} for i, s in opt.state_dict()["state"].items()})


def _same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a[0], b[0])) and a[1].keys() == b[1].keys() \
        and all(torch.equal(a[1][i][k], b[1][i][k]) for i in a[1] for k in a[1][i])


def test_a_non_finite_step_leaves_weights_optimizer_and_bn_statistics(monkeypatch):
    net, opt, step, batch = _tiny_step()
    result = step(batch, lambda: False)
    assert not result["skipped"] and not result["stop"] and result["bad"] == 0
    assert len(result["losses"]) == 5 and math.isfinite(result["grad_norm"])
    assert result["preds"][-1].shape == (1, 32, 64)  # the last of 2 micro-batches
    before = _snapshot(net, opt)
    real_loss = training_step.disparity_loss
    monkeypatch.setattr(training_step, "disparity_loss", lambda *a: real_loss(*a) * math.nan)
    result = step(batch, lambda: True)
    assert result["skipped"] and not result["overflow"] and result["stop"]
    assert _same(before, _snapshot(net, opt))  # BatchNorm running statistics included
    assert all(p.grad is None for p in net.parameters())
    monkeypatch.setattr(training_step, "disparity_loss", real_loss)
    assert not step(batch, lambda: False)["skipped"]
    assert not _same(before, _snapshot(net, opt))


def test_step_limits_count_and_stop(tmp_path):
    limits = StepLimits(max_bad_samples=1, max_nonfinite=1, latest=tmp_path / LATEST)
    scaler = torch.amp.GradScaler("cpu", enabled=False)
    ok = {"skipped": False, "overflow": False, "bad": 0, "losses": [1.0], "grad_norm": 1.0}
    nan = {**ok, "skipped": True, "losses": [math.nan]}
    limits.check(1, {"bad": ["a.png: broken"]}, {**ok, "bad": 1}, scaler)
    limits.check(2, {"bad": []}, nan, scaler)
    limits.check(3, {"bad": []}, ok, scaler)  # ends the streak
    limits.check(4, {"bad": []}, nan, scaler)
    assert limits.counts == {"bad_samples": 1, "nonfinite_total": 2, "nonfinite_streak": 1,
                             "amp_overflow": 0}
    with pytest.raises(TrainingError, match=f"2 consecutive .*{LATEST}"):
        limits.check(5, {"bad": []}, nan, scaler)
    with pytest.raises(TrainingError, match="2 unreadable samples"):
        limits.check(6, {"bad": ["b.png"]}, {**ok, "bad": 1}, scaler)


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_steps_csv_appends_and_truncates(tmp_path):
    result = {"losses": [1.0, 2.0, 3.0, 4.0, 5.0], "grad_norm": 0.5, "skipped": False}
    for start in (0, 2):
        with RunLog(tmp_path, CPU, start, 4, tensorboard=False, progress=False) as record:
            for s in range(start + 1, start + 3):
                record.add_step(s, 0, result, 1e-3, 0.2, 0.1, 10.0)
    rows = _rows(tmp_path / "steps.csv")
    assert list(rows[0]) == list(STEP_FIELDS) and [r["step"] for r in rows] == list("1234")
    assert rows[0]["loss3"] == "5.0" and rows[0]["skipped"] == "0"
    assert record.losses == [1.0, 1.0] and record.step_times == [0.2, 0.2]
    (tmp_path / "validation.jsonl").write_text('{"step": 2}\n{"step": 4}\n')
    truncate_logs(tmp_path, 3)
    assert [r["step"] for r in _rows(tmp_path / "steps.csv")] == list("123")
    assert (tmp_path / "validation.jsonl").read_text() == '{"step": 2}\n'


def test_throughput_leaves_out_the_warm_up_and_memory_on_the_cpu():
    t = throughput([5.0] + [0.5] * 9, [1.0] + [0.1] * 9, batch_size=4)
    assert t["warmup_steps_excluded"] == 2 and t["steady_state_steps"] == 8
    assert t["steps_per_s"] == pytest.approx(2.0) and t["samples_per_s"] == pytest.approx(8.0)
    assert t["steps_per_s_all"] == pytest.approx(10 / 9.5)
    assert t["data_wait_fraction"] == pytest.approx(0.2)
    assert throughput([], [], 4)["steps_per_s"] is None
    m = memory_summary(([0.0], [0.0], [2.0 ** 30]), cuda=False)
    assert m["peak_memory_gib"] == 1.0 and m["peak_memory_kind"] == "process RSS"
    assert memory_summary(([0.0], [0.0], [math.nan]), cuda=True)["peak_rss_bytes"] == [None]
