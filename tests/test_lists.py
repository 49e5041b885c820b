"""List files, data set discovery in the standard layouts, and `gwcnet make-lists`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from data_trees import make_kitti_tree, make_middlebury_tree, make_sceneflow_tree
from gwcnet import cli
from gwcnet.data import io as gio
from gwcnet.data.datasets import ListDataset
from gwcnet.data.lists import (KITTI2012_VAL, KITTI2015_VAL, ListEntry, discover_kitti,
                          discover_middlebury, discover_sceneflow, read_list, write_list)


def test_list_roundtrip_and_errors(tmp_path):
    entries = [ListEntry("a/l.png", "a/r.png", "a/d.pfm"), ListEntry("b/l", "b/r")]
    write_list(tmp_path / "x.txt", entries)
    assert read_list(tmp_path / "x.txt") == entries
    (tmp_path / "bad.txt").write_text("# comment\n\na b c\na b c d\n")
    with pytest.raises(ValueError, match=r"bad.txt:4: expected"):
        read_list(tmp_path / "bad.txt")
    with pytest.raises(FileNotFoundError, match="nothere.txt"):
        read_list(tmp_path / "nothere.txt")



def test_sceneflow_discovery_and_loading(tmp_path):
    truth = make_sceneflow_tree(tmp_path)
    train = discover_sceneflow(tmp_path, "finalpass", "train")
    test = discover_sceneflow(tmp_path, "finalpass", "test")
    assert sorted(e.left for e in train) == sorted(truth["train"]) and len(train) == 6
    assert [e.left for e in test] == truth["test"]
    e = test[0]
    assert e.right == e.left.replace("/left/", "/right/")
    assert e.disp == "disparity/TEST/A/0001/left/0006.pfm"
    with pytest.raises(FileNotFoundError, match="frames_cleanpass"):
        discover_sceneflow(tmp_path, "cleanpass")
    ds = ListDataset(tmp_path, test)
    s = ds[0]
    expected = gio.read_pfm(tmp_path / e.disp)
    np.testing.assert_array_equal(s["disp"].numpy(), expected)
    assert s["left"].shape == (3, 32, 48) and s["left"].max() <= 1.0 and s["valid"].all()


def test_kitti_discovery_splits_and_values(tmp_path):
    written = make_kitti_tree(tmp_path, 2015)
    split = {name: discover_kitti(tmp_path, 2015, name)
             for name in ("train", "val", "trainval", "test")}
    ids = {k: [int(Path(e.left).name[:6]) for e in v] for k, v in split.items()}
    assert ids == {"train": [0, 180], "val": [1, 6], "trainval": [0, 1, 6, 180], "test": [0, 1]}
    assert all(e.disp is None for e in split["test"])
    assert split["val"][0].disp == "training/disp_occ_0/000001_10.png"
    noc = discover_kitti(tmp_path, 2015, "val", gt="noc")
    assert noc[0].disp == "training/disp_noc_0/000001_10.png"
    s = ListDataset(tmp_path, split["val"])[0]
    np.testing.assert_allclose(s["disp"].numpy(), written[1], atol=1e-6)
    assert torch.equal(s["valid"], s["disp"] > 0) and 0.3 < s["valid"].float().mean() < 0.9
    t = ListDataset(tmp_path, split["test"])[1]
    assert "disp" not in t and t["name"] == "testing/image_2/000001_10.png"


def test_kitti2012_layout_and_paper_split(tmp_path):
    make_kitti_tree(tmp_path, 2012, train_ids=(0, 179, 180, 193, 194))
    val = discover_kitti(tmp_path, 2012, "val")
    assert [Path(e.left).name for e in val] == ["000180_10.png", "000193_10.png"]
    assert val[0].right == "training/colored_1/000180_10.png"
    assert val[0].disp == "training/disp_occ/000180_10.png"
    assert len(discover_kitti(tmp_path, 2012, "train")) == 3
    assert len(KITTI2012_VAL) == 14 and len(KITTI2015_VAL) == 20


@pytest.mark.parametrize("layout", ["eval3", "2014"])
def test_middlebury_layouts(tmp_path, layout):
    root = tmp_path / ("MiddEval3" if layout == "eval3" else "mb2014")
    make_middlebury_tree(root, layout)
    # MiddEval3 is found from its parent folder too.
    top = tmp_path if layout == "eval3" else root
    train = discover_middlebury(top, "training", "Q")
    assert len(train) == 2 and all(e.disp for e in train)
    ds = ListDataset(top, train, calib=True)
    s = ds[0]
    assert s["ndisp"] == 32
    # inf in the PFM is unknown: invalid and 0.
    assert not s["valid"][:3, :5].any() and (s["disp"][:3, :5] == 0).all()
    assert s["valid"][3:].all()
    test = discover_middlebury(top, "test", "Q")
    assert [e.disp for e in test] == ([None] if layout == "eval3" else [])


def test_discovery_leaves_out_and_names_incomplete_samples(tmp_path):
    kitti = tmp_path / "kitti"
    make_kitti_tree(kitti, 2015, train_ids=(0, 2, 3), test_ids=(0, 1))
    (kitti / "training" / "image_3" / "000002_10.png").unlink()
    (kitti / "training" / "disp_occ_0" / "000003_10.png").unlink()
    (kitti / "testing" / "image_3" / "000001_10.png").unlink()
    incomplete: list[str] = []
    train = discover_kitti(kitti, 2015, "train", incomplete=incomplete)
    assert [Path(e.left).name for e in train] == ["000000_10.png"]
    assert incomplete == [
        "training/image_2/000002_10.png: missing training/image_3/000002_10.png",
        "training/image_2/000003_10.png: missing training/disp_occ_0/000003_10.png"]
    incomplete.clear()
    test = discover_kitti(kitti, 2015, "test", incomplete=incomplete)
    assert [Path(e.left).name for e in test] == ["000000_10.png"]  # no ground truth needed
    assert incomplete == ["testing/image_2/000001_10.png: missing testing/image_3/000001_10.png"]
    assert len(discover_kitti(kitti, 2015, "train")) == 1  # without the list, as before

    midd = tmp_path / "MiddEval3"
    make_middlebury_tree(midd, "eval3")
    (midd / "trainingQ" / "Motorcycle" / "calib.txt").unlink()
    incomplete.clear()
    train = discover_middlebury(midd, "training", "Q", incomplete=incomplete)
    assert [e.left for e in train] == ["trainingQ/Adirondack/im0.png"]
    assert incomplete == ["trainingQ/Motorcycle: missing trainingQ/Motorcycle/calib.txt"]


def test_make_lists_command(tmp_path, capsys):
    make_kitti_tree(tmp_path / "kitti", 2015)
    assert cli.main(["make-lists", "kitti2015", str(tmp_path / "kitti"), "-o",
                     str(tmp_path / "lists")]) == 0
    out = capsys.readouterr().out
    assert "kitti15_train.txt: 2 samples" in out and "kitti15_test.txt: 2 samples" in out
    val = read_list(tmp_path / "lists" / "kitti15_val.txt")
    assert val == discover_kitti(tmp_path / "kitti", 2015, "val")
    (tmp_path / "empty").mkdir()
    assert cli.main(["make-lists", "sceneflow", str(tmp_path / "empty"), "-o",
                     str(tmp_path / "lists2")]) == 2
    assert "frames_finalpass" in capsys.readouterr().err
