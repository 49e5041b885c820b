"""The resumable training sampler."""

from __future__ import annotations

import pytest

from gwcnet.data.sampler import ResumableSampler


def test_sampler_global_batches_match_across_world_sizes():
    single = ResumableSampler(50, batch_size=8, world_size=1, seed=4)
    ranks = [ResumableSampler(50, batch_size=4, world_size=2, rank=r, seed=4)
             for r in range(2)]
    for s in [single, *ranks]:
        s.set_epoch(3)
    one = [i for i, _ in single]
    per_rank = [[i for i, _ in s] for s in ranks]
    assert len(one) == 48 and single.batches_per_epoch == 6  # incomplete batch dropped
    for k in range(6):
        union = per_rank[0][4 * k:4 * k + 4] + per_rank[1][4 * k:4 * k + 4]
        assert sorted(union) == sorted(one[8 * k:8 * k + 8])
    single.set_epoch(4)
    assert [i for i, _ in single] != one  # reshuffled per epoch
    single.set_epoch(3, start_batch=4)
    assert [i for i, _ in single] == one[32:] and len(single) == 16
    with pytest.raises(ValueError, match="fewer than one global batch"):
        ResumableSampler(5, batch_size=4, world_size=2)
