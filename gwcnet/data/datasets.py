"""Stereo data sets: the synthetic one and those read from list files.

Data sets (all :class:`StereoDataset`, samples as described in :mod:`gwcnet.data.transforms`):

* ``synthetic``: :class:`SyntheticDataset`, procedural pairs with exact disparity
  (:mod:`gwcnet.data.synthetic`); the default, needing no download.
* ``sceneflow``, ``kitti2015``, ``kitti2012``, ``middlebury``: :class:`ListDataset`, the
  samples of a list file (:func:`gwcnet.data.lists.read_list`) or of the standard folder layout
  (:func:`gwcnet.data.lists.discover`).  KITTI disparity is a 16-bit PNG (value / 256, 0 = unknown);
  Middlebury's PFM ``inf`` is unknown, and each Middlebury sample carries ``"ndisp"`` from the
  scene's ``calib.txt``.

:func:`open_dataset` opens any of them by name.

Bad samples: a file that is missing or unreadable raises :class:`SampleError` naming the
file.  With ``on_error="replace"`` (training) the data set logs nothing itself but returns the
next readable sample and lists what it skipped under the sample's ``"bad"`` key, so that the
training loop, in the main process, can log and count them (and stop when there are too many);
``on_error="skip"`` (evaluation) returns a ``{"skipped": True}`` placeholder that
:func:`collate` drops.
"""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from . import io as gio
from .lists import LIST_DATASETS, ListEntry, discover, read_list
from .synthetic import SyntheticConfig, render_pair
from .transforms import Transform

__all__ = [
    "DATASETS",
    "DEFAULT_PROTOCOL",
    "SampleError",
    "StereoDataset",
    "ListDataset",
    "SyntheticDataset",
    "collate",
    "worker_init",
    "stop_workers",
    "open_dataset",
]

DATASETS = ("synthetic",) + LIST_DATASETS
# The authors' evaluation protocol of each data set (see gwcnet.data.transforms.eval_transform).
DEFAULT_PROTOCOL = {"synthetic": "pad16", "sceneflow": "sceneflow", "kitti2015": "kitti",
                    "kitti2012": "kitti", "middlebury": "pad16"}
ON_ERROR = ("raise", "replace", "skip")

log = logging.getLogger(__name__)


class SampleError(RuntimeError):
    """A sample that cannot be loaded; the message names the sample and the file."""


# ------------------------------------------------------------------------------------ datasets

def _image_tensor(array: np.ndarray) -> torch.Tensor:
    """uint8 ``[H, W, 3]`` (or float in [0, 1]) -> float32 ``[3, H, W]`` in [0, 1]."""
    t = torch.from_numpy(np.ascontiguousarray(array)).permute(2, 0, 1)
    return t.float().div_(255.0) if t.dtype == torch.uint8 else t.float()


class StereoDataset(Dataset):
    """Base class: loading by :meth:`load`, then the transform, with bad-sample handling.

    ``dataset[i]`` or ``dataset[(i, epoch)]`` (what :class:`gwcnet.data.sampler.ResumableSampler`
    yields): the transform's random generator is seeded by ``(seed, i, epoch)``, so a sample is
    the same in any worker, on any rank and after a resume.
    """

    def __init__(self, transform: Transform | None = None, seed: int = 0,
                 on_error: str = "raise", max_tries: int = 8):
        if on_error not in ON_ERROR:
            raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
        self.transform = transform
        self.seed = seed
        self.on_error = on_error
        self.max_tries = max_tries

    def load(self, index: int) -> dict:
        """The raw sample ``index`` (images in [0, 1], plus ``"name"`` and ``"orig_size"``)."""
        raise NotImplementedError

    def sample_name(self, index: int) -> str:
        raise NotImplementedError

    def _get(self, index: int, epoch: int) -> dict:
        sample = self.load(index)
        if self.transform is not None:
            rng = np.random.default_rng([self.seed, index, epoch])
            sample = self.transform(sample, rng)
        sample["index"] = index
        return sample

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        index, epoch = key if isinstance(key, tuple) else (key, 0)
        n = len(self)
        if not 0 <= index < n:
            raise IndexError(f"sample index {index} out of range for {n} samples")
        if self.on_error == "raise":
            return self._get(index, epoch)
        bad = []
        # Replacement walks to the following samples: deterministic, so a resumed or
        # repeated run sees the same data.
        tries = self.max_tries if self.on_error == "replace" else 1
        for k in range(tries):
            candidate = (index + k) % n
            try:
                sample = self._get(candidate, epoch)
            except SampleError as exc:
                bad.append(str(exc))
                continue
            sample["bad"] = bad
            return sample
        if self.on_error == "skip":
            return {"skipped": True, "bad": bad, "name": self.sample_name(index)}
        raise SampleError(f"{tries} consecutive unreadable samples from index {index}; "
                          f"last: {bad[-1]}")


class ListDataset(StereoDataset):
    """Samples from list entries relative to ``root``.

    Args:
        root: data set root folder.
        entries: the samples (from :func:`read_list` or a ``discover_*`` function).
        transform, seed, on_error: see :class:`StereoDataset`.
        calib: read ``calib.txt`` beside the left image and add ``"ndisp"`` (Middlebury).
        check_files: verify at construction that every listed file exists (raises a
            ``FileNotFoundError`` naming the first missing ones).
    """

    def __init__(self, root: str | os.PathLike, entries: Sequence[ListEntry],
                 transform: Transform | None = None, seed: int = 0, on_error: str = "raise",
                 calib: bool = False, check_files: bool = True):
        super().__init__(transform, seed, on_error)
        self.root = Path(root)
        self.entries = list(entries)
        self.calib = calib
        if not self.entries:
            raise ValueError(f"no samples for the data set at {self.root}")
        if check_files:
            self._check_files()

    @property
    def has_gt(self) -> bool:
        return all(e.disp is not None for e in self.entries)

    def _check_files(self) -> None:
        missing = []
        for e in self.entries:
            paths = [e.left, e.right] + ([e.disp] if e.disp else [])
            missing += [p for p in paths if not (self.root / p).is_file()]
        if missing:
            shown = ", ".join(str(self.root / p) for p in missing[:5])
            raise FileNotFoundError(f"{len(missing)} listed files are missing under "
                                    f"{self.root}, e.g. {shown}")

    def __len__(self) -> int:
        return len(self.entries)

    def sample_name(self, index: int) -> str:
        return self.entries[index].left

    def _read(self, index: int, rel: str, reader):
        path = self.root / rel
        try:
            return reader(path)
        except (OSError, ValueError) as exc:
            raise SampleError(f"sample {self.sample_name(index)!r}: cannot read {path}: "
                              f"{type(exc).__name__}: {exc}") from exc

    def load(self, index: int) -> dict:
        e = self.entries[index]
        left = self._read(index, e.left, gio.read_image)
        right = self._read(index, e.right, gio.read_image)
        if left.shape != right.shape:
            raise SampleError(f"sample {e.left!r}: left image {self.root / e.left} is "
                              f"{left.shape[1]}x{left.shape[0]} but right image "
                              f"{self.root / e.right} is {right.shape[1]}x{right.shape[0]}")
        h, w = left.shape[:2]
        sample = {"left": _image_tensor(left), "right": _image_tensor(right), "name": e.left,
                  "orig_size": torch.tensor([h, w], dtype=torch.int64)}
        if e.disp is not None:
            disp, valid = self._read(index, e.disp, gio.read_disparity)
            if disp.shape != (h, w):
                raise SampleError(f"sample {e.left!r}: disparity {self.root / e.disp} is "
                                  f"{disp.shape[1]}x{disp.shape[0]}, the images {w}x{h}")
            sample["disp"] = torch.from_numpy(disp)
            sample["valid"] = torch.from_numpy(valid)
        if self.calib:
            calib_path = str(Path(e.left).parent / "calib.txt")
            sample["ndisp"] = self._read(index, calib_path, gio.read_middlebury_calib).ndisp
        return sample


class SyntheticDataset(StereoDataset):
    """``length`` procedural pairs (:mod:`gwcnet.data.synthetic`); scene ``i`` is fixed by
    ``(seed, i, split)``, so the ``"train"`` and ``"val"`` splits never share a scene.

    Samples have dense ground truth (``"valid"`` all True) and ``"nonocc"``, the non-occluded
    mask.
    """

    def __init__(self, length: int, config: SyntheticConfig | None = None,
                 transform: Transform | None = None, seed: int = 0, split: str = "train"):
        super().__init__(transform, seed, on_error="raise")
        if length < 1:
            raise ValueError(f"synthetic data set length must be >= 1, got {length}")
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        self.length = length
        self.config = config or SyntheticConfig()
        self.split_id = 0 if split == "train" else 1

    @property
    def has_gt(self) -> bool:
        return True

    def __len__(self) -> int:
        return self.length

    def sample_name(self, index: int) -> str:
        return f"synthetic-{'train' if self.split_id == 0 else 'val'}-{self.seed}-{index:06d}"

    def load(self, index: int) -> dict:
        pair = render_pair([self.seed, index, self.split_id], self.config)
        h, w = pair.disparity.shape
        return {"left": _image_tensor(pair.left), "right": _image_tensor(pair.right),
                "disp": torch.from_numpy(pair.disparity),
                "valid": torch.ones(h, w, dtype=torch.bool),
                "nonocc": torch.from_numpy(pair.nonoccluded),
                "name": self.sample_name(index),
                "orig_size": torch.tensor([h, w], dtype=torch.int64)}


# ------------------------------------------------------------------------------------ batching

def worker_init(worker_id: int) -> None:
    """``worker_init_fn`` of the loaders: data workers ignore SIGINT and SIGTERM.

    A terminal's Ctrl-C and a batch scheduler's time limit signal every process of the job,
    workers included; a worker that died of it would fail the loader under the main process
    while it writes its last checkpoint or report. The main process alone handles the
    signal and shuts its workers down (they also exit when it dies).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def stop_workers(loader) -> None:
    """End the worker processes of a DataLoader (its persistent workers) or of a DataLoader
    iterator now, as the iterator's finaliser would.

    For a loop that ends by an exception: its iterator is then often kept alive by a
    reference cycle through the traceback (the exception of a worker, re-raised, always is)
    until the garbage collector runs, and at exit multiprocessing terminates the workers
    with SIGTERM, which they ignore (:func:`worker_init`), and waits for them: forever."""
    iterator = getattr(loader, "_iterator", loader)  # a DataLoader's persistent iterator
    shutdown = getattr(iterator, "_shutdown_workers", None)
    if shutdown is not None:
        shutdown()


def collate(samples: list[dict]) -> dict:
    """Batch samples: tensors are stacked, numbers become tensors, strings stay lists.

    Placeholders of skipped samples are dropped; the ``"bad"`` messages of every sample are
    concatenated.  A batch whose samples were all skipped holds only ``"bad"`` and
    ``"skipped_names"``.
    """
    batch: dict = {"bad": [msg for s in samples for msg in s.get("bad", ())]}
    skipped = [s["name"] for s in samples if s.get("skipped")]
    if skipped:
        batch["skipped_names"] = skipped
    kept = [s for s in samples if not s.get("skipped")]
    if not kept:
        return batch
    for key in kept[0]:
        if key == "bad":
            continue
        values = [s[key] for s in kept]
        if isinstance(values[0], torch.Tensor):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) > 1:
                raise ValueError(f"cannot batch {key!r} of different shapes {sorted(shapes)} "
                                 f"(samples {[s.get('name') for s in kept]}); use batch size 1 "
                                 f"or a test protocol that gives one size")
            batch[key] = torch.stack(values)
        elif isinstance(values[0], (int, float)) and not isinstance(values[0], bool):
            batch[key] = torch.tensor(values)
        else:
            batch[key] = values
    return batch


def open_dataset(name: str, *, root: str | os.PathLike | None = None,
                 list_file: str | os.PathLike | None = None, split: str = "train",
                 transform: Transform | None = None, seed: int = 0, on_error: str = "raise",
                 synthetic_length: int = 1000,
                 synthetic_config: SyntheticConfig | None = None, pass_: str = "finalpass",
                 gt: str = "occ", resolution: str = "Q") -> StereoDataset:
    """Open data set ``name`` for ``split`` from a list file, or by discovery under ``root``.

    ``synthetic`` ignores ``root``/``list_file`` (``split`` "train" or anything else for its
    validation scenes).  Other sets need ``root``; without ``list_file`` their lists are
    discovered as :func:`discover` does.
    """
    if name == "synthetic":
        return SyntheticDataset(synthetic_length, synthetic_config, transform, seed,
                                "train" if split == "train" else "val")
    if name not in DATASETS:
        raise ValueError(f"unknown data set {name!r}; expected one of {', '.join(DATASETS)}")
    if root is None:
        raise ValueError(f"data set {name!r} needs its root folder (--datapath)")
    if list_file is not None:
        entries = read_list(list_file)
    else:
        incomplete: list[str] = []
        entries = discover(name, root, split, pass_=pass_, gt=gt, resolution=resolution,
                           incomplete=incomplete)
        if incomplete:
            log.warning("%s %s: left out %d incomplete sample(s) with missing files, e.g. %s",
                        name, split, len(incomplete), incomplete[0])
        if not entries:
            raise FileNotFoundError(f"no {name} samples for split {split!r} under {root}")
    return ListDataset(root, entries, transform, seed, on_error, calib=name == "middlebury")
