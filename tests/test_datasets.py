"""Data sets: the synthetic set, open_dataset, bad samples, augmentation per (index, epoch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from data_trees import make_kitti_tree
from gwcnet.data import io as gio
from gwcnet.data import transforms as T
from gwcnet.data.datasets import ListDataset, SampleError, SyntheticDataset, collate, open_dataset
from gwcnet.data.lists import discover_kitti, write_list
from gwcnet.data.sampler import ResumableSampler
from gwcnet.data.synthetic import SyntheticConfig

SMALL = SyntheticConfig(height=48, width=80, min_disp=1.0, max_disp=20.0)


def test_synthetic_dataset_splits_and_keys():
    train = SyntheticDataset(4, SMALL, seed=3)
    val = SyntheticDataset(4, SMALL, seed=3, split="val")
    s = train[1]
    assert s["left"].shape == (3, 48, 80) and s["disp"].shape == (48, 80)
    assert s["valid"].all() and s["nonocc"].dtype == torch.bool
    assert s["orig_size"].tolist() == [48, 80] and s["index"] == 1
    assert torch.equal(train[1]["left"], s["left"])
    assert not torch.equal(val[1]["left"], s["left"])


def test_open_dataset_from_list_and_discovery(tmp_path):
    make_kitti_tree(tmp_path, 2015)
    write_list(tmp_path / "l.txt", discover_kitti(tmp_path, 2015, "val"))
    a = open_dataset("kitti2015", root=tmp_path, list_file=tmp_path / "l.txt")
    b = open_dataset("kitti2015", root=tmp_path, split="val")
    assert a.entries == b.entries and a.has_gt
    with pytest.raises(ValueError, match="--datapath"):
        open_dataset("kitti2015")
    syn = open_dataset("synthetic", synthetic_length=3, synthetic_config=SMALL)
    assert len(syn) == 3


# -------------------------------------------------------------------------------- bad samples

def test_missing_files_are_named_at_construction(tmp_path):
    make_kitti_tree(tmp_path, 2015)
    entries = discover_kitti(tmp_path, 2015, "trainval")
    (tmp_path / entries[2].right).unlink()
    with pytest.raises(FileNotFoundError, match="000006_10.png"):
        ListDataset(tmp_path, entries)


def test_unreadable_sample_raise_replace_skip(tmp_path):
    make_kitti_tree(tmp_path, 2015)
    entries = discover_kitti(tmp_path, 2015, "trainval")
    bad_file = tmp_path / entries[1].left
    bad_file.write_bytes(b"not a png at all")
    with pytest.raises(SampleError, match="000001_10.png"):
        ListDataset(tmp_path, entries)[1]
    replaced = ListDataset(tmp_path, entries, on_error="replace")[1]
    assert replaced["index"] == 2 and len(replaced["bad"]) == 1
    assert str(bad_file) in replaced["bad"][0]
    skip = ListDataset(tmp_path, entries, on_error="skip")
    batch = collate([skip[0], skip[1], skip[2]])
    assert batch["left"].shape[0] == 2 and batch["skipped_names"] == [entries[1].left]
    assert len(batch["bad"]) == 1 and batch["index"].tolist() == [0, 2]
    # Every sample bad: replacement gives up with a clear error instead of looping.
    for e in entries:
        (tmp_path / e.left).write_bytes(b"junk")
    with pytest.raises(SampleError, match="consecutive unreadable"):
        ListDataset(tmp_path, entries, on_error="replace")[0]


def test_mismatched_sizes_are_reported(tmp_path):
    make_kitti_tree(tmp_path, 2015)
    entries = discover_kitti(tmp_path, 2015, "val")
    gio.write_image(tmp_path / entries[0].right, np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(SampleError, match="right image"):
        ListDataset(tmp_path, entries)[0]


def test_augmentation_is_a_function_of_index_and_epoch():
    ds = SyntheticDataset(3, SMALL, transform=T.train_transform((32, 48)), seed=1)
    assert torch.equal(ds[(1, 5)]["left"], ds[(1, 5)]["left"])
    assert not torch.equal(ds[(1, 5)]["left"], ds[(1, 6)]["left"])
    sampler = ResumableSampler(3, batch_size=1, seed=0)
    sampler.set_epoch(2)
    loaded = [b["left"] for b in DataLoader(ds, batch_size=1, sampler=sampler,
                                            collate_fn=collate, num_workers=2)]
    direct = [ds[key]["left"][None] for key in sampler]
    assert all(torch.equal(a, b) for a, b in zip(loaded, direct)) and len(loaded) == 3
