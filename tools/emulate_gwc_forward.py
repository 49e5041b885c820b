"""NumPy emulation of the index logic of the gwc_volume CUDA forward
(csrc/cuda/gwc_volume_kernel.cu: gwc_forward_kernel and launch_forward), for checking
changes to that logic on a machine without a GPU.  Use it when changing the forward's tile
walk, copies or epilogue: change the emulation the same way, then run it (it mirrors the
kernel by hand, so it tests only what is kept in step with it).

The emulation walks the tiles as the persistent grid does (kXT consecutive pixels of one
(b, g) plane, kDB disparities, in stages of kCC channels), stages the left and right runs
with the kernel's copy loops and bounds (a copy of kE elements is either wholly inside the
plane or zero-filled, which is asserted), forms each thread's sums from the staged windows
with the kernel's indices, and writes the outputs with the kernel's epilogue: the columns
of the thread's pixels stepped with wrap-around, x < d set to 0, the bounds of the last
run of the plane, and the short path of warps whose threads are all interior.  Inputs are
integer-valued, so the result is compared exactly with the formula, and every output
element must be written once.  The kernel itself is tested on a GPU by tests/test_gwc_volume.py.
Run: python tools/emulate_gwc_forward.py
"""

import numpy as np

VEC, TX, DPT, TD, CC = 4, 32, 8, 6, 8  # kVec, kTX, kDPT, kTD, kCC
XT, DB = VEC * TX, TD * DPT  # kXT, kDB
RW = DB + XT  # kRW


def ceil_div(a, b):
    return -(-a // b)


def stage(src, start, length, lo, hi, e, first, end):
    """The copies of one staged run of length elements: src[start + i] for lo <= i < hi,
    else 0 (the kernel's invalid copies are zero-filled), in copies of e elements, each
    wholly inside the channel's plane src[first:end]."""
    out = np.zeros(length)
    for i in range(0, length, e):
        if lo <= i < hi:
            assert first <= start + i and start + i + e <= end, "a copy straddles the plane"
            out[i:i + e] = src[start + i:start + i + e]
    return out


def forward(left, right, D, G, out_channels=None, offset=0):
    """gwc_forward_kernel: left, right [B, C, H, W] -> out [B, out_channels, D, H, W]
    with groups in channels offset + g."""
    B, C, H, W = left.shape
    plane = H * W
    e = 4 if plane % 4 == 0 else 1  # launch_forward's choice for float32 (16-byte copies)
    cpg = C // G
    out_channels = out_channels or G
    ptiles, dtiles = ceil_div(plane, XT), ceil_div(D, DB)
    lf, rf = left.reshape(-1), right.reshape(-1)
    out = np.full(B * out_channels * D * plane, np.nan)
    writes = np.zeros(out.size, dtype=np.int64)
    tx = np.arange(TX)[None, :, None, None]
    td = np.arange(TD)[:, None, None, None]
    i_ = np.arange(DPT)[None, None, :, None]
    j_ = np.arange(VEC)[None, None, None, :]
    base = VEC * tx + DB - DPT * (td + 1)
    for t in range(B * G * ptiles * dtiles):
        pt, dt = divmod(t, dtiles)
        bg, ptile = divmod(pt, ptiles)
        b, g = divmod(bg, G)
        p0, d0 = ptile * XT, dt * DB
        pr0 = p0 - d0 - DB
        feat = (b * C + g * cpg) * plane
        lmax = min(plane - p0, XT)
        rmin = 0 if pr0 >= 0 else min(-pr0, RW)
        rmax = min(plane - pr0, RW)
        total = np.zeros((TD, TX, DPT, VEC))
        for c0 in range(0, cpg, CC):
            cn = min(cpg - c0, CC)
            for c in range(cn):
                src = feat + (c0 + c) * plane
                ls = stage(lf, src + p0, XT, 0, lmax, e, src, src + plane)
                rs = stage(rf, src + pr0, RW, rmin, rmax, e, src, src + plane)
                assert ((src + p0) % e == 0) and ((src + pr0) % e == 0)
                lv = ls[VEC * tx + j_]
                wv = rs[base + DPT + j_ - i_]
                total += lv * wv
        # The epilogue.  A warp is one td; it takes the short path (every store a whole
        # vector, no per-element test) when all its threads are interior.
        for td_ in range(TD):
            threads = []
            for tx_ in range(TX):
                p, d_first = p0 + VEC * tx_, d0 + DPT * td_
                x = [p % W]
                for _ in range(1, VEC):
                    x.append(0 if x[-1] + 1 == W else x[-1] + 1)
                o = ((b * out_channels + offset + g) * D + d_first) * plane + p
                vec = p + VEC <= plane and o % VEC == 0 and plane % VEC == 0
                interior = (vec and d_first + DPT <= D and x[0] + VEC <= W
                            and x[0] >= d_first + DPT - 1)
                threads.append((tx_, p, d_first, x, o, interior))
            if all(t_[5] for t_ in threads):
                short_paths[0] += 1
                for tx_, p, d_first, x, o, _ in threads:
                    for i in range(DPT):
                        for j in range(VEC):
                            out[o + i * plane + j] = total[td_, tx_, i, j] / cpg
                            writes[o + i * plane + j] += 1
                continue
            for tx_, p, d_first, x, o, _ in threads:
                if not (p < plane and d_first < D):
                    continue
                for i in range(min(D - d_first, DPT)):
                    for j in range(VEC):
                        if p + j < plane:
                            assert x[j] == (p + j) % W, "a pixel's column"
                            v = total[td_, tx_, i, j] / cpg if x[j] >= d_first + i else 0.0
                            out[o + i * plane + j] = v
                            writes[o + i * plane + j] += 1
    return out.reshape(B, out_channels, D, H, W), writes.reshape(B, out_channels, D, H, W)


short_paths = [0]  # warps that took the epilogue's short path, over all shapes


def reference(left, right, D, G):
    B, C, H, W = left.shape
    lg = left.reshape(B, G, C // G, H, W)
    rg = right.reshape(B, G, C // G, H, W)
    out = np.zeros((B, G, D, H, W))
    for d in range(D):
        if d < W:
            out[:, :, d, :, d:] = (lg[..., d:] * rg[..., :W - d]).mean(axis=2)
    return out


def main():
    rng = np.random.default_rng(0)
    # (B, C, H, W, D, G): runs across rows, W < kVec, planes not a multiple of 4 or of
    # kXT, D past W and past kDB, several channel chunks.
    shapes = [(1, 8, 4, 64, 48, 1), (2, 6, 3, 5, 7, 2), (1, 4, 9, 1, 3, 4), (1, 4, 5, 2, 4, 2),
              (1, 3, 7, 3, 5, 1), (1, 16, 3, 240, 50, 2), (1, 17, 2, 130, 100, 1),
              (2, 24, 5, 33, 49, 2), (1, 8, 130, 3, 2, 1), (1, 12, 4, 96, 20, 3)]
    for shape in shapes:
        B, C, H, W, D, G = shape
        left = rng.integers(-3, 4, (B, C, H, W)).astype(np.float64)
        right = rng.integers(-3, 4, (B, C, H, W)).astype(np.float64)
        out, writes = forward(left, right, D, G)
        assert (writes == 1).all(), f"{shape}: elements written {writes.min()}..{writes.max()} times"
        np.testing.assert_array_equal(out, reference(left, right, D, G), err_msg=str(shape))
        # A channel slice of a larger volume (cost_volume's layout).
        out2, writes2 = forward(left, right, D, G, out_channels=G + 3, offset=2)
        assert (writes2[:, 2:2 + G] == 1).all() and (writes2[:, :2] == 0).all()
        np.testing.assert_array_equal(out2[:, 2:2 + G], out, err_msg=str(shape))
        print(f"ok {shape}")
    assert short_paths[0] > 0, "no warp took the short path"
    print(f"{short_paths[0]} warps took the short path")


if __name__ == "__main__":
    main()
