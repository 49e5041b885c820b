// CUDA kernels of concat_volume.  The forward gives each thread 16 bytes of consecutive
// elements of one (b, channel) plane of H * W, which it writes into kFwdPlanes consecutive
// disparity planes of the output after reading its source once (left half) or once per
// kN planes (right half).  The backward gives each thread 16 bytes of consecutive elements
// of one row of one input gradient (left or right), each summing its D planes in order:
// deterministic, no atomics, every gradient element read once.  The volume may be a
// channel slice of a larger [B, Ctot, D, H, W] buffer (cost_volume).
#include <ATen/Dispatch.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>
#include <utility>

#include "../gwc_math.h"
#include "../volume_host.h"
#include "cuda_utils.cuh"

namespace gwc_ops {
namespace {

using math::acc_t;

// The backward's blocks: kBwdThreads consecutive vectors of a half's rows.
constexpr int kBwdThreads = 256;

template <typename T>
constexpr int kN = 16 / sizeof(T) < 2 ? 2 : 16 / sizeof(T);

template <typename T>
struct alignas(kN<T> * sizeof(T)) VecN {
  T v[kN<T>];
};

// Elements [S, S + kN) of a ++ b, two aligned vectors read whole (cuda::load16_nc) and
// shifted as 32-bit words, a byte permute per word where S elements are an odd number of
// 2-byte units; b is not read for S = 0.  From plain vector loads whose elements are then
// taken S places on, nvcc makes one load per element: in the bf16 backward's right half, 8
// loads of 2 bytes in place of 2 of 16 for 7 of every 8 planes.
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

// Forward.  A block takes kFwdThreads vectors of kN consecutive elements p = v * kN .. of
// one (b, ch) plane of H * W and the disparities [d0, d0 + kFwdPlanes); each thread writes
// its vector into those planes.  Output plane d is the source plane (left or right feature
// map, channel ch mod C) shifted right by 0 (left half) or d (right half), with zeros at
// x < d in both halves.  Loading once and storing kFwdPlanes times saves the decode, load
// and funnel shift that a thread per output vector repeats for every plane (bench/NOTES.md).
// kFwdPlanes is a multiple of kN of every type, so that the right half's groups of kN
// planes start aligned; 16 planes are no faster than 8, nor are streaming stores.
constexpr int kFwdThreads = 256;
constexpr int kFwdPlanes = 8;

// v with its elements at x + j < x0 set to 0, x0 = math::first_valid_x(d, W).
template <typename T>
__device__ __forceinline__ VecN<T> zero_before(VecN<T> v, int64_t x, int64_t x0) {
#pragma unroll
  for (int j = 0; j < kN<T>; ++j)
    if (x + j < x0) v.v[j] = T(0);
  return v;
}

// Right-half output planes g0 + K, K in [0, kN), of a thread's vector at x: elements
// src[p - g0 - K + j] = [kN - K, 2kN - K) of a ++ b, with a the aligned vector at p - g0 - kN
// and b the one at p - g0.
template <typename T, int... K>
__device__ __forceinline__ void store_right_group(T* o, uint32_t plane_elems, const uint4& a,
                                                  const uint4& b, int64_t g0, int64_t D,
                                                  int64_t x, int64_t W,
                                                  std::integer_sequence<int, K...>) {
  constexpr int N = kN<T>;
  (
      [&] {
        const int64_t d = g0 + K;
        if (d < D) {
          const VecN<T> r = K == 0 ? __builtin_bit_cast(VecN<T>, b) : shift_words<(N - K) % N, T>(a, b);
          const int64_t x0 = math::first_valid_x(d, W);
          *reinterpret_cast<VecN<T>*>(o + K * int64_t(plane_elems)) = x >= x0 ? r : zero_before(r, x, x0);
        }
      }(),
      ...);
}

// kAligned: W % kN == 0 and every base pointer 16-byte aligned, so that each vector lies in
// one row and is moved with aligned accesses.  Otherwise each element is placed on its own.
// blockIdx.x = chunk + chunks * (dchunk + dchunks * (ch + 2C * b)).
template <typename scalar_t, bool kAligned>
__global__ void __launch_bounds__(kFwdThreads)
    concat_forward_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                          scalar_t* __restrict__ out, int64_t C, uint32_t plane_elems,
                          uint32_t vecs, int64_t D, int64_t out_channels, int64_t offset,
                          cuda::IntDivider div_W, cuda::IntDivider div_chunks,
                          cuda::IntDivider div_dchunks, cuda::IntDivider div_2C) {
  constexpr int N = kN<scalar_t>;
  static_assert(kFwdPlanes % N == 0, "a block's planes start a group of kN");
  using Vec = VecN<scalar_t>;
  const uint32_t q1 = div_chunks.div(blockIdx.x), q2 = div_dchunks.div(q1), q3 = div_2C.div(q2);
  const uint32_t chunk = blockIdx.x - q1 * div_chunks.divisor;
  const int64_t d0 = int64_t(q1 - q2 * div_dchunks.divisor) * kFwdPlanes;
  const int64_t ch = q2 - q3 * div_2C.divisor, b = q3;
  const uint32_t v = chunk * kFwdThreads + threadIdx.x;
  if (v >= vecs) return;
  const int64_t W = div_W.divisor;
  const uint32_t p = v * N;
  const bool is_left = ch < C;
  const scalar_t* src =
      (is_left ? left : right) + (b * C + (is_left ? ch : ch - C)) * int64_t(plane_elems);
  scalar_t* o = out + ((b * out_channels + offset + ch) * D + d0) * int64_t(plane_elems) + p;
  const int kPlanes = static_cast<int>(std::min<int64_t>(kFwdPlanes, D - d0));

  if constexpr (kAligned) {
    const int64_t x = p - div_W.div(p) * W;
    if (is_left) {
      const Vec s = __builtin_bit_cast(Vec, cuda::load16_nc(src + p));
#pragma unroll
      for (int k = 0; k < kFwdPlanes; ++k) {
        if (k >= kPlanes) break;
        const int64_t x0 = math::first_valid_x(d0 + k, W);
        *reinterpret_cast<Vec*>(o + k * int64_t(plane_elems)) = x >= x0 ? s : zero_before(s, x, x0);
      }
    } else {
      // Vectors that begin before the plane hold only elements at x < d (their flat
      // index is below the row's start p - x), so they are not read.
      uint4 b_w = p >= d0 ? cuda::load16_nc(src + p - d0) : make_uint4(0, 0, 0, 0);
#pragma unroll
      for (int i = 0; i < kFwdPlanes / N; ++i) {
        if (i * N >= kPlanes) break;
        const int64_t g0 = d0 + i * N;
        const uint4 a_w = p >= g0 + N ? cuda::load16_nc(src + p - g0 - N) : make_uint4(0, 0, 0, 0);
        store_right_group<scalar_t>(o + i * N * int64_t(plane_elems), plane_elems, a_w, b_w, g0,
                                    D, x, W, std::make_integer_sequence<int, N>{});
        b_w = a_w;
      }
    }
  } else {
    // Elements p + j of the plane, each with its own x (a vector may span rows).
    int64_t x[N];
    scalar_t s[N];
#pragma unroll
    for (int j = 0; j < N; ++j) {
      const uint32_t e = p + j;
      x[j] = e < plane_elems ? e - div_W.div(e) * W : -1;
      s[j] = is_left && x[j] >= 0 ? src[e] : scalar_t(0);
    }
    for (int k = 0; k < kPlanes; ++k) {
      const int64_t d = d0 + k, x0 = math::first_valid_x(d, W);
#pragma unroll
      for (int j = 0; j < N; ++j) {
        if (x[j] < 0) continue;
        const scalar_t val = x[j] < x0 ? scalar_t(0) : is_left ? s[j] : src[p + j - d];
        o[k * int64_t(plane_elems) + j] = val;
      }
    }
  }
}

template <typename T>
__device__ __forceinline__ void add_vec(const VecN<T>& v, acc_t<T> (&s)[kN<T>]) {
#pragma unroll
  for (int j = 0; j < kN<T>; ++j) s[j] += acc_t<T>(v.v[j]);
}

// The backward's aligned sums are software-pipelined: a thread's planes go in stages whose
// loads are all issued before the previous stage is summed, so each thread keeps two stages
// of loads in flight, where a plain loop issues 4-9 loads, then waits for them.  The sums run
// in the same order either way.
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

// One input gradient, the left one for blockIdx.y = 0 and the right one for blockIdx.y = 1,
// as rows (b * C + c) * H + y of ceil(W / kN) vectors of kN consecutive x (16 bytes) each; a
// thread takes one vector, v = blockIdx.x * kBwdThreads + threadIdx.x in row-major order, so
// that every lane of a warp has one (a block of 32 lanes by 8 rows leaves lanes idle at the
// end of each row: at W = 312, 7 of 32 busy in the second warp of a bf16 row).
//   grad_left[x]  = sum_{d <= x} grad[c][d][x]
//   grad_right[x] = sum_{x + d < W} grad[C + c][d][x + d]
// Each sum runs over d in increasing order.  The two halves are separate threads: with one
// thread summing both, a row's loads are one chain, and the bf16 backward (half the threads
// of fp32, 16 bytes each) takes as long as the fp32 one (bench/NOTES.md).  kAligned
// (W % kN == 0, base pointers 16-byte aligned): whole-vector loads of the planes in which
// all kN terms are in the image.  The right half's terms of plane d start d elements past
// the thread's x, so its planes are taken kN at a time, each read as two aligned vectors
// funnel-shifted by a compile-time amount.
template <typename scalar_t, bool kAligned>
__device__ __forceinline__ void concat_backward(
    const scalar_t* __restrict__ grad, scalar_t* __restrict__ grad_left,
    scalar_t* __restrict__ grad_right, uint32_t vecs, int64_t D, int64_t W,
    int64_t grad_channels, int64_t offset, cuda::IntDivider div_row_vecs,
    cuda::IntDivider div_H, cuda::IntDivider div_C) {
  using acc = acc_t<scalar_t>;
  constexpr int N = kN<scalar_t>;
  using Vec = VecN<scalar_t>;
  const uint32_t v = blockIdx.x * kBwdThreads + threadIdx.x;
  if (v >= vecs) return;
  // row = (b * C + c) * H + y
  const uint32_t row = div_row_vecs.div(v);
  const int64_t x = int64_t(v - row * div_row_vecs.divisor) * N;
  const uint32_t q1 = div_H.div(row), q2 = div_C.div(q1);
  const int64_t H = div_H.divisor, C = div_C.divisor;
  const int64_t y = row - q1 * div_H.divisor;
  const int64_t c = q1 - q2 * div_C.divisor;
  const int64_t b = q2;
  const int64_t plane = H * W;
  const bool right_half = blockIdx.y != 0;
  // Plane d of this half's channel is g[d * plane + x].
  const scalar_t* g =
      grad + ((b * grad_channels + offset + (right_half ? C : 0) + c) * D * H + y) * W;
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

// The backward's arguments, one struct so that its two kernels below share them.
template <typename scalar_t>
struct BackwardArgs {
  const scalar_t* grad;
  scalar_t* grad_left;
  scalar_t* grad_right;
  uint32_t vecs;
  int64_t D, W, grad_channels, offset;
  cuda::IntDivider div_row_vecs, div_H, div_C;
};

template <typename scalar_t, bool kAligned>
__device__ __forceinline__ void concat_backward(const BackwardArgs<scalar_t>& a) {
  concat_backward<scalar_t, kAligned>(a.grad, a.grad_left, a.grad_right, a.vecs, a.D, a.W,
                                      a.grad_channels, a.offset, a.div_row_vecs, a.div_H, a.div_C);
}

// For 2-byte types ptxas is asked for 3 blocks of 256 per SM (up to 80 registers, where
// left free it takes 78), which is faster (bench/NOTES.md).  Other types keep ptxas's own
// choice (asked for even one block per SM, it gives fp32 94 registers, two blocks).
template <typename scalar_t, bool kAligned>
__global__ void __launch_bounds__(kBwdThreads, 3)
    concat_backward_kernel_2byte(const BackwardArgs<scalar_t> a) {
  concat_backward<scalar_t, kAligned>(a);
}

template <typename scalar_t, bool kAligned>
__global__ void __launch_bounds__(kBwdThreads) concat_backward_kernel(const BackwardArgs<scalar_t> a) {
  concat_backward<scalar_t, kAligned>(a);
}

// The backward kernel for scalar_t's size and the inputs' alignment.
template <typename scalar_t>
auto backward_kernel(bool aligned) {
  if constexpr (sizeof(scalar_t) == 2) {
    return aligned ? concat_backward_kernel_2byte<scalar_t, true>
                   : concat_backward_kernel_2byte<scalar_t, false>;
  } else {
    return aligned ? concat_backward_kernel<scalar_t, true> : concat_backward_kernel<scalar_t, false>;
  }
}

}  // namespace

template <>
void VolumeKernels<Backend::kCUDA>::concat_volume_into(
    const at::Tensor& l, const at::Tensor& r, int64_t max_disp, at::Tensor& out,
    int64_t channel_offset) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (l.numel() == 0) return;
  const int64_t plane_elems = H * W;
  TORCH_CHECK(plane_elems < (int64_t(1) << 31), "concat_volume: H * W = ", plane_elems,
              " exceeds the CUDA kernel's 32-bit index within an image");
  const int64_t out_channels = out.size(1);
  c10::cuda::CUDAGuard guard(l.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "concat_volume_cuda", [&] {
        constexpr int N = kN<scalar_t>;
        const int64_t vecs = cuda::ceil_div(plane_elems, N);
        const int64_t chunks = cuda::ceil_div(vecs, kFwdThreads);
        const int64_t dchunks = cuda::ceil_div(max_disp, kFwdPlanes);
        const int64_t blocks = chunks * dchunks * 2 * C * B;
        TORCH_CHECK(blocks < (int64_t(1) << 31), "concat_volume: B * 2C * ceil(max_disp / ",
                    kFwdPlanes, ") * ceil(H * W / ", N * kFwdThreads, ") = ", blocks,
                    " blocks exceed the CUDA grid limit");
        const bool aligned = cuda::rows_aligned(W, N, sizeof(scalar_t),
                                                {l.const_data_ptr(), r.const_data_ptr(), out.const_data_ptr()});
        auto kernel = aligned ? concat_forward_kernel<scalar_t, true>
                              : concat_forward_kernel<scalar_t, false>;
        kernel<<<static_cast<unsigned>(blocks), kFwdThreads, 0, stream>>>(
            l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
            out.mutable_data_ptr<scalar_t>(), C, static_cast<uint32_t>(plane_elems),
            static_cast<uint32_t>(vecs), max_disp, out_channels, channel_offset,
            cuda::IntDivider(W), cuda::IntDivider(chunks), cuda::IntDivider(dchunks),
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
        auto kernel = backward_kernel<scalar_t>(aligned);
        const int64_t row_vecs = cuda::ceil_div(W, N), vecs = rows * row_vecs;
        TORCH_CHECK(vecs < (int64_t(1) << 31), "concat_volume_backward: B * C * H * ceil(W / ", N,
                    ") = ", vecs, " exceeds the CUDA kernel's 32-bit vector index");
        const dim3 grid(static_cast<unsigned>(cuda::ceil_div(vecs, kBwdThreads)), 2);
        const BackwardArgs<scalar_t> args{
            grad.const_data_ptr<scalar_t>(), grad_left.mutable_data_ptr<scalar_t>(),
            grad_right.mutable_data_ptr<scalar_t>(), static_cast<uint32_t>(vecs), D, W,
            grad_channels, channel_offset, cuda::IntDivider(row_vecs), cuda::IntDivider(H),
            cuda::IntDivider(C)};
        kernel<<<grid, kBwdThreads, 0, stream>>>(args);
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CUDA, m) {
  register_concat_volume<Backend::kCUDA>(m);
  // cost_volume: gwc_volume's kernels, then these (volume_host.h).
  register_cost_volume<Backend::kCUDA>(m);
}

}  // namespace gwc_ops
