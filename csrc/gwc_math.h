// Per-element math shared by the CPU and CUDA kernels.  No ATen here: only plain C++
// that both g++ and nvcc compile, so the CPU tests exercise exactly the formulas that the
// GPU runs.
#pragma once

#include <cmath>
#include <cstdint>

#include "macros.h"

namespace gwc_ops {
namespace math {

// Accumulation type: float for float/half/bfloat16 (flash-attention's rule), double for double.
template <typename T>
struct Acc {
  using type = float;
};
template <>
struct Acc<double> {
  using type = double;
};
template <typename T>
using acc_t = typename Acc<T>::type;

GWC_HD float exp_(float x) { return ::expf(x); }
GWC_HD double exp_(double x) { return ::exp(x); }
// 2^x.  In float on the GPU: the special-function unit's ex2 alone (2 ulp; results below
// 2^-126 flush to 0, which only softmax weights 1e-38 times the maximum's could be), where
// exp2f adds a range fix-up of three instructions.
GWC_HD float exp2_(float x) {
#if defined(__CUDA_ARCH__)
  float y;
  asm("ex2.approx.ftz.f32 %0, %1;" : "=f"(y) : "f"(x));
  return y;
#else
  return ::exp2f(x);
#endif
}
GWC_HD double exp2_(double x) { return ::exp2(x); }
constexpr double kLog2e = 1.4426950408889634;  // exp(x) = exp2(x * log2(e))
// The larger of a and b, or the other where one is NaN.
GWC_HD float fmax_(float a, float b) { return ::fmaxf(a, b); }
GWC_HD double fmax_(double a, double b) { return ::fmax(a, b); }
GWC_HD float log_(float x) { return ::logf(x); }
GWC_HD double log_(double x) { return ::log(x); }
// a * b + c rounded once.  ATen's interpolation kernels are compiled with FMA contraction,
// so matching their results bit for bit (which softmaxes of large costs are sensitive to)
// takes the same fused operations.
GWC_HD float fma_(float a, float b, float c) { return ::fmaf(a, b, c); }
GWC_HD double fma_(double a, double b, double c) { return ::fma(a, b, c); }

// First x of a disparity plane whose right-image partner x - d exists; planes with d >= W
// are empty (first valid x == W).
GWC_HD int64_t first_valid_x(int64_t d, int64_t width) { return d < width ? d : width; }

// Online soft-argmin over the disparity axis: a running maximum `m`, the sum of
// exp(c_k - m) and the sum of k * exp(c_k - m).  One exponential per element: when a new
// maximum arrives the old sums are rescaled instead of exponentiating the new element.
// With kEntropy it also keeps q = sum (c_k - m) * exp(c_k - m), which gives the entropy of
// the softmax in the same pass: -sum p log p = log(s) - q / s.
// Costs per push_chunk in the soft_argmin kernels (CPU and CUDA alike, so that their
// results round alike): 8 planes in flight per GPU thread.
constexpr int kSoftArgminChunk = 8;

template <typename T, bool kEntropy = false>
struct SoftArgminState {
  T m;
  T s;
  T e;
  T q;

  GWC_HD void init() {
    m = -INFINITY;
    s = T(0);
    e = T(0);
    q = T(0);
  }

  // Branch-free (selects only), so that the lanes of a GPU warp, and the pixels of a CPU
  // row, never split between a rescaling path and an accumulating one.  t = exp(-|v - m|)
  // is the weight of the smaller of v and m relative to the larger.
  GWC_HD void push(T v, T k) {
    const T diff = v - m;
    const bool up = v > m;  // a new maximum: rescale the sums by t, v's own weight is 1
    // exp(-inf - m) is 0, but -inf - (-inf) is NaN: keep -inf costs out of the sums even
    // while every cost so far is -inf.  NaN costs still propagate (v > m is false for them).
    const bool impossible = v == T(-INFINITY);
    const T neg_abs = up ? -diff : diff;
    const T t = impossible ? T(0) : exp_(neg_abs);  // 0 for the first element (m = -inf)
    if (kEntropy)  // re-centred on v when up; 0 * (-inf) terms are selected away
      q = up ? (s == T(0) ? T(0) : (q + neg_abs * s) * t) : (impossible ? q : q + neg_abs * t);
    s = up ? s * t + T(1) : s + t;
    e = up ? e * t + k : e + k * t;
    m = up ? v : m;
  }

  // Merges kN consecutive costs v[0..kN), at disparities k0, k0 + 1, ..., into the state
  // (-inf pads a short last chunk).  The chunk's maximum comes first, so each element costs
  // one exponential against it and two additions, and the old sums one rescaling per chunk:
  // a third of the GPU instructions per element of push (whose forward took the same time
  // in bf16 as in fp32: instructions, not bytes, bound it), with the chunk's exponentials
  // independent of each other.  exp2 of the difference scaled by log2(e): on the GPU one
  // special-function instruction rather than expf's sequence of eight.
  // The same sums as kN pushes up to rounding; a +inf cost gives NaN, as torch.softmax does.
  template <int kN>
  GWC_HD void push_chunk(const T (&v)[kN], T k0) {
    static_assert(!kEntropy, "push_chunk keeps no entropy term");
    T mn = m;  // NaN costs are never the maximum; they reach the sums through exp2
    GWC_UNROLL
    for (int j = 0; j < kN; ++j) mn = fmax_(v[j], mn);
    const T ref = mn == T(-INFINITY) ? T(0) : mn;  // every cost so far -inf: sums stay 0
    T sc = T(0), ec = T(0);  // the chunk's sums, disparities counted from k0
    GWC_UNROLL
    for (int j = 0; j < kN; ++j) {
      const T t = exp2_((v[j] - ref) * T(kLog2e));
      sc += t;
      ec += T(j) * t;
    }
    const T r = exp2_((m - ref) * T(kLog2e));
    s = s * r + sc;
    e = e * r + (k0 * sc + ec);
    m = mn;
  }

  // sum_k k * softmax(c)_k
  GWC_HD T disparity() const { return e / s; }
  // log sum_k exp(c_k), saved for the backward pass so it needs one read of the cost.
  GWC_HD T logsumexp() const { return m + log_(s); }
  // -sum_k p_k log p_k (kEntropy only): 0 for a one-hot softmax, log(D) for a uniform one.
  GWC_HD T entropy() const { return log_(s) - q / s; }
};

// d/dc_k of sum_j j * softmax(c)_j, times the output gradient g:
// g * p_k * (k - disparity), with p_k = exp(c_k - lse).
template <typename T>
GWC_HD T soft_argmin_grad(T g, T c, T lse, T disp, T k) {
  return g * exp_(c - lse) * (k - disp);
}

// ---------------------------------------------------------------------------------------
// Linear interpolation as F.interpolate(mode="linear"/"bilinear"/"trilinear",
// align_corners=False) with an explicit output size computes it, axis by axis.

// One output coordinate's two source taps: out = l0 * in[i0] + l1 * in[i1].
template <typename T>
struct LinearTap {
  int64_t i0;
  int64_t i1;
  T l0;
  T l1;
};

// ATen's area_pixel_compute_scale for align_corners=False and no scale factor: the ratio of
// the sizes, rounded to T as ATen rounds it, so that the taps below are ATen's.
template <typename T>
GWC_HD T interp_scale(int64_t in_size, int64_t out_size) {
  return static_cast<T>(in_size) / static_cast<T>(out_size);
}

// ATen's area_pixel_compute_source_index (negative sources clamp to 0) and the index and
// weight guards of its linear kernels, in the same floating-point operations (ATen's
// scale * (o + 0.5) - 0.5 is contracted to one FMA).
template <typename T>
GWC_HD LinearTap<T> linear_tap(T scale, int64_t out_index, int64_t in_size) {
  T src = fma_(scale, static_cast<T>(out_index) + T(0.5), T(-0.5));
  if (src < T(0)) src = T(0);
  int64_t i0 = static_cast<int64_t>(src);  // src >= 0: truncation is floor
  if (i0 > in_size - 1) i0 = in_size - 1;
  T l1 = src - static_cast<T>(i0);
  if (l1 > T(1)) l1 = T(1);
  LinearTap<T> t;
  t.i0 = i0;
  t.i1 = i0 < in_size - 1 ? i0 + 1 : i0;
  t.l0 = T(1) - l1;
  t.l1 = l1;
  return t;
}

// ATen's a * l0 + b * l1, as its kernels compute it: fma(a, l0, b * l1).
template <typename T>
GWC_HD T lerp(const LinearTap<T>& t, T a, T b) {
  return fma_(t.l0, a, t.l1 * b);
}

// Bilinear value from the four source values v[y][x] (rows ty.i0, ty.i1; columns tx.i0,
// tx.i1), in ATen's order: the outer axis combines the inner axis's results.
template <typename T>
GWC_HD T bilerp(const LinearTap<T>& ty, const LinearTap<T>& tx, T v00, T v01, T v10, T v11) {
  return lerp(ty, lerp(tx, v00, v01), lerp(tx, v10, v11));
}

// The smallest output index o in [0, out_size] whose tap has i0 >= in_index (out_size if
// none).  i0 does not decrease with o, so the outputs whose first tap is in_index are
// [first_output(in_index), first_output(in_index + 1)).  The closed-form estimate is then
// corrected with linear_tap itself, so the ranges agree with the taps exactly.
template <typename T>
GWC_HD int64_t first_output(T scale, int64_t in_index, int64_t in_size, int64_t out_size) {
  if (in_index <= 0) return 0;
  if (in_index >= in_size) return out_size;
  const T guess = (static_cast<T>(in_index) + T(0.5)) / scale - T(0.5);
  int64_t o = guess <= T(0) ? 0 : static_cast<int64_t>(guess);
  if (o > out_size) o = out_size;
  while (o > 0 && linear_tap(scale, o - 1, in_size).i0 >= in_index) --o;
  while (o < out_size && linear_tap(scale, o, in_size).i0 < in_index) ++o;
  return o;
}

// ---------------------------------------------------------------------------------------
// upsample_soft_argmin: soft-argmin of a cost [B, Dl, Hl, Wl] trilinearly upsampled to
// [B, D, H, W], without storing the upsampled volume.

template <typename T>
struct UpsampleGeometry {
  int64_t B, Dl, Hl, Wl;  // low-resolution cost
  int64_t D, H, W;        // upsampled
  T scale_d, scale_y, scale_x;
};

template <typename T>
GWC_HD UpsampleGeometry<T> upsample_geometry(int64_t B, int64_t Dl, int64_t Hl, int64_t Wl,
                                             int64_t D, int64_t H, int64_t W) {
  UpsampleGeometry<T> g;
  g.B = B, g.Dl = Dl, g.Hl = Hl, g.Wl = Wl, g.D = D, g.H = H, g.W = W;
  g.scale_d = interp_scale<T>(Dl, D);
  g.scale_y = interp_scale<T>(Hl, H);
  g.scale_x = interp_scale<T>(Wl, W);
  return g;
}

// The four cost offsets (within one disparity plane) of a bilinear tap pair.
struct Corners {
  int64_t o00, o01, o10, o11;
};

GWC_HD Corners corners(int64_t y0, int64_t y1, int64_t x0, int64_t x1, int64_t width) {
  return Corners{y0 * width + x0, y0 * width + x1, y1 * width + x0, y1 * width + x1};
}

// The online soft-argmin of output pixel (b, y, x).  The pixel's spatial taps are fixed, so
// each low-resolution plane is interpolated once (Dl bilinear values, two held at a time)
// and the D upsampled costs are interpolated from them along disparity: ATen's trilinear
// value t0 * bilinear(i0) + t1 * bilinear(i1), in ATen's order.
template <bool kEntropy, typename T, typename scalar_t>
GWC_HD SoftArgminState<T, kEntropy> upsample_soft_argmin_pixel(
    const scalar_t* __restrict__ cost, const UpsampleGeometry<T>& g, int64_t b, int64_t y,
    int64_t x) {
  const LinearTap<T> ty = linear_tap(g.scale_y, y, g.Hl);
  const LinearTap<T> tx = linear_tap(g.scale_x, x, g.Wl);
  const Corners c = corners(ty.i0, ty.i1, tx.i0, tx.i1, g.Wl);
  const int64_t plane = g.Hl * g.Wl;
  const scalar_t* cb = cost + b * g.Dl * plane;
  SoftArgminState<T, kEntropy> s;
  s.init();
  int64_t lo_plane = -1, hi_plane = -1;
  T lo = T(0), hi = T(0);
  for (int64_t k = 0; k < g.D; ++k) {
    const LinearTap<T> tk = linear_tap(g.scale_d, k, g.Dl);
    if (tk.i0 != lo_plane) {
      if (tk.i0 == hi_plane) {
        lo = hi;
      } else {
        const scalar_t* q = cb + tk.i0 * plane;
        lo = bilerp(ty, tx, T(q[c.o00]), T(q[c.o01]), T(q[c.o10]), T(q[c.o11]));
      }
      const scalar_t* q = cb + tk.i1 * plane;
      hi = bilerp(ty, tx, T(q[c.o00]), T(q[c.o01]), T(q[c.o10]), T(q[c.o11]));
      lo_plane = tk.i0;
      hi_plane = tk.i1;
    }
    s.push(lerp(tk, lo, hi), T(k));
  }
  return s;
}

// Backward, pass 1, for one low-resolution cell (b, yc, xc): the output pixels whose first
// vertical tap is yc and first horizontal tap is xc.  All of them interpolate from the same
// four cost columns (rows yc, y1 and columns xc, x1, clamped at the border), so the cell
// reads 8 cost values per low-resolution plane, recomputes each upsampled cost u_k, and sums
// the gradient g * p_k * (k - disparity), p_k = exp(u_k - lse), times the interpolation
// weights into the four corners.  It writes parts[j][b, k', yc, xc] (j = 2 a + c: the
// share of the cost element at row yc + a, column xc + c), each part [B, Dl, Hl, Wl];
// clamped corners are folded into the cell's own.  One writer per element, fixed order.
// grad: [B, H, W]; stats: [2, B, H, W] (log-sum-exp, disparity).
template <typename T, typename scalar_t>
GWC_HD void upsample_soft_argmin_cell_grad(const scalar_t* __restrict__ grad,
                                           const scalar_t* __restrict__ cost,
                                           const T* __restrict__ stats,
                                           const UpsampleGeometry<T>& g, int64_t b, int64_t yc,
                                           int64_t xc, T* __restrict__ parts) {
  const int64_t pixels = g.B * g.H * g.W;
  const int64_t plane = g.Hl * g.Wl;
  const int64_t total = g.B * g.Dl * plane;  // elements of one part
  const int64_t y1 = yc + 1 < g.Hl ? yc + 1 : yc;
  const int64_t x1 = xc + 1 < g.Wl ? xc + 1 : xc;
  const Corners c = corners(yc, y1, xc, x1, g.Wl);
  const int64_t ya = first_output(g.scale_y, yc, g.Hl, g.H);
  const int64_t yb = first_output(g.scale_y, yc + 1, g.Hl, g.H);
  const int64_t xa = first_output(g.scale_x, xc, g.Wl, g.W);
  const int64_t xb = first_output(g.scale_x, xc + 1, g.Wl, g.W);
  const scalar_t* cb = cost + b * g.Dl * plane;
  // cur: gradient of plane kc at the four corners; nxt: of plane kc + 1, so far.
  T cur[4] = {T(0), T(0), T(0), T(0)};
  T nxt[4] = {T(0), T(0), T(0), T(0)};
  int64_t ka = 0;  // the disparities [ka, kb) have kc as their first tap
  for (int64_t kc = 0; kc < g.Dl; ++kc) {
    const int64_t kn = kc + 1 < g.Dl ? kc + 1 : kc;
    const int64_t kb = first_output(g.scale_d, kc + 1, g.Dl, g.D);
    if (ka < kb) {
      const scalar_t* q0 = cb + kc * plane;
      const scalar_t* q1 = cb + kn * plane;
      const T a00 = T(q0[c.o00]), a01 = T(q0[c.o01]), a10 = T(q0[c.o10]), a11 = T(q0[c.o11]);
      const T b00 = T(q1[c.o00]), b01 = T(q1[c.o01]), b10 = T(q1[c.o10]), b11 = T(q1[c.o11]);
      // Per pixel: its taps, statistics and the two planes' bilinear values once, then the
      // plane's few disparities.
      for (int64_t y = ya; y < yb; ++y) {
        const LinearTap<T> ty = linear_tap(g.scale_y, y, g.Hl);
        const int64_t row = (b * g.H + y) * g.W;
        for (int64_t x = xa; x < xb; ++x) {
          const LinearTap<T> tx = linear_tap(g.scale_x, x, g.Wl);
          const int64_t p = row + x;
          const T go = T(grad[p]), lse = stats[p], disp = stats[pixels + p];
          const T lo = bilerp(ty, tx, a00, a01, a10, a11);
          const T hi = bilerp(ty, tx, b00, b01, b10, b11);
          T s0 = T(0), s1 = T(0);  // gradient of the pixel's lo and hi values
          for (int64_t k = ka; k < kb; ++k) {
            const LinearTap<T> tk = linear_tap(g.scale_d, k, g.Dl);
            const T gu = soft_argmin_grad(go, lerp(tk, lo, hi), lse, disp, T(k));
            s0 += tk.l0 * gu;
            s1 += tk.l1 * gu;
          }
          const T w[4] = {ty.l0 * tx.l0, ty.l0 * tx.l1, ty.l1 * tx.l0, ty.l1 * tx.l1};
          for (int j = 0; j < 4; ++j) {
            cur[j] += w[j] * s0;
            nxt[j] += w[j] * s1;
          }
        }
      }
    }
    ka = kb;
    T out[4];
    for (int j = 0; j < 4; ++j) {
      out[j] = kn == kc ? cur[j] + nxt[j] : cur[j];  // the last plane's l1 tap is itself
      cur[j] = kn == kc ? T(0) : nxt[j];
      nxt[j] = T(0);
    }
    if (y1 == yc) {  // last row: the next row is the row itself
      out[0] += out[2];
      out[1] += out[3];
      out[2] = out[3] = T(0);
    }
    if (x1 == xc) {  // last column
      out[0] += out[1];
      out[2] += out[3];
      out[1] = out[3] = T(0);
    }
    const int64_t i = (b * g.Dl + kc) * plane + yc * g.Wl + xc;
    for (int j = 0; j < 4; ++j) parts[j * total + i] = out[j];
  }
}

// Backward, pass 2: the gradient of cost element i = (b, k', y', x'), the sum of the shares
// that the cells at (y', x'), (y', x' - 1), (y' - 1, x') and (y' - 1, x' - 1) computed for it.
template <typename T>
GWC_HD T upsample_soft_argmin_gather(const T* __restrict__ parts, const UpsampleGeometry<T>& g,
                                     int64_t i) {
  const int64_t total = g.B * g.Dl * g.Hl * g.Wl;
  const bool left = i % g.Wl > 0;
  const bool up = (i / g.Wl) % g.Hl > 0;
  T s = parts[i];
  if (left) s += parts[total + i - 1];
  if (up) s += parts[2 * total + i - g.Wl];
  if (left && up) s += parts[3 * total + i - g.Wl - 1];
  return s;
}

}  // namespace math
}  // namespace gwc_ops
