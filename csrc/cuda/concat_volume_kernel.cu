// CUDA kernels of concat_volume.  The forward is a copy, one block per chunk of an output
// plane (b, channel, d): each thread moves 16-byte vectors and loads all of its values
// before it stores any.  The backward gives each thread 16 bytes of consecutive elements
// of one row of one input gradient (left or right), each summing its D planes in order:
// deterministic, no atomics, every gradient element read once.  The volume may be a
// channel slice of a larger [B, Ctot, D, H, W] buffer (cost_volume).
#include <ATen/Dispatch.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>
#include <utility>

#include "../gwc_math.h"
#include "../volume_kernels.h"
#include "cuda_utils.cuh"

namespace gwc_ops {
namespace {

using math::acc_t;

// The backward's blocks: kLanes threads along x by kRowsPerBlock rows.
constexpr int kLanes = 32;
constexpr int kRowsPerBlock = 8;

// Forward: a block copies one chunk of one output plane (b, ch, d) of H * W elements.  The
// plane is the source plane (left or right feature map, channel ch mod C) shifted right by
// s = 0 (left) or d (right), with zeros at x < d in both halves, so a plane is one flat
// copy and consecutive rows need no index decoding of their own.  Each thread loads
// kFwdUnroll vectors of kN = 16 / sizeof(scalar_t) elements (16 bytes) before it stores
// any, which keeps four loads in flight per thread however short the rows are (with one
// warp per row, the W = 128 rows of the train shape left one: 51% of the floor on an H200).
constexpr int kFwdThreads = 256;
constexpr int kFwdUnroll = 4;

template <typename T>
constexpr int kN = 16 / sizeof(T) < 2 ? 2 : 16 / sizeof(T);

template <typename T>
struct alignas(kN<T> * sizeof(T)) VecN {
  T v[kN<T>];
};

// Elements [S, S + kN) of the concatenation a ++ b, for a compile-time S in [0, kN): with
// the shift known, no element is indexed at run time (which would put a, b and the result
// in local memory).
template <int S, typename T>
__device__ __forceinline__ VecN<T> shifted(const VecN<T>& a, const VecN<T>& b) {
  VecN<T> r;
#pragma unroll
  for (int j = 0; j < kN<T>; ++j) r.v[j] = j + S < kN<T> ? a.v[j + S] : b.v[j + S - kN<T>];
  return r;
}

// r = shifted<s>(a, b) for a runtime s in [1, kN): one compile-time case per shift.
template <typename T, int S = 1>
__device__ __forceinline__ void funnel(int s, const VecN<T>& a, const VecN<T>& b, VecN<T>& r) {
  if (s == S) {
    r = shifted<S>(a, b);
  } else if constexpr (S + 1 < kN<T>) {
    funnel<T, S + 1>(s, a, b, r);
  }
}

// kAligned: W % kN == 0 and every base pointer 16-byte aligned, so that each vector lies in
// one row and every output vector (and every source vector of an unshifted plane) can be
// moved with one aligned access.  Otherwise each element is placed on its own.
template <typename scalar_t, bool kAligned>
__global__ void __launch_bounds__(kFwdThreads)
    concat_forward_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                          scalar_t* __restrict__ out, int64_t C, uint32_t plane_elems,
                          int64_t out_channels, int64_t offset, cuda::IntDivider div_W,
                          cuda::IntDivider div_D, cuda::IntDivider div_2C) {
  constexpr int N = kN<scalar_t>;
  using Vec = VecN<scalar_t>;
  // plane = (b * 2C + ch) * D + d; blockIdx.y is the chunk of the plane.
  const uint32_t plane = blockIdx.x;
  const uint32_t q1 = div_D.div(plane), q2 = div_2C.div(q1);
  const int64_t D = div_D.divisor, W = div_W.divisor;
  const int64_t d = plane - q1 * div_D.divisor;
  const int64_t ch = q1 - q2 * div_2C.divisor;
  const int64_t b = q2;
  const bool is_left = ch < C;
  const int64_t shift = is_left ? 0 : d;  // right half: out[x] = right[x - d]
  const int64_t x0 = math::first_valid_x(d, W);
  const scalar_t* src =
      (is_left ? left : right) + (b * C + (is_left ? ch : ch - C)) * int64_t(plane_elems);
  scalar_t* o = out + ((b * out_channels + offset + ch) * D + d) * int64_t(plane_elems);
  const uint32_t first = (blockIdx.y * kFwdUnroll * kFwdThreads + threadIdx.x) * N;

  if constexpr (kAligned) {
    // The source vector q[0, N) begins sh elements into an aligned vector (the same sh for
    // the whole block).
    const int sh = static_cast<int>((N - shift % N) % N);
    Vec v[kFwdUnroll];
#pragma unroll
    for (int u = 0; u < kFwdUnroll; ++u) {
      const uint32_t p = first + u * kFwdThreads * N;
      if (p >= plane_elems) break;
      const int64_t x = p - div_W.div(p) * W;
      const scalar_t* q = src + p - shift;
      if (x >= x0 && sh == 0) {
        v[u] = *reinterpret_cast<const Vec*>(q);
      } else if (x >= x0) {
        // Both aligned vectors around q lie in q's row: rows begin and end at multiples of
        // N, the first vector holds q[0] (x - d >= 0) and the second begins at q + N - sh,
        // before q's last element.
        const Vec* a = reinterpret_cast<const Vec*>(q - sh);
        funnel<scalar_t>(sh, a[0], a[1], v[u]);
      } else {
#pragma unroll
        for (int j = 0; j < N; ++j) v[u].v[j] = x + j >= x0 ? q[j] : scalar_t(0);
      }
    }
#pragma unroll
    for (int u = 0; u < kFwdUnroll; ++u) {
      const uint32_t p = first + u * kFwdThreads * N;
      if (p >= plane_elems) break;
      // Streaming stores for half types, plain ones otherwise: on an H200 streaming was
      // 1.4-3.1 points of the floor faster in bf16 and plain 0.7-2.1 points faster in fp32,
      // at all three GPU shapes (bench/NOTES.md, 2026-12-19 and 2026-12-20).
      cuda::store_vec<sizeof(scalar_t) == 2>(reinterpret_cast<Vec*>(o + p), v[u]);
    }
  } else {
    scalar_t v[kFwdUnroll][N];
#pragma unroll
    for (int u = 0; u < kFwdUnroll; ++u)
#pragma unroll
      for (int j = 0; j < N; ++j) {
        const uint32_t p = first + u * kFwdThreads * N + j;
        const bool valid = p < plane_elems && p - div_W.div(p) * W >= x0;
        v[u][j] = valid ? src[p - shift] : scalar_t(0);
      }
#pragma unroll
    for (int u = 0; u < kFwdUnroll; ++u)
#pragma unroll
      for (int j = 0; j < N; ++j) {
        const uint32_t p = first + u * kFwdThreads * N + j;
        if (p < plane_elems) o[p] = v[u][j];
      }
  }
}

// Elements [S, S + kN) of a ++ b, two aligned vectors read whole (cuda::load16_nc) and
// shifted as 32-bit words, a byte permute per word where S elements are an odd number of
// 2-byte units; b is not read for S = 0.  From plain vector loads whose elements are then
// taken S places on (shifted<S>), nvcc makes one load per element: in the bf16 backward's
// right half, 8 loads of 2 bytes in place of 2 of 16 for 7 of every 8 planes.  On an H200
// (2026-12-20) whole loads made the bf16 backward 4-9% faster at C = 12, 24 and 48, but
// the bf16 forward 1-2 points of its floor slower, so the forward keeps shifted<S>
// (bench/NOTES.md).
template <int S, typename T>
__device__ __forceinline__ VecN<T> shift_words(const uint4& a, const uint4& b) {
  static_assert(S >= 0 && S < kN<T> && S * sizeof(T) % 2 == 0, "a shift of whole 2-byte units");
  // RightStage leaves b unloaded for plane 0, so it must not be copied.
  if constexpr (S == 0) return __builtin_bit_cast(VecN<T>, a);
  constexpr int kWords = S * sizeof(T) / 4;
  constexpr bool kOdd = S * sizeof(T) % 4 != 0;
  const uint32_t w[8] = {a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w};
  auto word = [&](int i) {
    return kOdd ? __byte_perm(w[i + kWords], w[i + kWords + 1], 0x5432) : w[i + kWords];
  };
  return __builtin_bit_cast(VecN<T>, make_uint4(word(0), word(1), word(2), word(3)));
}

template <typename T>
__device__ __forceinline__ void add_vec(const VecN<T>& v, acc_t<T> (&s)[kN<T>]) {
#pragma unroll
  for (int j = 0; j < kN<T>; ++j) s[j] += acc_t<T>(v.v[j]);
}

// The backward's aligned sums are software-pipelined: a thread's planes go in stages whose
// loads are all issued before the previous stage is summed, so each thread keeps two stages
// of loads in flight.  Without it a thread's loop issued 4-9 loads, then waited for them.
// On an H100 (2026-12-21) it made the backward 1-6% faster in every dtype and C tried
// (bf16 C = 12: 32.6 -> 30.5 us), summing in the same order as before (bench/NOTES.md).
//
// A stage of the left half: planes k = 0..kP-1 at p + k * plane, one aligned vector each.
template <typename T, int kP>
struct LeftStage {
  uint4 w[kP];
  __device__ __forceinline__ void load(const T* p, int64_t plane) {
#pragma unroll
    for (int k = 0; k < kP; ++k) w[k] = cuda::load16_nc(p + k * plane);
  }
  __device__ __forceinline__ void add(acc_t<T> (&s)[kN<T>]) const {
#pragma unroll
    for (int k = 0; k < kP; ++k) add_vec(__builtin_bit_cast(VecN<T>, w[k]), s);
  }
};

// A stage of the right half: planes K0..K1-1 of a group of kN planes d0 + K, for a d0 that
// is a multiple of kN.  The terms q[d][x + j + d] of plane d0 + K begin K elements past the
// aligned address p + K * plane, p = q + d0 * plane + x + d0: one aligned vector for K = 0,
// else elements [K, K + kN) of two.
template <typename T, int K0, int K1>
struct RightStage {
  uint4 w[K1 - K0][2];
  __device__ __forceinline__ void load(const T* p, int64_t plane) {
#pragma unroll
    for (int k = K0; k < K1; ++k) {
      w[k - K0][0] = cuda::load16_nc(p + k * plane);
      if (k > 0) w[k - K0][1] = cuda::load16_nc(p + k * plane + kN<T>);
    }
  }
  template <int... K>
  __device__ __forceinline__ void add(acc_t<T> (&s)[kN<T>],
                                      std::integer_sequence<int, K...>) const {
    (add_vec(shift_words<K0 + K, T>(w[K][0], w[K][1]), s), ...);
  }
  __device__ __forceinline__ void add(acc_t<T> (&s)[kN<T>]) const {
    add(s, std::make_integer_sequence<int, K1 - K0>{});
  }
};

// Row (b * C + c) * H + y of one input gradient, the left one for blockIdx.z = 0 and the
// right one for blockIdx.z = 1; a thread takes kN consecutive x (16 bytes), a block
// kRowsPerBlock rows and kLanes * kN x.
//   grad_left[x]  = sum_{d <= x} grad[c][d][x]
//   grad_right[x] = sum_{x + d < W} grad[C + c][d][x + d]
// Each sum runs over d in increasing order.  The two halves are separate threads: with one
// thread summing both, a row's loads were one chain, and the bf16 backward (half the
// threads of fp32, 16 bytes each) took as long as the fp32 one on an H200; split, the bf16
// fwd+bwd at Scene Flow's shape went from 72 to 62 us there (bench/NOTES.md).  kAligned
// (W % kN == 0, base pointers 16-byte aligned): whole-vector loads of the planes in which
// all kN terms are in the image.  The right half's terms of plane d start d elements past
// the thread's x, so its planes are taken kN at a time, each read as two aligned vectors
// funnel-shifted by a compile-time amount.
template <typename scalar_t, bool kAligned>
__global__ void __launch_bounds__(kLanes* kRowsPerBlock)
    concat_backward_kernel(const scalar_t* __restrict__ grad, scalar_t* __restrict__ grad_left,
                           scalar_t* __restrict__ grad_right, uint32_t rows, int64_t D,
                           int64_t W, int64_t grad_channels, int64_t offset,
                           cuda::IntDivider div_H, cuda::IntDivider div_C) {
  using acc = acc_t<scalar_t>;
  constexpr int N = kN<scalar_t>;
  using Vec = VecN<scalar_t>;
  // row = (b * C + c) * H + y
  const uint32_t row = blockIdx.x * kRowsPerBlock + threadIdx.y;
  if (row >= rows) return;
  const uint32_t q1 = div_H.div(row), q2 = div_C.div(q1);
  const int64_t H = div_H.divisor, C = div_C.divisor;
  const int64_t y = row - q1 * div_H.divisor;
  const int64_t c = q1 - q2 * div_C.divisor;
  const int64_t b = q2;
  const int64_t plane = H * W;
  const bool right_half = blockIdx.z != 0;
  // Plane d of this half's channel is g[d * plane + x].
  const scalar_t* g =
      grad + ((b * grad_channels + offset + (right_half ? C : 0) + c) * D * H + y) * W;
  const int64_t x = (int64_t(blockIdx.y) * kLanes + threadIdx.x) * N;
  if (x >= W) return;
  acc s[N];
#pragma unroll
  for (int j = 0; j < N; ++j) s[j] = acc(0);
  if (!right_half) {
    const int64_t n = std::min(D, x + N);  // planes with d <= x + j for some j
    int64_t d = 0;                         // the planes done so far
    if constexpr (kAligned) {
      // All N terms of plane d are in the image for d <= x: stages A and B of kStage
      // planes in turn, each loaded before the other is summed.
      constexpr int kStage = 4;
      const int64_t n_full = std::min(D, x + 1), stages = n_full / kStage;
      const scalar_t* p = g + x;
      LeftStage<scalar_t, kStage> A, B;
      if (stages > 0) A.load(p, plane);
      for (int64_t i = 0; i < stages; i += 2) {
        if (i + 1 < stages) B.load(p + (i + 1) * kStage * plane, plane);
        A.add(s);
        if (i + 1 < stages) {
          if (i + 2 < stages) A.load(p + (i + 2) * kStage * plane, plane);
          B.add(s);
        }
      }
      d = stages * kStage;
      for (; d < n_full; ++d) add_vec(__builtin_bit_cast(Vec, cuda::load16_nc(p + d * plane)), s);
    }
    // The remaining planes, term by term.
    for (; d < n; ++d)
#pragma unroll
      for (int j = 0; j < N; ++j)
        if (x + j >= d && x + j < W) s[j] += acc(g[d * plane + x + j]);
  } else {
    const int64_t n = std::min(D, W - x);  // planes with x + j + d < W for some j
    int64_t d = 0;
    if constexpr (kAligned) {
      // All N terms of plane d are in the image for d < W - x - N + 1.  The groups of N
      // planes in halves A (K < N / 2) and B, each loaded before the other is summed.
      const int64_t groups = std::min(D, W - x - N + 1) / N;
      const scalar_t* p = g + x;
      const int64_t step = N * (plane + 1);  // from group d0 to d0 + N
      RightStage<scalar_t, 0, N / 2> A;
      RightStage<scalar_t, N / 2, N> B;
      if (groups > 0) A.load(p, plane);
      for (int64_t k = 0; k < groups; ++k) {
        const scalar_t* q = p + k * step;
        B.load(q, plane);
        A.add(s);
        if (k + 1 < groups) A.load(q + step, plane);
        B.add(s);
      }
      d = groups * N;
    }
#pragma unroll 4
    for (; d < n; ++d)
#pragma unroll
      for (int j = 0; j < N; ++j)
        if (x + j + d < W) s[j] += acc(g[d * plane + x + j + d]);
  }
  scalar_t* o = (right_half ? grad_right : grad_left) + int64_t(row) * W + x;
  if constexpr (kAligned) {
    Vec v;
#pragma unroll
    for (int j = 0; j < N; ++j) v.v[j] = static_cast<scalar_t>(s[j]);
    *reinterpret_cast<Vec*>(o) = v;
  } else {
#pragma unroll
    for (int j = 0; j < N; ++j)
      if (x + j < W) o[j] = static_cast<scalar_t>(s[j]);
  }
}

// kRowsPerBlock rows per block along x; x_blocks blocks along each row; the two halves
// (left, right) along z.  Rows are 32-bit indices (decoded with IntDivider).
dim3 row_grid(const char* op, int64_t rows, int64_t x_blocks) {
  TORCH_CHECK(rows < (int64_t(1) << 31), op, ": ", rows,
              " image rows exceed the CUDA kernel's 32-bit row index");
  TORCH_CHECK(x_blocks <= 65535, op, ": width exceeds the CUDA grid limit (", x_blocks,
              " blocks along a row)");
  return dim3(static_cast<unsigned>(cuda::ceil_div(rows, kRowsPerBlock)),
              static_cast<unsigned>(x_blocks), 2);
}

}  // namespace

template <>
void VolumeKernels<Backend::kCUDA>::concat_volume_into(
    const at::Tensor& l, const at::Tensor& r, int64_t max_disp, at::Tensor& out,
    int64_t channel_offset) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (l.numel() == 0) return;
  const int64_t planes = B * 2 * C * max_disp, plane_elems = H * W;
  TORCH_CHECK(plane_elems < (int64_t(1) << 31), "concat_volume: H * W = ", plane_elems,
              " exceeds the CUDA kernel's 32-bit index within an image");
  TORCH_CHECK(planes < (int64_t(1) << 31), "concat_volume: B * 2C * max_disp = ", planes,
              " exceeds the CUDA grid limit");
  const int64_t out_channels = out.size(1);
  c10::cuda::CUDAGuard guard(l.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "concat_volume_cuda", [&] {
        constexpr int N = kN<scalar_t>;
        const int64_t chunks = cuda::ceil_div(plane_elems, int64_t(N) * kFwdUnroll * kFwdThreads);
        TORCH_CHECK(chunks <= 65535, "concat_volume: H * W = ", plane_elems,
                    " exceeds the CUDA grid limit");
        const dim3 grid(static_cast<unsigned>(planes), static_cast<unsigned>(chunks));
        const bool aligned = cuda::rows_aligned(W, N, sizeof(scalar_t),
                                                {l.const_data_ptr(), r.const_data_ptr(), out.const_data_ptr()});
        auto kernel = aligned ? concat_forward_kernel<scalar_t, true>
                              : concat_forward_kernel<scalar_t, false>;
        kernel<<<grid, kFwdThreads, 0, stream>>>(
            l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
            out.mutable_data_ptr<scalar_t>(), C, static_cast<uint32_t>(plane_elems),
            out_channels, channel_offset, cuda::IntDivider(W), cuda::IntDivider(max_disp),
            cuda::IntDivider(2 * C));
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

template <>
void VolumeKernels<Backend::kCUDA>::concat_volume_backward_from(
    const at::Tensor& grad, int64_t channel_offset, at::Tensor& grad_left,
    at::Tensor& grad_right) {
  const int64_t B = grad_left.size(0), C = grad_left.size(1), H = grad_left.size(2),
                W = grad_left.size(3);
  if (grad_left.numel() == 0) return;
  const int64_t rows = B * C * H;
  const int64_t grad_channels = grad.size(1), D = grad.size(2);
  c10::cuda::CUDAGuard guard(grad.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, grad.scalar_type(), "concat_volume_backward_cuda", [&] {
        constexpr int N = kN<scalar_t>;
        const bool aligned = cuda::rows_aligned(
            W, N, sizeof(scalar_t),
            {grad.const_data_ptr(), grad_left.const_data_ptr(), grad_right.const_data_ptr()});
        auto kernel = aligned ? concat_backward_kernel<scalar_t, true>
                              : concat_backward_kernel<scalar_t, false>;
        kernel<<<row_grid("concat_volume_backward", rows, cuda::ceil_div(W, kLanes * N)),
                 dim3(kLanes, kRowsPerBlock), 0, stream>>>(
            grad.const_data_ptr<scalar_t>(), grad_left.mutable_data_ptr<scalar_t>(),
            grad_right.mutable_data_ptr<scalar_t>(), static_cast<uint32_t>(rows), D, W,
            grad_channels, channel_offset, cuda::IntDivider(H), cuda::IntDivider(C));
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CUDA, m) {
  m.impl("concat_volume", TORCH_FN(concat_volume_host<Backend::kCUDA>));
  m.impl("_concat_volume_backward", TORCH_FN(concat_volume_backward_host<Backend::kCUDA>));
}

}  // namespace gwc_ops
