"""numpy arrays and torch tensors alike: the functions of ``depth`` and ``confidence`` take
either and return the input's kind."""

from __future__ import annotations

from typing import Union

import numpy as np
import torch
from torch import Tensor

__all__ = ["Array", "as_tensor", "like"]

Array = Union[np.ndarray, Tensor]


def as_tensor(x: Array) -> Tensor:
    """``x`` as a tensor: a numpy array shares its memory (made contiguous first)."""
    return torch.from_numpy(np.ascontiguousarray(x)) if isinstance(x, np.ndarray) else x


def like(t: Tensor, reference: Array) -> Array:
    """``t`` as the kind of ``reference``: numpy (on the CPU) for a numpy reference."""
    return t.cpu().numpy() if isinstance(reference, np.ndarray) else t
