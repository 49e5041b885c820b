"""Selection of the cost-volume operator implementation used by the GwcNet model.

The model never calls ``gwc_ops`` directly: it asks an :class:`Ops` object for the three
model-level steps that touch the custom operators,

``cost_volume``
    the group-wise correlation volume, concatenated (for GwcNet-gc) with the concatenation
    volume;
``disparity_head``
    trilinear upsampling of a low-resolution cost to full resolution, softmax over disparity and
    soft-argmin regression;
``gwc_volume`` / ``concat_volume``
    the two volumes on their own.

Two implementations exist, chosen by name:

``"fused"``
    the compiled operators (needs the built extension ``gwc_ops/_C``): the one-pass
    ``gwc_ops.cost_volume`` for GwcNet-gc's combined volume (``gwc_ops.gwc_volume`` for
    GwcNet-g), and the fused head ``gwc_ops.upsample_soft_argmin``, which never stores the
    full-resolution [B, D, H, W] volume;
``"reference"``
    the plain-PyTorch formulas of ``gwc_ops.reference`` (the authors' literal algorithm: two
    volumes and a torch.cat, F.interpolate + softmax + soft-argmin).

Both modules provide the same functions, so :class:`Ops` calls them by name.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Optional, Tuple, Union

import torch
from torch import Tensor

__all__ = ["IMPLS", "Ops", "get_ops"]

IMPLS = ("fused", "reference")

# Module that provides gwc_volume / concat_volume / cost_volume / upsample_soft_argmin per impl.
_IMPL_MODULES = {"fused": "gwc_ops", "reference": "gwc_ops.reference"}


class Ops:
    """The cost-volume steps of GwcNet, backed by one operator implementation.

    Instances are stateless apart from the operator module; they pickle by name, so a pickled
    model re-resolves its operators (and the compiled extension) when it is unpickled.
    """

    def __init__(self, name: str, functions: ModuleType):
        self.name = name
        self._fn = functions

    def __repr__(self) -> str:
        return f"Ops({self.name!r})"

    def __reduce__(self):
        return (get_ops, (self.name,))

    def gwc_volume(self, left: Tensor, right: Tensor, max_disp: int, num_groups: int) -> Tensor:
        """[B, C, H, W] x 2 -> [B, num_groups, max_disp, H, W] group-wise correlation volume."""
        return self._fn.gwc_volume(left, right, max_disp, num_groups)

    def concat_volume(self, left: Tensor, right: Tensor, max_disp: int) -> Tensor:
        """[B, C, H, W] x 2 -> [B, 2C, max_disp, H, W] concatenation volume."""
        return self._fn.concat_volume(left, right, max_disp)

    def cost_volume(
        self,
        gwc_left: Tensor,
        gwc_right: Tensor,
        max_disp: int,
        num_groups: int,
        concat_left: Optional[Tensor] = None,
        concat_right: Optional[Tensor] = None,
    ) -> Tensor:
        """The cost volume fed to the 3D aggregation network.

        Args:
            gwc_left, gwc_right: [B, C, H, W] features for the group-wise correlation.
            max_disp: number of disparity planes D (at this resolution).
            num_groups: G, dividing C.
            concat_left, concat_right: [B, Cc, H, W] features for the concatenation volume, or
                None (GwcNet-g) for the group-wise correlation volume alone.

        Returns:
            [B, G, D, H, W], or [B, G + 2 Cc, D, H, W] with the concatenation volume appended
            after the correlation channels (the authors' channel order).
        """
        if concat_left is None:
            return self.gwc_volume(gwc_left, gwc_right, max_disp, num_groups)
        return self._fn.cost_volume(
            gwc_left, gwc_right, concat_left, concat_right, max_disp, num_groups
        )

    def disparity_head(self, cost: Tensor, maxdisp: int, size: Tuple[int, int],
                       return_entropy: bool = False) -> Union[Tensor, Tuple[Tensor, Tensor]]:
        """Full-resolution disparity from a low-resolution cost.

        Args:
            cost: [B, 1, D', H', W'] matching cost (higher = more likely), typically at 1/4
                resolution with D' = maxdisp // 4.
            maxdisp: number of disparity planes after upsampling.
            size: (H, W) of the output.
            return_entropy: also return each pixel's softmax entropy (detached).

        Returns:
            [B, H, W] disparity ``sum_k k * softmax(upsampled cost)[k]``: float64 for a
            float64 cost, float32 otherwise; with ``return_entropy``, (disparity, entropy
            ``-sum_k p_k log p_k`` [B, H, W] of the same dtype: 0 certain, log maxdisp
            uniform).
        """
        # Half types are upcast (under autocast or in a half-precision model): a bf16 disparity
        # in [0, 192) would be quantised to steps of up to 1 px, far above the network's
        # accuracy. float32 and float64 costs keep their precision.
        if cost.dtype not in (torch.float32, torch.float64):
            cost = cost.float()
        return self._fn.upsample_soft_argmin(cost, maxdisp, size, return_entropy)


_CACHE: dict = {}


def get_ops(impl: str) -> Ops:
    """The :class:`Ops` for ``impl`` ("fused" or "reference"), imported on first use.

    Raises:
        ValueError: ``impl`` is not one of :data:`IMPLS`.
        ImportError: the ``gwc_ops`` package (or its compiled extension) cannot be imported.
    """
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(map(repr, IMPLS))}; got {impl!r}")
    if impl not in _CACHE:
        try:
            functions = importlib.import_module(_IMPL_MODULES[impl])
        except ImportError as exc:
            raise ImportError(
                f"impl={impl!r} needs the gwc_ops package with its compiled extension "
                f"(gwc_ops/_C); build it with `pip install -e .` from the repository root "
                f"({type(exc).__name__}: {exc})"
            ) from exc
        _CACHE[impl] = Ops(impl, functions)
    return _CACHE[impl]
