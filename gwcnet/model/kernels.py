"""Triton kernels of the fast path: BatchNorm (+ residual) (+ ReLU) on channels-last rows.

A channels-last activation ``[N, C, *S]`` is, in memory, a row-major ``[M, C]`` matrix with
``M = N * prod(S)``: each kernel reads and writes such ``[M, C]`` views, a program taking
``BLOCK_M`` consecutive rows (coalesced: a row is C contiguous values) and every channel.
Statistics and gradient sums accumulate in float32 whatever the storage type (float32,
bfloat16, float16); float64 never comes here (the torch formulas in :mod:`gwcnet.model.layers`
serve it).

The statistics are exact in the sense of Welford/Chan: each program merges per-tile means and
centred second moments, and a one-program finalize kernel merges the programs' partials, so
no ``E[x^2] - E[x]^2`` cancellation occurs. The same finalize kernel produces the per-channel
scale and shift of the normalisation and updates the running statistics in place, so a
training-mode BatchNorm costs three launches forward (partials, finalize, apply) and three
backward (partial sums, finalize, elementwise).

Importing this module needs ``triton``; :mod:`gwcnet.model.layers` imports it only when a CUDA
tensor meets an installed Triton (or, for the tests, under ``TRITON_INTERPRET=1``).
"""

from __future__ import annotations

import functools
from typing import Optional, Tuple

import torch
import triton
import triton.language as tl
from torch import Tensor

__all__ = ["bn_stats", "bn_apply", "bn_eval_apply", "bn_backward"]

# Elements of a [BLOCK_M, BLOCK_C] tile: 8192 keeps a tile of float32 in registers at
# 4 warps (64 values a thread) while giving every thread 16-byte loads for C >= 32.
_TILE = 8192
# Programs of the reduction kernels per streaming multiprocessor: enough to fill the GPU,
# few enough that the finalize kernel's loop over partials stays short.
_PROGRAMS_PER_SM = 4


def _blocks(m: int, c: int) -> Tuple[int, int]:
    block_c = max(16, triton.next_power_of_2(c))
    block_m = max(16, min(1024, _TILE // block_c, triton.next_power_of_2(max(m, 1))))
    return block_m, block_c


@functools.lru_cache(maxsize=None)
def _num_programs(device: torch.device) -> int:
    if device.type == "cuda":
        return _PROGRAMS_PER_SM * torch.cuda.get_device_properties(device).multi_processor_count
    return 8  # the interpreter (tests): a few programs, so the merge of partials is exercised


def _split(m: int, block_m: int, device: torch.device) -> Tuple[int, int]:
    """(programs, rows per program): rows per program is a multiple of block_m."""
    tiles = triton.cdiv(m, block_m)
    programs = max(1, min(tiles, _num_programs(device)))
    rows = triton.cdiv(tiles, programs) * block_m
    return triton.cdiv(m, rows), rows


@triton.jit
def _stats_partial_kernel(
    x_ptr, mean_ptr, m2_ptr, M, C, ROWS,
    BLOCK_M: tl.constexpr, BLOCK_C: tl.constexpr,
):
    pid = tl.program_id(0)
    cols = tl.arange(0, BLOCK_C)
    cmask = cols < C
    row0 = pid * ROWS
    row_end = tl.minimum(row0 + ROWS, M)
    # Counts as vectors (every channel's the same): loop-carried values keep one tensor type.
    n_a = tl.zeros((BLOCK_C,), dtype=tl.float32)
    mean_a = tl.zeros((BLOCK_C,), dtype=tl.float32)
    m2_a = tl.zeros((BLOCK_C,), dtype=tl.float32)
    for start in range(row0, row_end, BLOCK_M):
        rows = start + tl.arange(0, BLOCK_M)
        rmask = rows < row_end
        mask = rmask[:, None] & cmask[None, :]
        offs = rows[:, None].to(tl.int64) * C + cols[None, :]
        x = tl.load(x_ptr + offs, mask=mask, other=0.0).to(tl.float32)
        n_b = tl.minimum(row_end - start, BLOCK_M).to(tl.float32)
        mean_b = tl.sum(x, axis=0) / n_b
        d = tl.where(mask, x - mean_b[None, :], 0.0)
        m2_b = tl.sum(d * d, axis=0)
        # Chan et al.'s merge of two (count, mean, M2) summaries.
        n = n_a + n_b
        delta = mean_b - mean_a
        mean_a = mean_a + delta * (n_b / n)
        m2_a = m2_a + m2_b + delta * delta * (n_a * n_b / n)
        n_a = n
    tl.store(mean_ptr + pid * C + cols, mean_a, mask=cmask)
    tl.store(m2_ptr + pid * C + cols, m2_a, mask=cmask)


@triton.jit
def _stats_finalize_kernel(
    pmean_ptr, pm2_ptr, P, M, C, ROWS,
    w_ptr, b_ptr, rmean_ptr, rvar_ptr,
    mean_ptr, invstd_ptr, scale_ptr, shift_ptr,
    eps, factor,
    UPDATE: tl.constexpr, BLOCK_P: tl.constexpr, BLOCK_C: tl.constexpr,
):
    pid = tl.program_id(0)
    cols = pid * BLOCK_C + tl.arange(0, BLOCK_C)
    cmask = cols < C
    n_a = tl.zeros((BLOCK_C,), dtype=tl.float32)
    mean_a = tl.zeros((BLOCK_C,), dtype=tl.float32)
    m2_a = tl.zeros((BLOCK_C,), dtype=tl.float32)
    for p0 in range(0, P, BLOCK_P):
        ps = p0 + tl.arange(0, BLOCK_P)
        pmask = ps < P
        mask = pmask[:, None] & cmask[None, :]
        offs = ps[:, None] * C + cols[None, :]
        mean_p = tl.load(pmean_ptr + offs, mask=mask, other=0.0)
        m2_p = tl.load(pm2_ptr + offs, mask=mask, other=0.0)
        # Rows of program p: ROWS each, the last one the remainder.
        n_p = tl.where(pmask, tl.minimum(M - ps * ROWS, ROWS), 0).to(tl.float32)
        n_b = tl.sum(n_p, axis=0)
        mean_b = tl.sum(n_p[:, None] * mean_p, axis=0) / n_b
        d = tl.where(mask, mean_p - mean_b[None, :], 0.0)
        m2_b = tl.sum(m2_p, axis=0) + tl.sum(n_p[:, None] * d * d, axis=0)
        n = n_a + n_b
        delta = mean_b - mean_a
        mean_a = mean_a + delta * (n_b / n)
        m2_a = m2_a + m2_b + delta * delta * (n_a * n_b / n)
        n_a = n
    var = m2_a / n_a
    invstd = 1.0 / tl.sqrt(var + eps)
    w = tl.load(w_ptr + cols, mask=cmask, other=1.0).to(tl.float32)
    b = tl.load(b_ptr + cols, mask=cmask, other=0.0).to(tl.float32)
    scale = w * invstd
    tl.store(mean_ptr + cols, mean_a, mask=cmask)
    tl.store(invstd_ptr + cols, invstd, mask=cmask)
    tl.store(scale_ptr + cols, scale, mask=cmask)
    tl.store(shift_ptr + cols, b - mean_a * scale, mask=cmask)
    if UPDATE:
        # nn.BatchNorm's update: the running variance takes the unbiased batch variance.
        rm = tl.load(rmean_ptr + cols, mask=cmask, other=0.0)
        rv = tl.load(rvar_ptr + cols, mask=cmask, other=0.0)
        unbiased = m2_a / (n_a - 1.0)
        new_rm = (1.0 - factor) * rm.to(tl.float32) + factor * mean_a
        new_rv = (1.0 - factor) * rv.to(tl.float32) + factor * unbiased
        tl.store(rmean_ptr + cols, new_rm.to(rm.dtype), mask=cmask)
        tl.store(rvar_ptr + cols, new_rv.to(rv.dtype), mask=cmask)


@triton.jit
def _apply_kernel(
    z_ptr, r_ptr, y_ptr, scale_ptr, shift_ptr, w_ptr, b_ptr, rmean_ptr, rvar_ptr, eps, M, C,
    FROM_RUNNING: tl.constexpr, HAS_RES: tl.constexpr, RELU: tl.constexpr,
    BLOCK_M: tl.constexpr, BLOCK_C: tl.constexpr,
):
    pid = tl.program_id(0)
    rows = pid * BLOCK_M + tl.arange(0, BLOCK_M)
    cols = tl.arange(0, BLOCK_C)
    cmask = cols < C
    mask = (rows < M)[:, None] & cmask[None, :]
    if FROM_RUNNING:
        # Eval mode: the affine of the running statistics, computed here from the live
        # parameters and buffers (nothing cached, so nothing can go stale).
        w = tl.load(w_ptr + cols, mask=cmask, other=1.0).to(tl.float32)
        b = tl.load(b_ptr + cols, mask=cmask, other=0.0).to(tl.float32)
        rm = tl.load(rmean_ptr + cols, mask=cmask, other=0.0).to(tl.float32)
        rv = tl.load(rvar_ptr + cols, mask=cmask, other=1.0).to(tl.float32)
        scale = w / tl.sqrt(rv + eps)
        shift = b - rm * scale
    else:
        scale = tl.load(scale_ptr + cols, mask=cmask, other=0.0)
        shift = tl.load(shift_ptr + cols, mask=cmask, other=0.0)
    offs = rows[:, None].to(tl.int64) * C + cols[None, :]
    z = tl.load(z_ptr + offs, mask=mask, other=0.0).to(tl.float32)
    y = z * scale[None, :] + shift[None, :]
    if HAS_RES:
        y += tl.load(r_ptr + offs, mask=mask, other=0.0).to(tl.float32)
    if RELU:
        y = tl.maximum(y, 0.0)
    tl.store(y_ptr + offs, y.to(y_ptr.dtype.element_ty), mask=mask)


@triton.jit
def _bwd_partial_kernel(
    dy_ptr, y_ptr, z_ptr, mean_ptr, sg_ptr, sgx_ptr, M, C, ROWS,
    RELU: tl.constexpr, BLOCK_M: tl.constexpr, BLOCK_C: tl.constexpr,
):
    pid = tl.program_id(0)
    cols = tl.arange(0, BLOCK_C)
    cmask = cols < C
    mean = tl.load(mean_ptr + cols, mask=cmask, other=0.0)
    row0 = pid * ROWS
    row_end = tl.minimum(row0 + ROWS, M)
    sg = tl.zeros((BLOCK_C,), dtype=tl.float32)
    sgx = tl.zeros((BLOCK_C,), dtype=tl.float32)
    for start in range(row0, row_end, BLOCK_M):
        rows = start + tl.arange(0, BLOCK_M)
        mask = (rows < row_end)[:, None] & cmask[None, :]
        offs = rows[:, None].to(tl.int64) * C + cols[None, :]
        g = tl.load(dy_ptr + offs, mask=mask, other=0.0).to(tl.float32)
        if RELU:
            y = tl.load(y_ptr + offs, mask=mask, other=0.0)
            g = tl.where(y > 0, g, 0.0)
        z = tl.load(z_ptr + offs, mask=mask, other=0.0).to(tl.float32)
        sg += tl.sum(g, axis=0)
        sgx += tl.sum(g * tl.where(mask, z - mean[None, :], 0.0), axis=0)
    tl.store(sg_ptr + pid * C + cols, sg, mask=cmask)
    tl.store(sgx_ptr + pid * C + cols, sgx, mask=cmask)


@triton.jit
def _bwd_finalize_kernel(
    sg_ptr, sgx_ptr, P, M, C, w_ptr, invstd_ptr, dw_ptr, db_ptr, coef_ptr,
    BLOCK_P: tl.constexpr, BLOCK_C: tl.constexpr,
):
    pid = tl.program_id(0)
    cols = pid * BLOCK_C + tl.arange(0, BLOCK_C)
    cmask = cols < C
    sg = tl.zeros((BLOCK_C,), dtype=tl.float32)
    sgx = tl.zeros((BLOCK_C,), dtype=tl.float32)
    for p0 in range(0, P, BLOCK_P):
        ps = p0 + tl.arange(0, BLOCK_P)
        mask = (ps < P)[:, None] & cmask[None, :]
        offs = ps[:, None] * C + cols[None, :]
        sg += tl.sum(tl.load(sg_ptr + offs, mask=mask, other=0.0), axis=0)
        sgx += tl.sum(tl.load(sgx_ptr + offs, mask=mask, other=0.0), axis=0)
    invstd = tl.load(invstd_ptr + cols, mask=cmask, other=0.0)
    w = tl.load(w_ptr + cols, mask=cmask, other=0.0).to(tl.float32)
    tl.store(dw_ptr + cols, sgx * invstd, mask=cmask)
    tl.store(db_ptr + cols, sg, mask=cmask)
    # dz = k * (g - mean(g) - xhat * mean(g * xhat)), xhat = (z - mean) * invstd, k = w * invstd:
    # dz = k * g + c2 + c3 * (z - mean).
    k = w * invstd
    tl.store(coef_ptr + cols, k, mask=cmask)
    tl.store(coef_ptr + C + cols, -k * sg / M, mask=cmask)
    tl.store(coef_ptr + 2 * C + cols, -k * invstd * invstd * sgx / M, mask=cmask)


@triton.jit
def _bwd_elemt_kernel(
    dy_ptr, y_ptr, z_ptr, mean_ptr, coef_ptr, dz_ptr, dr_ptr, M, C,
    RELU: tl.constexpr, HAS_RES: tl.constexpr, BLOCK_M: tl.constexpr, BLOCK_C: tl.constexpr,
):
    pid = tl.program_id(0)
    rows = pid * BLOCK_M + tl.arange(0, BLOCK_M)
    cols = tl.arange(0, BLOCK_C)
    cmask = cols < C
    mask = (rows < M)[:, None] & cmask[None, :]
    mean = tl.load(mean_ptr + cols, mask=cmask, other=0.0)
    k = tl.load(coef_ptr + cols, mask=cmask, other=0.0)
    c2 = tl.load(coef_ptr + C + cols, mask=cmask, other=0.0)
    c3 = tl.load(coef_ptr + 2 * C + cols, mask=cmask, other=0.0)
    offs = rows[:, None].to(tl.int64) * C + cols[None, :]
    g = tl.load(dy_ptr + offs, mask=mask, other=0.0).to(tl.float32)
    if RELU:
        y = tl.load(y_ptr + offs, mask=mask, other=0.0)
        g = tl.where(y > 0, g, 0.0)
    z = tl.load(z_ptr + offs, mask=mask, other=0.0).to(tl.float32)
    dz = k[None, :] * g + c2[None, :] + c3[None, :] * (z - mean[None, :])
    tl.store(dz_ptr + offs, dz.to(dz_ptr.dtype.element_ty), mask=mask)
    if HAS_RES:
        tl.store(dr_ptr + offs, g.to(dr_ptr.dtype.element_ty), mask=mask)


def bn_stats(
    z: Tensor, weight: Tensor, bias: Tensor, running_mean: Optional[Tensor],
    running_var: Optional[Tensor], eps: float, factor: float,
) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """Batch statistics of ``z`` [M, C] (contiguous) and the normalisation's affine.

    Updates ``running_mean`` / ``running_var`` in place with ``factor`` (nn.BatchNorm's
    exponential average factor) when they are given. Returns float32 [C] tensors
    ``(mean, invstd, scale, shift)`` with ``scale = weight * invstd`` and
    ``shift = bias - mean * scale``.
    """
    z = z.contiguous()  # the kernels index rows as m * C + c
    m, c = z.shape
    block_m, block_c = _blocks(m, c)
    programs, rows = _split(m, block_m, z.device)
    f32 = dict(device=z.device, dtype=torch.float32)
    pmean = torch.empty(programs, c, **f32)
    pm2 = torch.empty(programs, c, **f32)
    _stats_partial_kernel[(programs,)](z, pmean, pm2, m, c, rows, BLOCK_M=block_m,
                                       BLOCK_C=block_c, num_warps=4)
    out = torch.empty(4, c, **f32)
    update = running_mean is not None
    fin_c = min(block_c, 128)
    block_p = max(16, min(triton.next_power_of_2(programs), 4096 // fin_c))
    _stats_finalize_kernel[(triton.cdiv(c, fin_c),)](
        pmean, pm2, programs, m, c, rows, weight, bias,
        running_mean if update else out, running_var if update else out,
        out[0], out[1], out[2], out[3], eps, factor,
        UPDATE=update, BLOCK_P=block_p, BLOCK_C=fin_c, num_warps=4,
    )
    return out[0], out[1], out[2], out[3]


def bn_apply(
    z: Tensor, scale: Tensor, shift: Tensor, residual: Optional[Tensor], relu: bool,
    out_dtype: torch.dtype,
) -> Tensor:
    """``act(z * scale + shift (+ residual))`` on [M, C] rows -> new [M, C] of ``out_dtype``."""
    z = z.contiguous()
    residual = None if residual is None else residual.contiguous()
    m, c = z.shape
    y = torch.empty((m, c), device=z.device, dtype=out_dtype)
    block_m, block_c = _blocks(m, c)
    _apply_kernel[(triton.cdiv(m, block_m),)](
        z, z if residual is None else residual, y, scale, shift, scale, scale, scale, scale,
        0.0, m, c, FROM_RUNNING=False, HAS_RES=residual is not None, RELU=relu,
        BLOCK_M=block_m, BLOCK_C=block_c, num_warps=4,
    )
    return y


def bn_eval_apply(
    z: Tensor, weight: Tensor, bias: Tensor, running_mean: Tensor, running_var: Tensor,
    eps: float, residual: Optional[Tensor], relu: bool, out_dtype: torch.dtype,
) -> Tensor:
    """Eval-mode BatchNorm (+ residual) (+ ReLU) of [M, C] rows in one pass."""
    z = z.contiguous()
    residual = None if residual is None else residual.contiguous()
    m, c = z.shape
    y = torch.empty((m, c), device=z.device, dtype=out_dtype)
    block_m, block_c = _blocks(m, c)
    _apply_kernel[(triton.cdiv(m, block_m),)](
        z, z if residual is None else residual, y, weight, weight, weight, bias, running_mean,
        running_var, eps, m, c, FROM_RUNNING=True, HAS_RES=residual is not None, RELU=relu,
        BLOCK_M=block_m, BLOCK_C=block_c, num_warps=4,
    )
    return y


def bn_backward(
    dy: Tensor, y: Optional[Tensor], z: Tensor, mean: Tensor, invstd: Tensor, weight: Tensor,
    relu: bool, residual_dtype: Optional[torch.dtype],
) -> Tuple[Tensor, Tensor, Tensor, Optional[Tensor]]:
    """Backward of ``y = act(bn(z) (+ r))`` with batch statistics, all [M, C] rows.

    ``y`` (the forward output) gives the ReLU mask and is only read when ``relu``. Returns
    ``(dz [M, C] in z's dtype, d weight [C] f32, d bias [C] f32, d residual [M, C] or None)``.
    """
    dy, z = dy.contiguous(), z.contiguous()
    y = None if y is None else y.contiguous()
    m, c = z.shape
    block_m, block_c = _blocks(m, c)
    programs, rows = _split(m, block_m, z.device)
    f32 = dict(device=z.device, dtype=torch.float32)
    sg = torch.empty(programs, c, **f32)
    sgx = torch.empty(programs, c, **f32)
    y_arg = y if relu else z
    _bwd_partial_kernel[(programs,)](dy, y_arg, z, mean, sg, sgx, m, c, rows, RELU=relu,
                                     BLOCK_M=block_m, BLOCK_C=block_c, num_warps=4)
    dw = torch.empty(c, **f32)
    db = torch.empty(c, **f32)
    coef = torch.empty(3, c, **f32)
    fin_c = min(block_c, 128)
    block_p = max(16, min(triton.next_power_of_2(programs), 4096 // fin_c))
    _bwd_finalize_kernel[(triton.cdiv(c, fin_c),)](sg, sgx, programs, m, c, weight, invstd, dw,
                                                   db, coef, BLOCK_P=block_p, BLOCK_C=fin_c,
                                                   num_warps=4)
    dz = torch.empty((m, c), device=z.device, dtype=z.dtype)
    dr = None if residual_dtype is None else torch.empty((m, c), device=z.device,
                                                          dtype=residual_dtype)
    _bwd_elemt_kernel[(triton.cdiv(m, block_m),)](
        dy, y_arg, z, mean, coef, dz, dz if dr is None else dr, m, c, RELU=relu,
        HAS_RES=dr is not None, BLOCK_M=block_m, BLOCK_C=block_c, num_warps=4,
    )
    return dz, dw, db, dr
