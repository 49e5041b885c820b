"""Checkpoint loading and saving: the authors' format, the project's format, and errors."""

from __future__ import annotations

import enum
import re
import struct
import zipfile
from collections import OrderedDict, defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

import gwcnet
from authors_fixtures import NAMES, authors_checkpoint, needs_fixtures  # noqa: F401
from gwcnet.model.checkpoint import (FORMAT, CheckpointError, content_digest, infer_config,
                               read_checkpoint, strip_prefixes)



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
    assert "\n" not in msg and str(tmp_path / "bad.ckpt") in msg
    assert "missing keys (1): dres3.conv2.0.1.running_var" in msg
    assert "unexpected keys (1): dres9.weight" in msg
    assert "feature_extraction.layer1.0.conv1.0.0.weight: [32, 32, 1, 1] vs [32, 32, 3, 3]" in msg
    assert info.value.missing == ("dres3.conv2.0.1.running_var",)
    assert info.value.unexpected == ("dres9.weight",)
    assert info.value.mismatched == (
        ("feature_extraction.layer1.0.conv1.0.0.weight", (32, 32, 1, 1), (32, 32, 3, 3)),
    )


def test_another_networks_state_dict_is_not_a_gwcnet_checkpoint(tmp_path):
    torch.save(nn.Sequential(*[nn.Linear(2, 2) for _ in range(30)]).state_dict(), tmp_path / "o.pt")
    with pytest.raises(CheckpointError, match=re.escape(
            f"not a GwcNet checkpoint: {tmp_path / 'o.pt'} (its 60 tensors are another "
            f"network's")) as info:
        gwcnet.load_model(tmp_path / "o.pt", impl="reference")
    assert "\n" not in str(info.value) and "'0.weight'" in str(info.value)


@pytest.mark.parametrize(
    "content, why",
    [(b"", "the file is empty"), (b"not a checkpoint at all", "not a file written by torch.save"),
     (bytes(range(256)) * 8, "not a file written by torch.save"),
     ("truncated", "damaged or truncated"), ("folder", "a folder")],
    ids=["empty", "text", "binary", "truncated", "folder"],
)
def test_unreadable_files_are_not_a_gwcnet_checkpoint(tmp_path, content, why):
    path = tmp_path / "corrupt.ckpt"
    if content == "truncated":
        gwcnet.save_model(_small_model("gwcnet-g"), path)
        content = path.read_bytes()[:4096]
    if content == "folder":
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(CheckpointError, match=re.escape(f"not a GwcNet checkpoint: {path} ({why}")
                       ) as info:
        gwcnet.load_model(path, impl="reference")
    assert "\n" not in str(info.value)


def test_unsafe_pickle_is_refused_and_not_executed(tmp_path):
    path = tmp_path / "unsafe.ckpt"
    torch.save({"model": {"x": torch.zeros(1)}, "cfg": Path("/etc")}, path)
    with pytest.raises(CheckpointError, match=re.escape(
            f"not a GwcNet checkpoint: {path} (it holds Python objects that "
            f"torch.load(weights_only=True) refuses")) as info:
        read_checkpoint(path)
    assert "\n" not in str(info.value)


def _tensor_bytes_offset(path: Path) -> int:
    """Offset in the file of the data of the largest tensor (stored uncompressed)."""
    with zipfile.ZipFile(path) as zf:
        info = max(zf.infolist(), key=lambda i: i.file_size)
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        header = f.read(30)
    name_len, extra_len = struct.unpack("<HH", header[26:30])
    return info.header_offset + 30 + name_len + extra_len + info.file_size // 2


@pytest.mark.parametrize("damage", [b"\x00\x01", b"\xff" * 8], ids=["finite", "nan"])
def test_damaged_bytes_are_detected_by_the_checksum(tmp_path, damage):
    """torch.load does not check the zip's CRCs: without the stored sha256 a flipped byte loads
    silently (as another finite number, or as NaN)."""
    path = gwcnet.save_model(_small_model("gwcnet-g"), tmp_path / "x.ckpt", step=3,
                             extra={"optimizer": {"state": {0: {"exp_avg": torch.ones(4)}}}})
    before = torch.load(path, weights_only=True)
    offset = _tensor_bytes_offset(path)
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(damage)
    after = torch.load(path, weights_only=True)  # no error from torch itself
    assert any(not torch.equal(before["state_dict"][k], after["state_dict"][k])
               for k in before["state_dict"])
    with pytest.raises(CheckpointError, match=re.escape(
            f"checkpoint {path} is damaged: its tensors do not match the sha256")):
        read_checkpoint(path)


def test_files_without_checksum_still_load_but_not_with_non_finite_values(tmp_path):
    path = gwcnet.save_model(_small_model("gwcnet-g"), tmp_path / "old.ckpt", step=1)
    obj = torch.load(path, weights_only=True)
    assert obj["sha256"] == content_digest(obj["state_dict"], obj["extra"])
    del obj["sha256"]  # as written before the checksum existed
    torch.save(obj, path)
    assert read_checkpoint(path).step == 1
    obj["state_dict"]["dres0.0.0.weight"][0, 0, 0, 0, 0] = float("inf")
    torch.save(obj, path)
    with pytest.raises(CheckpointError, match=re.escape(
            f"checkpoint {path} is unusable: 1 tensor(s) hold non-finite values (NaN or inf): "
            f"state_dict['dres0.0.0.weight']")):
        gwcnet.load_model(path, impl="reference")
    authors = tmp_path / "authors.ckpt"
    torch.save({"model": obj["state_dict"]}, authors)
    with pytest.raises(CheckpointError, match="hold non-finite values"):
        read_checkpoint(authors)


def test_non_finite_weights_or_optimizer_state_are_not_saved(tmp_path):
    model = _small_model("gwcnet-g")
    path = gwcnet.save_model(model, tmp_path / "good.ckpt", step=1)
    good = path.read_bytes()
    with torch.no_grad():
        model.dres0[0][0].weight[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(CheckpointError, match=re.escape(
            f"refusing to write checkpoint {path}: 1 tensor(s) hold non-finite values (NaN or inf): "
            f"state_dict['dres0.0.0.weight']")):
        gwcnet.save_model(model, path, step=2)
    assert path.read_bytes() == good  # the earlier file is untouched
    state = {"state": {0: {"exp_avg": torch.tensor([1.0, float("inf")])}}}
    with pytest.raises(CheckpointError, match=re.escape(
            "extra['optimizer']['state'][0]['exp_avg']")):
        gwcnet.save_model(_small_model("gwcnet-g"), path, extra={"optimizer": state})
    assert path.read_bytes() == good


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
    with pytest.raises(CheckpointError, match=r"not a GwcNet checkpoint: .*list.pt \(it holds a "
                                              r"list, not a dict"):
        read_checkpoint(tmp_path / "list.pt")
    torch.save({"epoch": 1, "note": "hi"}, tmp_path / "meta.pt")
    with pytest.raises(CheckpointError, match=r"not a GwcNet checkpoint: .*meta.pt \(neither "
                                              r"the gwcnet format"):
        read_checkpoint(tmp_path / "meta.pt")
