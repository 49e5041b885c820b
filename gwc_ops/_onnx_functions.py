"""ONNX translations of the gwc_ops forward ops, in standard ONNX operators (opset 18).

Traced ONNX Script functions for the dynamo exporter (``torch.onnx.export(..., dynamo=True,
custom_translation_table=gwc_ops.onnx.translation_table())``).  Imported only by
:func:`gwc_ops.onnx.translation_table`, so that importing gwc_ops never imports onnxscript.

Every function emits a fixed number of nodes whatever ``max_disp`` and the image size are,
and no constant in the graph grows with them: the disparity shift is computed at run time
(Range, Sub, comparisons) as index tensors that Gather ops read through.

The volumes (B, C, H, W, D as in gwc_ops; G groups of Cg = C / G channels):

* concatenation half: each image is padded with one zero column and flattened to
  [B, C, H * (W + 1)]; one Gather with a run-time [D, H, W] index (``y * (W + 1) + x - d``
  for the right image, ``... + x`` for the left, and the zero column where ``x < d``) writes
  [B, C, D, H, W] directly: no Transpose and no Where over the volume;
* group-wise correlation: a banded correlation, one MatMul.  The columns are cut into tiles
  of T = D; each tile of left features ([T, Cg] per row and group) is multiplied by the 2T
  right-image columns it can match ([Cg, 2T]: two adjacent tiles of the right features
  padded with T zero columns in front, so that columns outside the image are zeros and the
  products for ``x < d`` are exactly 0).  One Gather with a run-time [D, H, W] index then
  picks [B, G, D, H, W] out of the [.., T, 2T] products.  The temporary is twice the volume
  (a shifted copy of the right features multiplied elementwise would be Cg times the
  volume, before its reduction), and the arithmetic is batched matrix products (in ONNX
  Runtime about a quarter of the memory and a fifth of the time of the elementwise
  product; docs/export.md has the numbers).

Precision: float32 and float64 are computed in their own type; float16 / bfloat16 are cast
to float32 for the arithmetic and the result cast back, as the fused kernels accumulate in
float32.
"""

from __future__ import annotations

from onnxscript import ir
from onnxscript import opset18 as op

_HALF_TYPES = (ir.DataType.FLOAT16, ir.DataType.BFLOAT16)
_INT64_MAX = 2**63 - 1  # a Slice end meaning "to the end"


def _compute_type(x) -> ir.DataType:
    """The arithmetic's dtype for an input x: float32 for half types, else x's own.

    Dtypes are taken from the op's inputs (which the exporter annotates): the values made
    inside these functions need not carry one.
    """
    return ir.DataType.FLOAT if x.dtype in _HALF_TYPES else x.dtype


def _widen(x):
    """x in its compute type (see _compute_type)."""
    return op.Cast(x, to=ir.DataType.FLOAT) if x.dtype in _HALF_TYPES else x


def _narrow(x, like):
    """x cast back to like's dtype when like is a half type (the inverse of _widen)."""
    return op.CastLike(x, like) if like.dtype in _HALF_TYPES else x


def _zero(dtype: ir.DataType):
    """A scalar 0."""
    return op.Constant(value=ir.tensor(0, dtype=dtype))


def _ints(*values: int):
    """A 1-D int64 constant."""
    return op.Constant(value_ints=list(values))


def _int(value: int):
    """A scalar int64 constant."""
    return op.Constant(value_int=value)


def _dim(x, axis: int):
    """x.shape[axis] as an int64 scalar."""
    return op.Squeeze(op.Shape(x, start=axis, end=axis + 1), _ints(0))


def _vector(*parts):
    """A 1-D int64 shape from int64 scalars and 1-D tensors (a scalar becomes one entry)."""
    return op.Concat(*[op.Reshape(p, _ints(-1)) for p in parts], axis=0)


def _size(size):
    """The (H, W) argument as a 1-D int64 tensor: the exporter passes its elements as Python
    ints (static sizes) or int64 scalars (dynamic ones)."""
    return _vector(*[_int(s) if isinstance(s, int) else s for s in size])


def _axis(values, axis: int, rank: int = 3):
    """A 1-D tensor of values as a rank-``rank`` tensor along ``axis`` (size 1 elsewhere)."""
    return op.Unsqueeze(values, _ints(*[a for a in range(rank) if a != axis]))


class _Grid:
    """Run-time index arithmetic of one cost volume: the output positions (d, y, x) as
    broadcastable [D, 1, 1], [1, H, 1], [1, 1, W] int64 tensors, the sizes H, W as int64
    scalars, and ``valid`` [D, 1, W] = ``x >= d``."""

    def __init__(self, features, max_disp: int):
        self.height = _dim(features, 2)
        self.width = _dim(features, 3)
        self.d = _axis(op.Range(0, max_disp, 1), 0)
        self.y = _axis(op.Range(0, self.height, 1), 1)
        self.x = _axis(op.Range(0, self.width, 1), 2)
        self.valid = op.GreaterOrEqual(self.x, self.d)


def _padded_rows(features):
    """[B, C, H, W] -> [B, C, H * (W + 1)]: a zero column appended to every row, flattened."""
    padded = op.Pad(features, _ints(0, 1), None, _ints(3))
    return op.Reshape(padded, _ints(0, 0, -1))


def _concat(left, right, grid: _Grid):
    """Concatenation volume [B, 2C, D, H, W], 0 where x < d (exact in every dtype)."""
    row = op.Mul(grid.y, op.Add(grid.width, _int(1)))  # y * (W + 1), [1, H, 1]
    outside = grid.width  # the zero column
    left_index = op.Add(row, op.Where(grid.valid, grid.x, outside))  # [D, H, W]
    right_index = op.Add(row, op.Where(grid.valid, op.Sub(grid.x, grid.d), outside))
    left_part = op.Gather(_padded_rows(left), left_index, axis=2)
    right_part = op.Gather(_padded_rows(right), right_index, axis=2)
    return op.Concat(left_part, right_part, axis=1)


def _groups(features, num_groups: int, perm):
    """[B, C, H, W'] -> [B, G, C/G, H, W'] transposed by perm."""
    dims = op.Shape(features)
    shape = op.Concat(op.Slice(dims, _ints(0), _ints(1)), _ints(num_groups, -1),
                      op.Slice(dims, _ints(2), _ints(4)), axis=0)
    return op.Transpose(op.Reshape(features, shape), perm=perm)


def _gwc(left, right, grid: _Grid, max_disp: int, num_groups: int, dtype: ir.DataType):
    """Group-wise correlation [B, G, D, H, W], 0 where x < d, as a banded MatMul (see the
    module doc) of float32/64 features."""
    tile = max_disp
    tiles = op.Div(op.Add(grid.width, _int(tile - 1)), _int(tile))  # n = ceil(W / T)
    extra = op.Sub(op.Mul(tiles, _int(tile)), grid.width)  # zero columns up to n * T
    # Left: the mean's 1 / Cg applied to the features; tile n, row i is image column n*T + i:
    # [B, G, H, n, T, Cg].
    left = op.Div(left, op.Cast(op.Div(_dim(left, 1), _int(num_groups)), to=dtype))
    left = op.Pad(left, _vector(_int(0), extra), None, _ints(3))
    left = _groups(left, num_groups, perm=[0, 1, 3, 4, 2])  # [B, G, H, n*T, Cg]
    left = op.Reshape(left, _vector(_ints(0, 0, 0), tiles, _ints(tile, -1)))
    # Right: T zero columns in front, so that padded tiles n and n + 1 together are the image
    # columns n*T - T .. n*T + T - 1, every column that tile n can match (zeros outside the
    # image): [B, G, H, n, Cg, 2T], column k being image column n*T - T + k.
    right = op.Pad(right, _vector(_int(tile), extra), None, _ints(3))
    right = _groups(right, num_groups, perm=[0, 1, 3, 2, 4])  # [B, G, H, Cg, (n+1)*T]
    right = op.Reshape(right, _vector(_ints(0, 0, 0, 0), op.Add(tiles, _int(1)), _int(tile)))
    window = op.Concat(
        op.Slice(right, _ints(0), op.Reshape(tiles, _ints(1)), _ints(4)),
        op.Slice(right, _ints(1), _ints(_INT64_MAX), _ints(4)),
        axis=5,
    )
    window = op.Transpose(window, perm=[0, 1, 2, 4, 3, 5])
    # band[.., y, n, i, k] pairs left column x = n*T + i with right column n*T - T + k, the
    # disparity d = i + T - k: flat position ((y * n + x // T) * T + i) * 2T + i + T - d.
    band = op.MatMul(left, window)  # [B, G, H, n, T, 2T]
    band = op.Reshape(band, _ints(0, 0, -1))
    tile_start = op.Add(op.Mul(grid.y, tiles), op.Div(grid.x, _int(tile)))  # y * n + x // T
    in_tile = op.Sub(op.Mul(op.Mod(grid.x, _int(tile)), _int(2 * tile + 1)), grid.d)
    index = op.Add(op.Mul(tile_start, _int(2 * tile * tile)), op.Add(in_tile, _int(tile)))
    return op.Gather(band, index, axis=2)  # [B, G, D, H, W]


def gwc_volume(left, right, max_disp: int, num_groups: int):
    """gwc_ops::gwc_volume: [B, C, H, W] x 2 -> [B, G, D, H, W]."""
    grid = _Grid(left, max_disp)
    out = _gwc(_widen(left), _widen(right), grid, max_disp, num_groups, _compute_type(left))
    return _narrow(out, left)


def concat_volume(left, right, max_disp: int):
    """gwc_ops::concat_volume: [B, C, H, W] x 2 -> [B, 2C, D, H, W]."""
    return _concat(left, right, _Grid(left, max_disp))


def cost_volume(gwc_left, gwc_right, concat_left, concat_right, max_disp: int, num_groups: int):
    """gwc_ops::cost_volume: [B, C, H, W] x 2, [B, Cc, H, W] x 2 -> [B, G + 2 Cc, D, H, W]."""
    grid = _Grid(gwc_left, max_disp)
    gwc = _gwc(_widen(gwc_left), _widen(gwc_right), grid, max_disp, num_groups,
               _compute_type(gwc_left))
    return op.Concat(_narrow(gwc, gwc_left), _concat(concat_left, concat_right, grid), axis=1)


def _regression(cost, dtype: ir.DataType, with_entropy: bool):
    """Softmax over disparity and soft-argmin of a float32/64 cost [B, D, H, W] of dtype.

    Returns:
        (disparity, log-sum-exp, entropy or None), each [B, H, W] in cost's dtype.
    """
    planes = op.Reshape(op.Cast(op.Range(0, _dim(cost, 1), 1), to=dtype), _ints(1, -1, 1, 1))
    prob = op.Softmax(cost, axis=1)
    disparity = op.ReduceSum(op.Mul(prob, planes), _ints(1), keepdims=0)
    lse = op.ReduceLogSumExp(cost, _ints(1), keepdims=0)
    entropy = None
    if with_entropy:
        # -sum p log p; a plane with p = 0 adds 0 (not 0 * -inf for a cost of -inf).
        terms = op.Mul(prob, op.LogSoftmax(cost, axis=1))
        terms = op.Where(op.Greater(prob, _zero(dtype)), terms, _zero(dtype))
        entropy = op.Neg(op.ReduceSum(terms, _ints(1), keepdims=0))
    return disparity, lse, entropy


def _stats(lse, disparity):
    """The saved statistics [2, B, H, W] (log-sum-exp, disparity) in the compute type, which
    is the kernels' statistics dtype too (float64 for float64, else float32)."""
    return op.Concat(op.Unsqueeze(lse, _ints(0)), op.Unsqueeze(disparity, _ints(0)), axis=0)


def soft_argmin(cost):
    """gwc_ops::soft_argmin: [B, D, H, W] -> [B, H, W]."""
    disparity, _, _ = _regression(_widen(cost), _compute_type(cost), False)
    return _narrow(disparity, cost)


def soft_argmin_forward(cost):
    """gwc_ops::_soft_argmin_forward: -> (disparity [B, H, W], stats [2, B, H, W])."""
    disparity, lse, _ = _regression(_widen(cost), _compute_type(cost), False)
    return _narrow(disparity, cost), _stats(lse, disparity)


def _upsample(cost, max_disp: int, size):
    """[B, 1, D', H', W'] or [B, D', H', W'] -> [B, D, H, W] (float32/64), trilinear as
    ``F.interpolate(size=(max_disp, H, W), mode="trilinear", align_corners=False)``."""
    if len(cost.shape) == 4:
        cost = op.Unsqueeze(cost, _ints(1))
    cost = _widen(cost)
    sizes = op.Concat(op.Shape(cost, start=0, end=2), _ints(max_disp), _size(size), axis=0)
    # half_pixel is PyTorch's align_corners=False for every size, including an output of one
    # row or column ("pytorch_half_pixel" maps that to the first input sample instead).
    upsampled = op.Resize(
        cost, None, None, sizes, mode="linear", coordinate_transformation_mode="half_pixel"
    )
    return op.Squeeze(upsampled, _ints(1))


def upsample_soft_argmin(cost, max_disp: int, size):
    """gwc_ops::upsample_soft_argmin: [B, 1, D', H', W'] -> [B, H, W]."""
    disparity, _, _ = _regression(_upsample(cost, max_disp, size), _compute_type(cost), False)
    return _narrow(disparity, cost)


def upsample_soft_argmin_entropy(cost, max_disp: int, size):
    """gwc_ops::upsample_soft_argmin_entropy: -> (disparity, entropy), [B, H, W] each."""
    disparity, _, entropy = _regression(_upsample(cost, max_disp, size), _compute_type(cost), True)
    return _narrow(disparity, cost), _narrow(entropy, cost)


def upsample_soft_argmin_forward(cost, max_disp: int, size, with_entropy: bool):
    """gwc_ops::_upsample_soft_argmin_forward: -> (disparity [B, H, W], stats [2, B, H, W],
    entropy [B, H, W], or [0, H, W] without with_entropy)."""
    disparity, lse, entropy = _regression(
        _upsample(cost, max_disp, size), _compute_type(cost), with_entropy
    )
    if entropy is None:
        entropy = op.ConstantOfShape(
            op.Concat(_ints(0), _size(size), axis=0), value=ir.tensor([0], dtype=cost.dtype)
        )
    return _narrow(disparity, cost), _stats(lse, disparity), _narrow(entropy, cost)
