"""Checkpoint loading and saving: the authors' format, the project's format, and errors."""

from __future__ import annotations

import enum
import re
from collections import OrderedDict, defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

import gwcnet
from authors_fixtures import NAMES, authors_checkpoint, needs_fixtures  # noqa: F401
from gwcnet.checkpoint import FORMAT, CheckpointError, infer_config, read_checkpoint, strip_prefixes



def _small_model(name: str = "gwcnet-gc", **kwargs) -> gwcnet.GwcNet:
    torch.manual_seed(0)
    model = gwcnet.build_model(name, maxdisp=48, impl="reference", base_channels=8, **kwargs)
    # Non-default BatchNorm statistics, so the round trip checks the buffers too.
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.9, 1.1)
            m.num_batches_tracked.fill_(7)
    return model


def _assert_same_weights(a: nn.Module, b: nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


# --- the authors' format -----------------------------------------------------------------------


@needs_fixtures
@pytest.mark.parametrize("name", NAMES)
def test_authors_checkpoint_name_and_variant_are_inferred(name, authors_checkpoint):
    path = authors_checkpoint(name)
    ckpt = read_checkpoint(path)
    assert ckpt.source_format == "authors"
    assert ckpt.name == name and ckpt.maxdisp == 192
    model = gwcnet.load_model(path, impl="reference")
    assert model.name == name and not model.training
    concat = 12 if name == "gwcnet-gc" else 0
    assert model.variant == {"base_channels": 32, "num_groups": 40, "concat_channels": concat}


@needs_fixtures
@pytest.mark.parametrize("name", NAMES)
def test_authors_checkpoint_loads_every_weight_and_round_trips(name, authors_checkpoint, tmp_path):
    path = authors_checkpoint(name)
    raw = torch.load(path, weights_only=True)
    assert set(raw) == {"epoch", "model", "optimizer"}
    assert all(k.startswith("module.") for k in raw["model"])
    model = gwcnet.load_model(path, impl="reference")
    state = model.state_dict()
    assert state.keys() == strip_prefixes(raw["model"]).keys()
    for key, value in strip_prefixes(raw["model"]).items():
        assert torch.equal(state[key], value), key
    # The project's format keeps the authors' weights and the inferred description.
    again = gwcnet.load_model(gwcnet.save_model(model, tmp_path / "own.pt"), impl="reference")
    assert (again.name, again.maxdisp, again.variant) == (model.name, 192, model.variant)
    _assert_same_weights(again, model)


@pytest.mark.parametrize("prefix", ["module.", "_orig_mod.", "module.module."])
@pytest.mark.parametrize("wrapped", [True, False], ids=["authors-dict", "bare-state-dict"])
def test_prefixed_state_dicts_load(tmp_path, prefix, wrapped):
    model = _small_model()
    state = {prefix + k: v for k, v in model.state_dict().items()}
    obj = {"epoch": 3, "model": state, "optimizer": {}} if wrapped else state
    torch.save(obj, tmp_path / "x.ckpt")
    loaded = gwcnet.load_model(tmp_path / "x.ckpt", impl="reference", maxdisp=48)
    assert loaded.name == "gwcnet-gc" and loaded.maxdisp == 48
    assert loaded.variant == model.variant
    _assert_same_weights(loaded, model)


def test_reduced_variants_are_inferred_from_shapes():
    for name, kwargs in [("gwcnet-g", {"base_channels": 4}), ("gwcnet-gc", {"num_groups": 16})]:
        model = gwcnet.build_model(name, maxdisp=48, impl="reference", **kwargs)
        assert infer_config(model.state_dict()) == (
            name,
            {k: v for k, v in model.variant.items() if v or k != "concat_channels"},
        )


def test_strip_prefixes():
    assert list(strip_prefixes({"module._orig_mod.a.b": 1, "c": 2, "x.module.d": 3})) == [
        "a.b",
        "c",
        "x.module.d",
    ]


# --- the project's format ----------------------------------------------------------------------


def test_round_trip_keeps_weights_config_step_and_extra(tmp_path):
    model = _small_model(num_groups=16)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    extra = {"optimizer": opt.state_dict(), "lr": 1e-3, "tags": ["a", ("b", None)], "ok": True}
    path = gwcnet.save_model(model, tmp_path / "sub" / "ckpt.pt", step=1234, extra=extra)
    assert path == tmp_path / "sub" / "ckpt.pt"

    ckpt = read_checkpoint(path)
    assert ckpt.source_format == FORMAT and ckpt.step == 1234
    assert ckpt.extra["lr"] == 1e-3 and ckpt.extra["tags"] == ["a", ("b", None)]
    assert ckpt.extra["optimizer"]["param_groups"][0]["lr"] == 1e-3

    loaded = gwcnet.load_model(path, impl="reference")
    assert (loaded.name, loaded.maxdisp, loaded.variant) == ("gwcnet-gc", 48, model.variant)
    assert loaded.impl == "reference" and not loaded.training
    _assert_same_weights(loaded, model)
    left = torch.randn(1, 3, 32, 64)
    with torch.no_grad():
        torch.testing.assert_close(
            loaded(left, left.flip(-1))[0], model.eval()(left, left.flip(-1))[0], rtol=0, atol=0
        )
    assert gwcnet.load_model(path, impl="reference", maxdisp=96).maxdisp == 96


def test_save_unwraps_data_parallel_and_compile_wrappers(tmp_path):
    model = _small_model("gwcnet-g")
    for i, wrapped in enumerate([nn.DataParallel(model), torch.compile(model)]):
        path = gwcnet.save_model(wrapped, tmp_path / f"w{i}.pt")
        state = torch.load(path, weights_only=True)["state_dict"]
        assert state.keys() == model.state_dict().keys()
    with pytest.raises(TypeError, match="model must be a GwcNet"):
        gwcnet.save_model(nn.Linear(2, 2), tmp_path / "bad.pt")


class _Color(enum.IntEnum):
    RED = 1


@pytest.mark.parametrize(
    "extra, where, kind",
    [
        ({"cfg": {"path": Path("/a")}}, "extra['cfg']['path']", "pathlib.PosixPath"),
        ({"counts": defaultdict(int)}, "extra['counts']", "collections.defaultdict"),
        ({"seq": [1, _Color.RED]}, "extra['seq'][1]", "_Color"),
        ({"lr": np.float64(0.1)}, "extra['lr']", "numpy.float64"),
    ],
)
def test_save_rejects_extra_that_weights_only_cannot_load(tmp_path, extra, where, kind):
    model = _small_model("gwcnet-g")
    with pytest.raises(TypeError, match=re.escape(where) + r" is a \S*" + re.escape(kind)):
        gwcnet.save_model(model, tmp_path / "x.pt", extra=extra)
    assert list(tmp_path.iterdir()) == []


def test_save_accepts_every_type_weights_only_reads(tmp_path):
    extra = {
        "scalars": [None, True, 3, 2.5, 1j, "s", b"b"],
        "torch": (torch.Size([2, 3]), torch.bfloat16, torch.device("cpu"), torch.zeros(2)),
        "containers": {"set": {1, 2}, "od": OrderedDict(a=1), 7: [()]},
    }
    path = gwcnet.save_model(_small_model("gwcnet-g"), tmp_path / "x.pt", extra=extra)
    got = read_checkpoint(path).extra
    assert got["scalars"] == extra["scalars"] and got["containers"] == extra["containers"]
    assert got["torch"][:3] == extra["torch"][:3]
    with pytest.raises(TypeError, match="step must be an int or None"):
        gwcnet.save_model(_small_model("gwcnet-g"), tmp_path / "y.pt", step=1.5)


def test_save_is_atomic(tmp_path, monkeypatch):
    model = _small_model("gwcnet-g")
    path = gwcnet.save_model(model, tmp_path / "ckpt.pt", step=1)
    gwcnet.save_model(model, path, step=2)  # overwrite in place
    assert read_checkpoint(path).step == 2

    def failing_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        gwcnet.save_model(model, path, step=3)
    monkeypatch.undo()
    assert read_checkpoint(path).step == 2  # the previous file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]  # no temporary left behind


def test_newer_format_version_is_refused(tmp_path):
    path = gwcnet.save_model(_small_model("gwcnet-g"), tmp_path / "x.pt")
    obj = torch.load(path, weights_only=True)
    obj["format_version"] = 99
    torch.save(obj, path)
    with pytest.raises(CheckpointError, match="format_version 99"):
        read_checkpoint(path)


# --- errors --------------------------------------------------------------------------------------


def test_weights_that_do_not_fit_list_missing_unexpected_and_mismatched(tmp_path):
    state = _small_model("gwcnet-g").state_dict()
    del state["dres3.conv2.0.1.running_var"]
    state["dres9.weight"] = torch.zeros(3)
    state["feature_extraction.layer1.0.conv1.0.0.weight"] = torch.zeros(32, 32, 1, 1)
    torch.save({"model": state}, tmp_path / "bad.ckpt")
    with pytest.raises(CheckpointError) as info:
        gwcnet.load_model(tmp_path / "bad.ckpt", impl="reference", maxdisp=48)
    msg = str(info.value)
    assert str(tmp_path / "bad.ckpt") in msg
    assert "missing keys (1)" in msg and "dres3.conv2.0.1.running_var" in msg
    assert "unexpected keys (1)" in msg and "dres9.weight" in msg
    assert "feature_extraction.layer1.0.conv1.0.0.weight: [32, 32, 1, 1] vs [32, 32, 3, 3]" in msg
    assert info.value.missing == ("dres3.conv2.0.1.running_var",)
    assert info.value.unexpected == ("dres9.weight",)
    assert info.value.mismatched == (
        ("feature_extraction.layer1.0.conv1.0.0.weight", (32, 32, 1, 1), (32, 32, 3, 3)),
    )


def test_unrelated_state_dict_is_refused_with_a_short_listing(tmp_path):
    torch.save(nn.Sequential(*[nn.Linear(2, 2) for _ in range(30)]).state_dict(), tmp_path / "o.pt")
    with pytest.raises(CheckpointError, match=r"unexpected keys \(60\)") as info:
        gwcnet.load_model(tmp_path / "o.pt", impl="reference")
    assert "... and 40 more" in str(info.value)


@pytest.mark.parametrize(
    "content",
    [b"", b"not a checkpoint at all", bytes(range(256)) * 8, "truncated"],
    ids=["empty", "text", "binary", "truncated"],
)
def test_corrupt_file_error_names_the_file(tmp_path, content):
    path = tmp_path / "corrupt.ckpt"
    if content == "truncated":
        gwcnet.save_model(_small_model("gwcnet-g"), path)
        content = path.read_bytes()[:4096]
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=re.escape(f"could not read checkpoint {path}")):
        gwcnet.load_model(path, impl="reference")


def test_unsafe_pickle_is_refused_and_not_executed(tmp_path):
    path = tmp_path / "unsafe.ckpt"
    torch.save({"model": {"x": torch.zeros(1)}, "cfg": Path("/etc")}, path)
    with pytest.raises(CheckpointError, match=re.escape(f"could not read checkpoint {path}")):
        read_checkpoint(path)


def test_bad_arguments_are_not_blamed_on_the_file(tmp_path):
    path = gwcnet.save_model(_small_model("gwcnet-g"), tmp_path / "x.pt")
    with pytest.raises(ValueError, match="impl must be one of"):
        gwcnet.load_model(path, impl="cuda")
    with pytest.raises(ValueError, match="maxdisp must be a positive multiple of 16"):
        gwcnet.load_model(path, impl="reference", maxdisp=50)
    obj = torch.load(path, weights_only=True)
    obj["variant"]["num_groups"] = 7
    torch.save(obj, path)
    with pytest.raises(CheckpointError, match=f"checkpoint {re.escape(str(path))} describes an"):
        gwcnet.load_model(path, impl="reference")


def test_missing_file_and_non_dict_content(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint file not found"):
        gwcnet.load_model(tmp_path / "nope.ckpt", impl="reference")
    torch.save([torch.zeros(1)], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="holds a list, not a dict"):
        read_checkpoint(tmp_path / "list.pt")
    torch.save({"epoch": 1, "note": "hi"}, tmp_path / "meta.pt")
    with pytest.raises(CheckpointError, match="neither a gwcnet checkpoint"):
        read_checkpoint(tmp_path / "meta.pt")
