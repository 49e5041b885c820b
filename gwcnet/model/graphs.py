"""CUDA graphs for GwcNet inference at fixed sizes (opt-in: ``model.cuda_graphs = True``).

An eval-mode forward on CUDA without autograd is captured once per input signature (shape,
dtype, device, autocast state, the model's operator and path settings, and the storage of its
parameters and buffers) and replayed afterwards: one launch instead of a few hundred, which
matters when the GPU is faster than Python can queue kernels (small inputs, bfloat16).

The graph reads the model's parameters and buffers where they live, so in-place changes
(``load_state_dict``, optimizer steps, BatchNorm running statistics) are seen by the next
replay; moving or replacing them (``model.to(...)``, assigning new tensors) changes the
signature and captures anew. The outputs are copies, not the graph's static buffers.
"""

from __future__ import annotations

import warnings
import weakref
from collections import OrderedDict
from typing import Callable, List, Tuple

import torch
from torch import Tensor, nn

__all__ = ["GraphCache"]

# Captured sizes kept per model (each holds its own memory pool).
MAX_GRAPHS = 4


def _autocast_state() -> Tuple[bool, torch.dtype]:
    enabled = torch.is_autocast_enabled("cuda")
    if hasattr(torch, "get_autocast_dtype"):
        return enabled, torch.get_autocast_dtype("cuda")
    return enabled, torch.get_autocast_gpu_dtype()


class _Graph:
    """One captured forward: static inputs, the graph, static outputs."""

    def __init__(self, forward: Callable[[Tensor, Tensor], List[Tensor]], left: Tensor,
                 right: Tensor):
        enabled, dtype = _autocast_state()
        self.left, self.right = left.clone(), right.clone()
        # Autocast's cache of weight casts must stay out of the capture: cached casts live in
        # the ordinary pool and are freed when the caller's autocast region ends, while the
        # graph would keep reading them.
        cast = torch.autocast("cuda", dtype=dtype, enabled=enabled, cache_enabled=False)
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream), cast:
            # Warm-up outside the capture: cuDNN autotuning, Triton compilation.
            for _ in range(2):
                forward(self.left, self.right)
        torch.cuda.current_stream().wait_stream(stream)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph), cast:
            self.out = forward(self.left, self.right)

    def __call__(self, left: Tensor, right: Tensor) -> List[Tensor]:
        self.left.copy_(left)
        self.right.copy_(right)
        self.graph.replay()
        return [o.clone() for o in self.out]


class GraphCache:
    """Captured forwards of one model, most recently used last."""

    def __init__(self) -> None:
        self._graphs: "OrderedDict[tuple, _Graph]" = OrderedDict()
        self._failed: set = set()

    def __call__(self, model: nn.Module, forward: Callable[[Tensor, Tensor], List[Tensor]],
                 left: Tensor, right: Tensor, variant: str = "") -> List[Tensor]:
        """``forward(left, right)`` from the graph captured for these inputs and settings;
        ``variant`` names what ``forward`` computes where that differs between calls (the
        disparity alone, or with the entropy)."""
        key = (
            variant, tuple(left.shape), left.dtype, left.device, _autocast_state(),
            torch.is_inference_mode_enabled(), model.impl, model.fast,
            tuple(t.data_ptr() for t in (*model.parameters(), *model.buffers())),
        )
        if key in self._failed:
            return forward(left, right)
        graph = self._graphs.get(key)
        if graph is None:
            try:
                graph = _Graph(forward, left, right)
            except RuntimeError as exc:
                # Something in the forward cannot be captured here: run it eagerly from now on.
                warnings.warn(f"gwcnet: CUDA graph capture failed, running eagerly ({exc})",
                              RuntimeWarning, stacklevel=3)
                self._failed.add(key)
                return forward(left, right)
            self._graphs[key] = graph
            while len(self._graphs) > MAX_GRAPHS:
                self._graphs.popitem(last=False)
        else:
            self._graphs.move_to_end(key)
        return graph(left, right)

    def clear(self) -> None:
        self._graphs.clear()
        self._failed.clear()


_CACHES: "weakref.WeakKeyDictionary[nn.Module, GraphCache]" = weakref.WeakKeyDictionary()


def cache_for(model: nn.Module) -> GraphCache:
    """The model's graph cache (kept beside it, so copies and pickles of it carry none)."""
    cache = _CACHES.get(model)
    if cache is None:
        cache = _CACHES[model] = GraphCache()
    return cache
