"""gwcnet.model.pretrained (registry, load_pretrained, its errors), tools/export_weights.py, the
pretrained default of ``gwcnet demo``/``predict`` with its fallback and ``--untrained``, and
the shipped weights themselves (skipped while none ship).

Exports use a reduced GwcNet-gc (base_channels 2, maxdisp 16) in a registry under tmp_path, so
that nothing here depends on whether weights ship.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import gwcnet
from gwcnet import cli
from gwcnet.model import pretrained
from gwcnet.model.checkpoint import read_checkpoint
from gwcnet.inference.demo import load_motorcycle, predict_motorcycle
from gwcnet.inference.metrics import disparity_metrics
from gwcnet.data.synthetic import SyntheticConfig, render_pair

ROOT = Path(__file__).resolve().parents[1]
EXPORT = ROOT / "tools" / "export_weights.py"
NAME = pretrained.DEFAULT_PRETRAINED


def _training_checkpoint(path: Path, **variant) -> Path:
    """A checkpoint shaped like gwcnet train's (weights, step, options)."""
    model = gwcnet.build_model("gwcnet-gc", 16, "reference", base_channels=2, **variant)
    # Non-trivial BatchNorm statistics, as after training.
    for name, buf in model.named_buffers():
        if buf.is_floating_point():
            buf.uniform_(0.5, 1.5)
    args = {"logdir": "runs/x", "dataset": "synthetic", "crop": "64x128", "batch_size": 2,
            "lr": 1e-3, "lrepochs": "2:2", "epochs": 3, "amp": "bf16", "eraser": 0.5,
            "color_jitter": True, "maxdisp": 16, "seed": 1}
    return gwcnet.save_model(model, path, step=123,
                             extra={"kind": "gwcnet-train", "epoch": 3, "args": args})


def _export(ckpt: Path, registry: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXPORT), str(ckpt), "--registry", str(registry),
                           "--no-eval", *extra], capture_output=True, text=True, timeout=300)


def _write_empty_registry(folder: Path) -> Path:
    """folder/weights/registry.json: a copy of the package's registry with no file for the
    default name."""
    path = folder / "weights" / "registry.json"
    path.parent.mkdir()
    data = json.loads(pretrained.REGISTRY_PATH.read_text())
    data["models"][NAME].update(file=None, sha256=None, bytes=None, card={})
    path.write_text(json.dumps(data))
    return path


@pytest.fixture()
def empty_registry(tmp_path) -> Path:
    return _write_empty_registry(tmp_path)


@pytest.fixture(scope="module")
def exported_once(tmp_path_factory) -> Path:
    """A folder with train.ckpt, a reduced model's checkpoint, and weights/registry.json
    holding that model exported under the default name (one export for the module)."""
    root = tmp_path_factory.mktemp("exported")
    registry = _write_empty_registry(root)
    ckpt = _training_checkpoint(root / "train.ckpt")
    summary = root / "summary.json"
    summary.write_text(json.dumps({"device": "NVIDIA H100 80GB HBM3", "wall_time_s": 900.5,
                                   "validation": {"epe": 1.5}}))
    log = root / "motorcycle.jsonl"
    log.write_text(json.dumps({"step": 100, "epe": 4.0, "bad2": 0.3}) + "\n")
    result = _export(ckpt, registry, "--summary", str(summary), "--motorcycle-log", str(log))
    assert result.returncode == 0, result.stderr
    return root


@pytest.fixture()
def exported(tmp_path, exported_once) -> Path:
    """The registry of ``exported_once``, copied with its folder into tmp_path (tests may
    damage it); its source checkpoint is tmp_path / "train.ckpt"."""
    shutil.copytree(exported_once, tmp_path, dirs_exist_ok=True)
    return tmp_path / "weights" / "registry.json"


# ----------------------------------------------------------------------------- the registry

def test_package_registry_is_valid_and_names_the_default():
    data = pretrained.read_registry()
    assert NAME in data["models"]
    entry = pretrained.model_card(NAME)
    assert entry["description"]
    if entry["file"] is None:
        # Nothing shipped: no stub file either.
        assert NAME not in pretrained.available()
        assert not list(pretrained.REGISTRY_PATH.parent.glob("*.ckpt"))


def test_missing_weights_fail_with_one_line(empty_registry):
    with pytest.raises(pretrained.WeightsNotShipped) as err:
        gwcnet.load_pretrained(registry=empty_registry)
    message = str(err.value)
    assert "\n" not in message and NAME in message and "tools/export_weights.py" in message
    assert isinstance(err.value, gwcnet.CheckpointError)  # the CLI reports these in one line


def test_unknown_name_lists_the_registered_ones(empty_registry):
    with pytest.raises(ValueError, match=f"unknown pretrained weights 'nope'; registered: {NAME}"):
        gwcnet.load_pretrained("nope", registry=empty_registry)


def test_registry_errors(tmp_path):
    with pytest.raises(pretrained.PretrainedError, match="is missing"):
        pretrained.read_registry(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(pretrained.PretrainedError, match="unreadable"):
        pretrained.read_registry(bad)
    bad.write_text(json.dumps({"format": "other", "models": {}}))
    with pytest.raises(pretrained.PretrainedError, match="not a version-1 gwcnet-pretrained"):
        pretrained.read_registry(bad)


# ------------------------------------------------------------------------------- the export

def test_export_writes_float16_file_and_registry_entry(tmp_path, exported):
    entry = pretrained.model_card(NAME, registry=exported)
    path = exported.parent / entry["file"]
    assert entry["file"] == f"{NAME}.fp16.ckpt" and path.is_file()
    assert entry["bytes"] == path.stat().st_size
    assert entry["sha256"] == pretrained.sha256_of(path)
    card = entry["card"]
    assert card["model"] == "gwcnet-gc" and card["maxdisp"] == 16 and card["steps"] == 123
    assert card["stored_dtype"] == "float16" and card["loaded_dtype"] == "float32"
    assert card["gpu"] == "NVIDIA H100 80GB HBM3" and card["gpu_time_s"] == 900.5
    assert card["metrics"]["validation_at_the_end_of_training"] == {"epe": 1.5}
    assert card["motorcycle_during_training"] == [{"step": 100, "epe": 4.0, "bad2": 0.3}]
    assert card["recipe"]["eraser"] == 0.5 and card["recipe"]["crop"] == "64x128"
    assert card["command"].startswith("gwcnet train --logdir runs/x --dataset synthetic")
    assert "--color-jitter" in card["command"] and "--batch-size 2" in card["command"]
    assert "no real stereo data" in card["data"]
    stored = read_checkpoint(path)
    assert stored.extra["kind"] == "gwcnet-pretrained" and stored.extra["card"]["steps"] == 123
    assert "optimizer" not in stored.extra
    floats = [v for v in stored.state_dict.values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    assert pretrained.available(registry=exported) == [NAME]


def test_reexport_with_card_amends_the_card_and_keeps_the_weights(tmp_path, exported):
    """A run in stages: its last export, exported again with ``--card``, gets the card of the
    whole; a --card that is not a JSON object changes nothing."""
    before = pretrained.model_card(NAME, registry=exported)
    stage2 = tmp_path / "stage2.fp16.ckpt"
    shutil.copy(exported.parent / before["file"], stage2)
    card = tmp_path / "card.json"
    card.write_text(json.dumps({"steps": 300, "stages": [{"stage": 1}, {"stage": 2}]}))
    result = _export(stage2, exported, "--card", str(card))
    assert result.returncode == 0, result.stderr
    after = pretrained.model_card(NAME, registry=exported)
    assert after["card"]["steps"] == 300 and len(after["card"]["stages"]) == 2
    assert after["card"]["recipe"] == before["card"]["recipe"]  # from the file's own card
    weights = read_checkpoint(exported.parent / after["file"]).state_dict
    for key, value in read_checkpoint(stage2).state_dict.items():
        assert torch.equal(weights[key], value), key
    card.write_text("[1, 2]")
    result = _export(stage2, exported, "--card", str(card))
    assert result.returncode == 2 and "--card" in result.stderr
    assert "expected a JSON object, got list" in result.stderr
    assert pretrained.model_card(NAME, registry=exported) == after


def test_load_pretrained_gives_float32_model_with_the_float16_values(tmp_path, exported):
    model = gwcnet.load_pretrained(impl="reference", registry=exported)
    assert isinstance(model, gwcnet.GwcNet) and not model.training
    source = read_checkpoint(tmp_path / "train.ckpt").state_dict
    for key, value in model.state_dict().items():
        if value.is_floating_point():
            assert value.dtype == torch.float32, key
            torch.testing.assert_close(value, source[key].half().float(), rtol=0, atol=0)
        else:
            assert torch.equal(value, source[key]), key
    assert gwcnet.load_pretrained(impl="reference", maxdisp=32, registry=exported).maxdisp == 32


def test_damaged_or_missing_file_is_refused(exported):
    entry = pretrained.model_card(NAME, registry=exported)
    path = exported.parent / entry["file"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(pretrained.PretrainedError, match="SHA-256 .* the registry says"):
        gwcnet.load_pretrained(registry=exported)
    path.write_bytes(bytes(data[:-10]))
    with pytest.raises(pretrained.PretrainedError, match="bytes, the registry says"):
        gwcnet.load_pretrained(registry=exported)
    path.unlink()
    with pytest.raises(pretrained.WeightsNotShipped, match="is missing from this installation"):
        gwcnet.load_pretrained(registry=exported)


def test_full_size_export_fits_the_package_limit(tmp_path, empty_registry):
    model = gwcnet.build_model("gwcnet-gc", 192, "reference")
    assert sum(p.numel() for p in model.parameters()) == 6_909_728
    ckpt = gwcnet.save_model(model, tmp_path / "full.ckpt", step=1,
                             extra={"kind": "gwcnet-train", "args": {}})
    result = _export(ckpt, empty_registry)
    assert result.returncode == 0, result.stderr
    size = pretrained.model_card(NAME, registry=empty_registry)["bytes"]
    assert 13 * 2 ** 20 < size <= 16 * 2 ** 20


def test_export_refuses_bad_checkpoints(tmp_path, empty_registry):
    authors = tmp_path / "authors.ckpt"
    model = gwcnet.build_model("gwcnet-gc", 16, "reference", base_channels=2)
    torch.save({"epoch": 1, "model": {f"module.{k}": v for k, v in model.state_dict().items()}},
               authors)
    result = _export(authors, empty_registry)
    assert result.returncode == 2 and "is an authors' checkpoint" in result.stderr
    big = tmp_path / "big.ckpt"
    with torch.no_grad():
        next(model.parameters())[0] = 1e6
    gwcnet.save_model(model, big)
    result = _export(big, empty_registry)
    assert result.returncode == 2 and "beyond float16" in result.stderr
    # save_model refuses NaN weights: write the file as older versions could.
    obj = torch.load(big, weights_only=True)
    del obj["sha256"]
    next(v for v in obj["state_dict"].values() if v.is_floating_point()).view(-1)[0] = float("nan")
    torch.save(obj, big)
    result = _export(big, empty_registry)
    assert result.returncode == 2 and "non-finite" in result.stderr
    # Nothing was written.
    assert pretrained.model_card(NAME, registry=empty_registry)["file"] is None
    assert not list(empty_registry.parent.glob("*.ckpt"))


# ------------------------------------------------------------------ demo and predict defaults

def _pair_files(folder: Path):
    from gwcnet.data import io

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, size=(24, 40, 3), dtype=np.uint8)
    right = np.roll(left, -4, axis=1)
    io.write_image(folder / "l.png", left)
    io.write_image(folder / "r.png", right)
    return ["--left", str(folder / "l.png"), "--right", str(folder / "r.png")]


def test_predict_uses_the_pretrained_weights_by_default(tmp_path, exported, monkeypatch, capsys):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    monkeypatch.setattr(pretrained, "REGISTRY_PATH", exported)
    rc = cli.main(["predict", *_pair_files(tmp_path / "d"), "--impl", "reference", "--device",
                   "cpu", "--out", str(tmp_path / "o")])
    assert rc == 0
    captured = capsys.readouterr()
    assert f"using the pretrained weights {NAME} (gwcnet-gc, maxdisp 16)" in captured.err
    assert "UNTRAINED" not in captured.err
    report = json.loads((tmp_path / "o" / "predictions.json").read_text())
    assert report["trained"] is True and report["weights"] == f"pretrained {NAME}"
    # --model must agree with the pretrained weights.
    assert cli.main(["predict", *_pair_files(tmp_path / "d"), "--model", "gwcnet-g", "--impl",
                     "reference", "--out", str(tmp_path / "o")]) == 2
    assert re.match(r"gwcnet predict: error: --model gwcnet-g but the pretrained weights .* are "
                    r"a gwcnet-gc", capsys.readouterr().err)


def test_demo_uses_the_pretrained_weights_by_default(tmp_path, exported, monkeypatch, capsys):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    monkeypatch.setattr(pretrained, "REGISTRY_PATH", exported)
    rc = cli.main(["demo", "--scale", "0.125", "--impl", "reference", "--device", "cpu",
                   "--out", str(tmp_path / "demo")])
    assert rc == 0
    captured = capsys.readouterr()
    assert f"using the pretrained weights {NAME}" in captured.err
    assert f"weights used: pretrained {NAME} (shipped with gwcnet)" in captured.out
    assert f"GwcNet (pretrained {NAME})" in captured.out and "MEANINGLESS" not in captured.out


def test_untrained_flag_ignores_pretrained_and_environment(tmp_path, exported, monkeypatch,
                                                           capsys):
    monkeypatch.setattr(pretrained, "REGISTRY_PATH", exported)
    monkeypatch.setenv("GWCNET_WEIGHTS", str(tmp_path / "does-not-exist.ckpt"))
    rc = cli.main(["predict", *_pair_files(tmp_path / "d"), "--untrained", "--model",
                   "gwcnet-g", "--maxdisp", "16", "--impl", "reference", "--out",
                   str(tmp_path / "o")])
    assert rc == 0
    captured = capsys.readouterr()
    assert "UNTRAINED" in captured.err and "pretrained" not in captured.err
    assert json.loads((tmp_path / "o" / "predictions.json").read_text())["trained"] is False
    assert cli.main(["predict", *_pair_files(tmp_path / "d"), "--untrained", "--loadckpt",
                     "x.ckpt", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == ("gwcnet predict: error: --untrained and --loadckpt "
                                       "exclude each other\n")


def test_no_shipped_weights_falls_back_to_untrained_with_warning(tmp_path, empty_registry,
                                                                 monkeypatch, capsys):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    monkeypatch.setattr(pretrained, "REGISTRY_PATH", empty_registry)
    rc = cli.main(["demo", "--scale", "0.125", "--maxdisp", "16", "--model", "gwcnet-g",
                   "--impl", "reference", "--out", str(tmp_path / "demo")])
    assert rc == 0
    captured = capsys.readouterr()
    assert ("gwcnet: warning: no --loadckpt and no pretrained weights: no weights ship for "
            f"'{NAME}'") in captured.err
    assert "Falling back to random weights." in captured.err and "UNTRAINED" in captured.err
    assert "MEANINGLESS" in captured.out


def test_damaged_shipped_weights_are_an_error_not_a_fallback(tmp_path, exported, monkeypatch,
                                                             capsys):
    monkeypatch.delenv("GWCNET_WEIGHTS", raising=False)
    monkeypatch.setattr(pretrained, "REGISTRY_PATH", exported)
    path = exported.parent / pretrained.model_card(NAME, registry=exported)["file"]
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x01
    path.write_bytes(bytes(data))
    rc = cli.main(["predict", *_pair_files(tmp_path / "d"), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("gwcnet predict: error: weights file") and "SHA-256" in err
    assert err.count("\n") == 1


# ----------------------------------------------------------------- the shipped weights

@pytest.fixture(scope="module")
def shipped_model():
    """The weights that ship (a missing file is a packaging error, not a reason to skip)."""
    assert NAME in pretrained.available(), f"{pretrained.REGISTRY_PATH} lists no file for {NAME}"
    return gwcnet.load_pretrained()


def test_shipped_weights_see_depth_in_a_synthetic_pair(shipped_model):
    """The shipped model on synthetic validation-style pairs (128x256, disparities up to 48 px,
    never seen in training: seeds outside its data sets' keys): mean EPE over the
    non-occluded pixels.  The weights of record score 5.15 px (0.5-13.4 px a pair: the
    generator's textureless and repetitive scenes are hard), random weights about 30; the
    bound leaves 5% to rounding across machines."""
    cfg = SyntheticConfig(height=128, width=256, max_disp=48.0)
    errors = []
    for seed in range(4):
        pair = render_pair([987654, seed], cfg)
        disp = gwcnet.predict(shipped_model, pair.left, pair.right)
        errors.append(float(np.abs(disp - pair.disparity)[pair.nonoccluded].mean()))
    assert np.mean(errors) < 5.4, errors


@pytest.mark.slow
def test_shipped_weights_reproduce_their_card_on_motorcycle(shipped_model):
    """Full-size Motorcycle (as the card was scored, float32 on the CPU): EPE and bad-2.0
    within rounding of the card's.  On a 2-core x86 CPU it gives the card's values exactly;
    1% noise on every weight moves the EPE by 6e-3 px, the bound's size, and a worse
    checkpoint (1.86 -> 2.36 px, 14.5 -> 21.7%) is far outside."""
    scores = pretrained.model_card(NAME)["card"]["metrics"]["motorcycle"]
    assert scores["maxdisp"] == shipped_model.maxdisp and scores["amp"] == "none"
    left, right, gt = load_motorcycle()
    disp, _ = predict_motorcycle(shipped_model, 1.0, None, (left, right))
    valid = np.isfinite(gt)
    m = disparity_metrics(disp, gt, valid)
    card = scores["gwcnet"]
    assert int(valid.sum()) == card["pixels"]
    assert abs(m["epe"] - card["epe"]) < 5e-3, (m, card)
    assert abs(m["thres2"] - card["bad2"]) < 1e-3, (m, card)


def test_readme_states_the_card_values():
    """One source of truth: the README's numbers of the shipped weights are the card's."""
    card = pretrained.model_card(NAME)["card"]
    moto, synth = card["metrics"]["motorcycle"], card["metrics"]["synthetic_validation"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    stated = (f"EPE {moto['gwcnet']['epe']:.2f} px, bad-2.0 {100 * moto['gwcnet']['bad2']:.1f}% "
              f"(OpenCV SGBM: {moto['opencv_sgbm']['epe']:.2f} px, "
              f"{100 * moto['opencv_sgbm']['bad2']:.1f}%)")
    assert stated in readme, stated
    stated = (f"{synth['scenes']} synthetic validation scenes ({synth['size']}, disparities to "
              f"{int(0.75 * card['maxdisp'])} px): EPE {synth['epe']:.2f} px, D1 "
              f"{100 * synth['d1']:.1f}%")
    assert stated in readme, stated
    steps = [stage["steps"] for stage in card["stages"]]
    assert sum(steps) == card["steps"]
    assert f"for {steps[0]} steps, then 2e-4 for {steps[1]};" in readme
    assert f"{round(card['gpu_time_s'] / 60)} min on one H200" in readme


def test_weights_are_package_data():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = config["tool"]["setuptools"]["package-data"]["gwcnet"]
    assert "weights/registry.json" in patterns and "weights/*.fp16.ckpt" in patterns
    assert config["project"]["optional-dependencies"]["sgbm"] == ["opencv-python-headless"]
    # What the export tool names its files matches the pattern that ships them.
    assert Path(f"weights/{NAME}.fp16.ckpt").match("weights/*.fp16.ckpt")


def test_motorcycle_log_scores_each_step_once(tmp_path):
    """bench/eval_motorcycle.py, the validation hook for training runs."""
    run = tmp_path / "run"
    for step in (10, 20):
        model = gwcnet.build_model("gwcnet-g", 16, "reference", base_channels=2)
        gwcnet.save_model(model, run / f"checkpoint_{step:06d}.ckpt", step=step,
                          extra={"kind": "gwcnet-train", "epoch": step // 10})
    command = [sys.executable, str(ROOT / "bench" / "eval_motorcycle.py"), str(run), "--scale",
               "0.125", "--impl", "reference", "--device", "cpu"]
    outputs = []
    for _ in range(2):  # the second run finds both steps logged
        result = subprocess.run(command, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr
        outputs.append(result.stdout)
    rows = [json.loads(line) for line in (run / "motorcycle.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [10, 20] and [r["epoch"] for r in rows] == [1, 2]
    n = int(np.isfinite(load_motorcycle()[2]).sum())
    assert all(r["pixels"] == n and r["epe"] > 0 and 0 <= r["bad2"] <= 1 for r in rows)
    assert "step      10  EPE" in outputs[0] and "step " not in outputs[1]
