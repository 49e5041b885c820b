"""NumPy emulation of the thread index logic of the concat_volume CUDA kernels
(csrc/cuda/concat_volume_kernel.cu), for checking changes to that logic on a machine
without a GPU.

Each emulated thread does what the kernel's thread does, in the same order: the same
vector starts, the same choice between the aligned, funnel-shifted and term-by-term paths,
the same loop bounds.  The alignment and in-row claims of the kernel's comments are
asserted, and both paths are compared exactly (integer-valued inputs) with the formula.
The word arithmetic of shifted_whole, the backward's funnel shift for 2-byte types (two
whole 16-byte loads, then 32-bit word selects and byte permutes), is checked byte for byte
against the element shift.  The kernels themselves are
tested on a GPU by tests/test_ops.py.
Run: python concat_emulation.py
"""
import itertools

import numpy as np

THREADS, UNROLL = 256, 4  # kFwdThreads, kFwdUnroll


def byte_perm(x, y, selector):
    """CUDA's __byte_perm for selectors without sign replication: result byte i is byte
    (selector >> 4i) & 7 of the 8 bytes y:x."""
    both = (int(y) << 32) | int(x)
    return sum(((both >> (8 * ((selector >> (4 * i)) & 7))) & 0xFF) << (8 * i) for i in range(4))


def shifted_words(a, b, s, esize):
    """The kernel's shifted_whole<S>: elements [s, s + N) of a ++ b (16-byte vectors of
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


def forward(l, r, D, N, aligned):
    """concat_forward_kernel: l, r [B, C, H, W] -> [B, 2C, D, H, W]."""
    B, C, H, W = l.shape
    HW = H * W
    out = np.full((B, 2 * C, D, H, W), np.nan)
    of, lf, rf = out.reshape(-1), l.reshape(-1), r.reshape(-1)
    chunks = -(-HW // (N * UNROLL * THREADS))
    for plane in range(B * 2 * C * D):
        q1, d = divmod(plane, D)
        b, ch = divmod(q1, 2 * C)
        is_left = ch < C
        shift, x0 = (0 if is_left else d), min(d, W)
        sf = lf if is_left else rf
        src = (b * C + (ch if is_left else ch - C)) * HW
        o = ((b * 2 * C + ch) * D + d) * HW
        for chunk, t in itertools.product(range(chunks), range(THREADS)):
            first = (chunk * UNROLL * THREADS + t) * N
            ps = [first + u * THREADS * N for u in range(UNROLL)]
            if aligned:
                sh = (N - shift % N) % N
                vals = []
                for p in ps:
                    if p >= HW:
                        break
                    x, q = p % W, src + p - shift
                    if x >= x0 and sh == 0:
                        assert q % N == 0
                        v = sf[q:q + N]
                    elif x >= x0:
                        a = q - sh
                        assert a % N == 0 and (a - src) // W == (q - src) // W
                        assert (a + 2 * N - 1 - src) // W == (q - src) // W
                        v = sf[a:a + 2 * N][sh:sh + N]
                    else:
                        v = np.array([sf[q + j] if x + j >= x0 else 0.0 for j in range(N)])
                    vals.append((p, v))
                for p, v in vals:
                    assert (o + p) % N == 0
                    of[o + p:o + p + N] = v
            else:
                for p, j in itertools.product(ps, range(N)):
                    if p + j < HW:
                        of[o + p + j] = sf[src + p + j - shift] if (p + j) % W >= x0 else 0.0
    return out


def backward(g, N, aligned):
    """concat_backward_kernel: g [B, 2C, D, H, W] -> grad_left, grad_right [B, C, H, W].
    A thread sums one half's planes: half 0 (left) or 1 (right), the kernel's blockIdx.z."""
    B, C2, D, H, W = g.shape
    C, plane = C2 // 2, H * W
    gf = g.reshape(-1)
    out = [np.full((B, C, H, W), np.nan), np.full((B, C, H, W), np.nan)]
    for half, row in itertools.product(range(2), range(B * C * H)):
        q1, y = divmod(row, H)
        b, c = divmod(q1, C)
        gp = ((b * C2 + half * C + c) * D * H + y) * W
        for x in range(0, W, N):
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
          (1, 2, 5, 3, 4, 8), (1, 1, 2, 32, 30, 8), (1, 1, 2, 12, 12, 4)]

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
