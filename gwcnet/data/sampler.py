"""The training sampler: resumable mid-epoch, with the same global batches for any number of
processes."""

from __future__ import annotations

from typing import Iterator

import numpy as np
from torch.utils.data import Sampler

__all__ = ["ResumableSampler"]


class ResumableSampler(Sampler):
    """Training order for one of ``world_size`` processes, resumable mid-epoch.

    Epoch ``e`` is a permutation of the data set seeded by ``(seed, e)`` (or the identity when
    ``shuffle`` is off), cut into global batches of ``batch_size * world_size`` samples (the
    incomplete last one is dropped, as the authors do); rank ``r`` takes the ``r``-th slice
    of ``batch_size`` of each.  The union over ranks of global batch ``k`` is therefore the same
    set of samples for any world size: a single process with the full batch sees the same data.

    Yields ``(index, epoch)`` keys for :class:`gwcnet.data.datasets.StereoDataset`.  :meth:`set_epoch` with
    ``start_batch`` skips the batches a resumed run has already done.
    """

    def __init__(self, length: int, batch_size: int, world_size: int = 1, rank: int = 0,
                 shuffle: bool = True, seed: int = 0):
        if not 0 <= rank < world_size:
            raise ValueError(f"rank must be in [0, {world_size}), got {rank}")
        global_batch = batch_size * world_size
        if length < global_batch:
            raise ValueError(f"the data set has {length} samples, fewer than one global batch "
                             f"of {global_batch} ({batch_size} x {world_size} processes)")
        self.length, self.batch_size = length, batch_size
        self.world_size, self.rank = world_size, rank
        self.shuffle, self.seed = shuffle, seed
        self.epoch, self.start_batch = 0, 0

    @property
    def batches_per_epoch(self) -> int:
        return self.length // (self.batch_size * self.world_size)

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        if not 0 <= start_batch <= self.batches_per_epoch:
            raise ValueError(f"start_batch must be in [0, {self.batches_per_epoch}], "
                             f"got {start_batch}")
        self.epoch, self.start_batch = epoch, start_batch

    def __len__(self) -> int:
        return (self.batches_per_epoch - self.start_batch) * self.batch_size

    def __iter__(self) -> Iterator[tuple[int, int]]:
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(self.length)
        else:
            order = np.arange(self.length)
        gb = self.batch_size * self.world_size
        for k in range(self.start_batch, self.batches_per_epoch):
            lo = k * gb + self.rank * self.batch_size
            for index in order[lo:lo + self.batch_size]:
                yield int(index), self.epoch
