"""Which kernels the built library registers, read from the dispatcher's table: this needs no
GPU, so a machine without one (CI, which builds the CUDA kernels with GWC_FORCE_CUDA=1)
checks that every CUDA kernel it compiled is in the library and reachable."""

from __future__ import annotations

import os

import pytest
import torch

import gwc_ops

# _build_info is a plain function of the library, not a tensor op.
OPS = sorted(name for name in torch._C._dispatch_get_all_op_names()
             if name.startswith("gwc_ops::") and name != "gwc_ops::_build_info")
PUBLIC = [name for name in OPS if not name.split("::")[1].startswith("_")]
CUDA_BUILT = gwc_ops.build_info()["cuda"] is not None


def _has(op: str, key: str) -> bool:
    return torch._C._dispatch_has_kernel_for_dispatch_key(op, key)


def test_every_op_of_the_schema_is_registered():
    assert set(PUBLIC) == {f"gwc_ops::{n}" for n in (
        "gwc_volume", "concat_volume", "cost_volume", "soft_argmin", "upsample_soft_argmin",
        "upsample_soft_argmin_entropy")}
    assert len(OPS) == 13, OPS  # the six, their backward ops and the head's two halves


@pytest.mark.parametrize("op", OPS)
def test_cpu_and_meta_kernels_are_registered(op):
    assert _has(op, "CPU") and _has(op, "Meta"), op


@pytest.mark.parametrize("op", PUBLIC)
def test_public_ops_have_autograd(op):
    assert _has(op, "Autograd"), op


@pytest.mark.skipif(os.environ.get("GWC_FORCE_CUDA") != "1" and not CUDA_BUILT,
                    reason="a CPU-only build (GWC_FORCE_CUDA=1 or a visible GPU builds CUDA)")
@pytest.mark.parametrize("op", OPS)
def test_cuda_kernels_are_registered_where_they_were_built(op):
    """GWC_FORCE_CUDA=1 (CI's build) must give a library with the CUDA kernels in it, each op
    dispatching to one; on a GPU machine the same holds for the default build."""
    assert CUDA_BUILT, f"GWC_FORCE_CUDA=1 but the library was built without CUDA: " \
                       f"{gwc_ops.build_info()}"
    assert _has(op, "CUDA"), f"{op} has no CUDA kernel in a CUDA build"
