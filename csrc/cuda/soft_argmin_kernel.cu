// CUDA kernels of soft_argmin: a thread walks the disparity axis for kP consecutive pixels
// of a plane (consecutive threads take consecutive pixel groups, so every load is
// coalesced).  With kP = 4 (planes of a multiple of 4 pixels, aligned cost) one vector load
// brings the four pixels' costs of a plane.  The forward is a single pass with the online
// soft-argmin of gwc_math.h, kSoftArgminChunk planes at a time: the chunk's loads are all
// in flight together, then its kP * kSoftArgminChunk exponentials are independent.  The
// backward reads the cost once more, using the saved log-sum-exp and disparity.
#include <ATen/Dispatch.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>

#include "../gwc_math.h"
#include "../soft_argmin_host.h"
#include "cuda_utils.cuh"

namespace gwc_ops {
namespace {

using math::acc_t;

constexpr int kThreads = 256;

// kP values p[0..kP): one aligned vector load (store) for kP = 4.
template <int kP, typename T>
__device__ __forceinline__ void load_group(const T* __restrict__ p, T (&v)[kP]) {
  if constexpr (kP == 4) {
    cuda::load4(p, v);
  } else {
#pragma unroll
    for (int j = 0; j < kP; ++j) v[j] = p[j];
  }
}

template <int kP, typename T>
__device__ __forceinline__ void store_group(T* __restrict__ p, const T (&v)[kP]) {
  if constexpr (kP == 4) {
    cuda::store4_aligned(p, v);
  } else {
#pragma unroll
    for (int j = 0; j < kP; ++j) p[j] = v[j];
  }
}

constexpr int kChunk = math::kSoftArgminChunk;

// v[j][i] = c[(k0 + i) * plane + j], the costs of a chunk of planes (only the first n of them
// when kTail; -inf pads the rest, which push_chunk gives weight 0).
template <int kP, bool kTail, typename scalar_t, typename acc>
__device__ __forceinline__ void load_chunk(const scalar_t* __restrict__ c, int64_t plane,
                                           int64_t n, acc (&v)[kP][kChunk]) {
#pragma unroll
  for (int i = 0; i < kChunk; ++i) {
    scalar_t t[kP];
    if (!kTail || i < n) {
      load_group<kP>(c + i * plane, t);
#pragma unroll
      for (int j = 0; j < kP; ++j) v[j][i] = acc(t[j]);
    } else {
#pragma unroll
      for (int j = 0; j < kP; ++j) v[j][i] = acc(-INFINITY);
    }
  }
}

// stats (nullable): [2, pixels], log-sum-exp then disparity, in acc_t<scalar_t>.
template <typename scalar_t, int kP>
__global__ void __launch_bounds__(kThreads)
    soft_argmin_forward_kernel(const scalar_t* __restrict__ cost, scalar_t* __restrict__ disp,
                               acc_t<scalar_t>* __restrict__ stats, int64_t pixels, int64_t D,
                               int64_t plane) {
  using acc = acc_t<scalar_t>;
  for (int64_t p = (int64_t(blockIdx.x) * kThreads + threadIdx.x) * kP; p < pixels;
       p += int64_t(gridDim.x) * kThreads * kP) {
    const int64_t b = p / plane;
    const scalar_t* c = cost + b * D * plane + (p - b * plane);
    math::SoftArgminState<acc> s[kP];
#pragma unroll
    for (int j = 0; j < kP; ++j) s[j].init();
    acc v[kP][kChunk];
    int64_t k0 = 0;
    for (; k0 + kChunk <= D; k0 += kChunk) {
      load_chunk<kP, false>(c + k0 * plane, plane, kChunk, v);
#pragma unroll
      for (int j = 0; j < kP; ++j) s[j].push_chunk(v[j], acc(k0));
    }
    if (k0 < D) {
      load_chunk<kP, true>(c + k0 * plane, plane, D - k0, v);
#pragma unroll
      for (int j = 0; j < kP; ++j) s[j].push_chunk(v[j], acc(k0));
    }
    scalar_t out[kP];
    acc lse[kP], d[kP];
#pragma unroll
    for (int j = 0; j < kP; ++j) {
      d[j] = s[j].disparity();
      lse[j] = s[j].logsumexp();
      out[j] = static_cast<scalar_t>(d[j]);
    }
    store_group<kP>(disp + p, out);
    if (stats != nullptr) {
      store_group<kP>(stats + p, lse);
      store_group<kP>(stats + pixels + p, d);
    }
  }
}

template <typename scalar_t, int kP>
__global__ void __launch_bounds__(kThreads)
    soft_argmin_backward_kernel(const scalar_t* __restrict__ grad,
                                const scalar_t* __restrict__ cost,
                                const acc_t<scalar_t>* __restrict__ stats,
                                scalar_t* __restrict__ grad_cost, int64_t pixels, int64_t D,
                                int64_t plane) {
  using acc = acc_t<scalar_t>;
  for (int64_t p = (int64_t(blockIdx.x) * kThreads + threadIdx.x) * kP; p < pixels;
       p += int64_t(gridDim.x) * kThreads * kP) {
    const int64_t b = p / plane;
    const int64_t offset = b * D * plane + (p - b * plane);
    scalar_t gv[kP];
    acc lse[kP], d[kP];
    load_group<kP>(grad + p, gv);
    load_group<kP>(stats + p, lse);
    load_group<kP>(stats + pixels + p, d);
#pragma unroll 4
    for (int64_t k = 0; k < D; ++k) {
      const int64_t i = offset + k * plane;
      scalar_t v[kP];
      load_group<kP>(cost + i, v);
#pragma unroll
      for (int j = 0; j < kP; ++j)
        v[j] = static_cast<scalar_t>(
            math::soft_argmin_grad(acc(gv[j]), acc(v[j]), lse[j], d[j], acc(k)));
      store_group<kP>(grad_cost + i, v);
    }
  }
}

unsigned pixel_blocks(int64_t threads) {
  // Grid-stride loops cover any remainder: cap the grid well inside its limit.
  return static_cast<unsigned>(std::min<int64_t>(cuda::ceil_div(threads, kThreads), 1 << 20));
}

}  // namespace

template <>
void SoftArgminKernels<Backend::kCUDA>::forward(const at::Tensor& cost, at::Tensor& disp,
                                                at::Tensor& stats) {
  const int64_t B = cost.size(0), D = cost.size(1), H = cost.size(2), W = cost.size(3);
  const int64_t pixels = B * H * W;
  c10::cuda::CUDAGuard guard(cost.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, cost.scalar_type(), "soft_argmin_cuda", [&] {
        using acc = acc_t<scalar_t>;
        const scalar_t* c = cost.const_data_ptr<scalar_t>();
        scalar_t* d = disp.mutable_data_ptr<scalar_t>();
        acc* st = stats.defined() ? stats.mutable_data_ptr<acc>() : nullptr;
        if (cuda::rows_aligned(H * W, 4, sizeof(scalar_t), {c, d}) &&
            (st == nullptr || cuda::rows_aligned(H * W, 4, sizeof(acc), {st})))
          soft_argmin_forward_kernel<scalar_t, 4>
              <<<pixel_blocks(pixels / 4), kThreads, 0, stream>>>(c, d, st, pixels, D, H * W);
        else
          soft_argmin_forward_kernel<scalar_t, 1>
              <<<pixel_blocks(pixels), kThreads, 0, stream>>>(c, d, st, pixels, D, H * W);
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

template <>
void SoftArgminKernels<Backend::kCUDA>::backward(const at::Tensor& grad, const at::Tensor& cost,
                                                 const at::Tensor& stats, at::Tensor& grad_cost) {
  const int64_t B = cost.size(0), D = cost.size(1), H = cost.size(2), W = cost.size(3);
  const int64_t pixels = B * H * W;
  c10::cuda::CUDAGuard guard(cost.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, cost.scalar_type(), "soft_argmin_backward_cuda", [&] {
        using acc = acc_t<scalar_t>;
        const scalar_t* g = grad.const_data_ptr<scalar_t>();
        const scalar_t* c = cost.const_data_ptr<scalar_t>();
        const acc* st = stats.const_data_ptr<acc>();
        scalar_t* gc = grad_cost.mutable_data_ptr<scalar_t>();
        if (cuda::rows_aligned(H * W, 4, sizeof(scalar_t), {g, c, gc}) &&
            cuda::rows_aligned(H * W, 4, sizeof(acc), {st}))
          soft_argmin_backward_kernel<scalar_t, 4>
              <<<pixel_blocks(pixels / 4), kThreads, 0, stream>>>(g, c, st, gc, pixels, D, H * W);
        else
          soft_argmin_backward_kernel<scalar_t, 1>
              <<<pixel_blocks(pixels), kThreads, 0, stream>>>(g, c, st, gc, pixels, D, H * W);
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CUDA, m) {
  register_soft_argmin<Backend::kCUDA>(m);
}

}  // namespace gwc_ops
