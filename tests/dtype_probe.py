"""What dtype a network's convolutions really run in (for the ``--amp`` tests)."""

from __future__ import annotations

from torch.utils._python_dispatch import TorchDispatchMode


class ConvolutionDtypes(TorchDispatchMode):
    """Records the dtype of the input of every convolution that runs under it: the aten ops
    below autocast and oneDNN's fused CPU convolutions alike."""

    def __init__(self):
        super().__init__()
        self.dtypes = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if "convolution" in func.__name__:
            self.dtypes.add(args[0].dtype)
        return func(*args, **(kwargs or {}))
