"""NumPy emulation of the thread index logic of the concat_volume CUDA kernels
(csrc/cuda/concat_volume_kernel.cu), for checking changes to that logic on a machine
without a GPU.  Use it when changing the kernels' thread mapping, vector paths or bounds:
change the emulation the same way, then run it (it mirrors the kernels by hand, so it
tests only what is kept in step with them).

Each emulated thread does what the kernel's thread does, in the same order: the same
vector starts, the same choice between the aligned, funnel-shifted and term-by-term paths,
the same loop bounds.  The alignment and in-row claims of the kernel's comments are
asserted, and both paths are compared exactly (integer-valued inputs) with the formula.
The word arithmetic of shift_words, the funnel shift of both kernels (two whole 16-byte
loads, then 32-bit word selects and byte permutes), is checked byte for byte against the
element shift.  The kernels themselves are tested on a GPU by tests/test_concat_volume.py.
Run: python tools/emulate_concat_volume.py
"""
import itertools

import numpy as np

THREADS, PLANES = 256, 8  # kFwdThreads (kBwdThreads too), kFwdPlanes


def byte_perm(x, y, selector):
    """CUDA's __byte_perm for selectors without sign replication: result byte i is byte
    (selector >> 4i) & 7 of the 8 bytes y:x."""
    both = (int(y) << 32) | int(x)
    return sum(((both >> (8 * ((selector >> (4 * i)) & 7))) & 0xFF) << (8 * i) for i in range(4))


def shifted_words(a, b, s, esize):
    """The kernel's shift_words<S>: elements [s, s + N) of a ++ b (16-byte vectors of
    esize-byte elements, as bytes) from the eight 32-bit words of a and b."""
    w = np.frombuffer(a.tobytes() + b.tobytes(), dtype="<u4")
    words, half = s * esize // 4, s * esize % 4
    r = [w[i + words] if half == 0 else byte_perm(w[i + words], w[i + words + 1], 0x5432)
         for i in range(4)]
    return np.array(r, dtype="<u4").tobytes()


def check_shifted_words(rng):
    """shifted_words against the element shift, for every element size and shift (the
    kernel's static_assert admits any of them)."""
    for esize in (2, 4, 8):
        n = 16 // esize
        for s in range(1, n):
            a, b = (rng.integers(0, 256, 16, dtype=np.uint8) for _ in range(2))
            want = np.concatenate([a, b])[s * esize:(s + n) * esize].tobytes()
            assert shifted_words(a, b, s, esize) == want, (esize, s)


def zero_before(v, x, x0):
    return np.array([v[j] if x + j >= x0 else 0.0 for j in range(len(v))])


def forward(l, r, D, N, aligned):
    """concat_forward_kernel: l, r [B, C, H, W] -> [B, 2C, D, H, W]."""
    B, C, H, W = l.shape
    HW = H * W
    out = np.full((B, 2 * C, D, H, W), np.nan)
    of, lf, rf = out.reshape(-1), l.reshape(-1), r.reshape(-1)
    vecs = -(-HW // N)
    chunks, dchunks = -(-vecs // THREADS), -(-D // PLANES)
    assert PLANES % N == 0
    for block in range(chunks * dchunks * 2 * C * B):
        q1, chunk = divmod(block, chunks)
        q2, dchunk = divmod(q1, dchunks)
        b, ch = divmod(q2, 2 * C)
        d0 = dchunk * PLANES
        is_left = ch < C
        sf = lf if is_left else rf
        src = (b * C + (ch if is_left else ch - C)) * HW
        planes = min(PLANES, D - d0)
        for t in range(THREADS):
            v = chunk * THREADS + t
            if v >= vecs:
                continue
            p = v * N
            o = ((b * 2 * C + ch) * D + d0) * HW + p
            if aligned:
                x = p % W
                assert x + N <= W and o % N == 0  # the vector lies in one row
                if is_left:
                    assert (src + p) % N == 0
                    s = sf[src + p:src + p + N]
                    for k in range(planes):
                        x0 = min(d0 + k, W)
                        of[o + k * HW:o + k * HW + N] = s if x >= x0 else zero_before(s, x, x0)
                else:
                    def vec(q):  # the aligned vector at plane offset q, unread before the plane
                        assert q % N == 0
                        return sf[src + q:src + q + N] if q >= 0 else np.zeros(N)
                    bw = vec(p - d0)
                    for i in range(PLANES // N):
                        if i * N >= planes:
                            break
                        g0 = d0 + i * N
                        aw = vec(p - g0 - N)
                        for k in range(N):
                            d = g0 + k
                            if d >= D:
                                continue
                            rv = bw if k == 0 else np.concatenate([aw, bw])[N - k:2 * N - k]
                            x0 = min(d, W)
                            # what an unread vector stands in for is masked
                            if p - g0 - N < 0 and k > 0:
                                assert all(x + j < x0 for j in range(k))
                            q = o + (i * N + k) * HW
                            of[q:q + N] = rv if x >= x0 else zero_before(rv, x, x0)
                        bw = aw
            else:
                xs = [(p + j) % W if p + j < HW else -1 for j in range(N)]
                s = [sf[src + p + j] if is_left and xs[j] >= 0 else 0.0 for j in range(N)]
                for k in range(planes):
                    d = d0 + k
                    x0 = min(d, W)
                    for j in range(N):
                        if xs[j] < 0:
                            continue
                        val = 0.0 if xs[j] < x0 else s[j] if is_left else sf[src + p + j - d]
                        of[o + k * HW + j] = val
    return out


def backward(g, N, aligned):
    """concat_backward_kernel: g [B, 2C, D, H, W] -> grad_left, grad_right [B, C, H, W].
    A thread sums one half's planes: half 0 (left) or 1 (right), the kernel's blockIdx.y;
    its vector v runs over the half's rows of ceil(W / N) vectors in row-major order."""
    B, C2, D, H, W = g.shape
    C, plane = C2 // 2, H * W
    gf = g.reshape(-1)
    out = [np.full((B, C, H, W), np.nan), np.full((B, C, H, W), np.nan)]
    row_vecs = -(-W // N)
    for half, v in itertools.product(range(2), range(B * C * H * row_vecs)):
        row, xv = divmod(v, row_vecs)
        x = xv * N
        q1, y = divmod(row, H)
        b, c = divmod(q1, C)
        gp = ((b * C2 + half * C + c) * D * H + y) * W
        s, d = [0.0] * N, 0
        if half == 0:
            n = min(D, x + N)
            if aligned:
                for d in range(min(D, x + 1)):
                    p = gp + d * plane + x
                    assert p % N == 0
                    for j in range(N):
                        s[j] += gf[p + j]
                d = min(D, x + 1)
            for d in range(d, n):
                for j in range(N):
                    if d <= x + j < W:
                        s[j] += gf[gp + d * plane + x + j]
        else:
            n = min(D, W - x)
            if aligned:
                while d + N <= min(D, W - x - N + 1):
                    for k in range(N):
                        p = gp + (d + k) * plane + x + d  # aligned; terms start k past it
                        row_start = gp + (d + k) * plane
                        assert p % N == 0 and p + (2 * N if k else N) - 1 - row_start < W
                        for j in range(N):
                            s[j] += gf[p + j + k]
                    d += N
            for d in range(d, n):
                for j in range(N):
                    if x + j + d < W:
                        s[j] += gf[gp + d * plane + x + j + d]
        for j in range(min(N, W - x)):
            out[half][b, c, y, x + j] = s[j]
    return tuple(out)


def forward_formula(l, r, D):
    B, C, H, W = l.shape
    out = np.zeros((B, 2 * C, D, H, W))
    for d in range(min(D, W)):
        out[:, :C, d, :, d:] = l[..., d:]
        out[:, C:, d, :, d:] = r[..., :W - d]
    return out


def backward_formula(g):
    B, C2, D, H, W = g.shape
    C = C2 // 2
    gl, gr = np.zeros((B, C, H, W)), np.zeros((B, C, H, W))
    for d in range(min(D, W)):
        gl[..., d:] += g[:, :C, d, :, d:]
        gr[..., :W - d] += g[:, C:, d, :, d:]
    return gl, gr


# (B, C, H, W, D, N): N = 16 / element size (4 fp32, 8 half types, 2 fp64).
SHAPES = [(1, 2, 3, 8, 5, 4), (2, 3, 5, 16, 13, 8), (1, 1, 2, 4, 9, 4), (1, 2, 40, 128, 6, 4),
          (1, 1, 9, 24, 30, 8), (2, 1, 3, 6, 7, 2), (1, 2, 3, 7, 5, 4), (1, 1, 1, 1, 3, 4),
          (1, 2, 5, 3, 4, 8), (1, 1, 2, 32, 30, 8), (1, 1, 2, 12, 12, 4), (1, 1, 3, 312, 50, 8),
          (2, 1, 3, 10, 21, 2), (1, 1, 40, 56, 17, 8)]

if __name__ == "__main__":
    rng = np.random.default_rng(0)
    check_shifted_words(rng)
    print("shifted words: ok")
    for B, C, H, W, D, N in SHAPES:
        l, r = (rng.integers(-8, 8, (B, C, H, W)).astype(float) for _ in range(2))
        g = rng.integers(-8, 8, (B, 2 * C, D, H, W)).astype(float)
        want_fwd, want_bwd = forward_formula(l, r, D), backward_formula(g)
        for aligned in ([True, False] if W % N == 0 else [False]):
            assert np.array_equal(forward(l, r, D, N, aligned), want_fwd), (B, C, H, W, D, N)
            got = backward(g, N, aligned)
            assert all(np.array_equal(a, b) for a, b in zip(got, want_bwd)), (B, C, H, W, D, N)
        print(f"B{B} C{C} H{H} W{W} D{D} N{N}: ok")
