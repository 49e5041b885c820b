// CUDA kernels of concat_volume.  The forward is a copy, one warp per output row
// (b, channel, d, y): each lane writes four consecutive x with one vector store, and loads
// all of its values before it stores any, so a warp has its whole row in flight.  The
// backward gives each thread four consecutive input-gradient elements of one row, each
// summing its D planes in order: deterministic, no atomics, every gradient element read
// once.  The volume may be a channel slice of a larger [B, Ctot, D, H, W] buffer
// (cost_volume).
#include <ATen/Dispatch.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>

#include "../gwc_math.h"
#include "../volume_kernels.h"
#include "cuda_utils.cuh"

namespace gwc_ops {
namespace {

using math::acc_t;

constexpr int kLanes = 32;
constexpr int kRowsPerBlock = 8;
constexpr int kVec = 4;     // consecutive x per lane
constexpr int kUnroll = 2;  // vectors per lane loaded before the first store

// Four consecutive elements p[0..4), each read only where valid[j]; one vector load when
// all four are needed and p is aligned for it.
template <typename T>
__device__ __forceinline__ void load4_masked(const T* p, const bool (&valid)[kVec], T (&v)[kVec]) {
  if (valid[0] && valid[kVec - 1] && reinterpret_cast<uintptr_t>(p) % sizeof(cuda::Vec4<T>) == 0) {
    cuda::load4(p, v);
  } else {
#pragma unroll
    for (int j = 0; j < kVec; ++j) v[j] = valid[j] ? p[j] : T(0);
  }
}

template <typename scalar_t>
__global__ void __launch_bounds__(kLanes* kRowsPerBlock)
    concat_forward_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                          scalar_t* __restrict__ out, uint32_t rows, int64_t C, int64_t W,
                          int64_t out_channels, int64_t offset, cuda::IntDivider div_H,
                          cuda::IntDivider div_D, cuda::IntDivider div_2C) {
  // row = ((b * 2C + ch) * D + d) * H + y
  const uint32_t row = blockIdx.x * kRowsPerBlock + threadIdx.y;
  if (row >= rows) return;
  const uint32_t q1 = div_H.div(row), q2 = div_D.div(q1), q3 = div_2C.div(q2);
  const int64_t H = div_H.divisor, D = div_D.divisor;
  const int64_t y = row - q1 * div_H.divisor;
  const int64_t d = q1 - q2 * div_D.divisor;
  const int64_t ch = q2 - q3 * div_2C.divisor;
  const int64_t b = q3;
  const bool is_left = ch < C;
  const scalar_t* src = (is_left ? left : right) + ((b * C + (is_left ? ch : ch - C)) * H + y) * W;
  const int64_t shift = is_left ? 0 : d;  // right half: out[x] = right[x - d]
  const int64_t x0 = math::first_valid_x(d, W);
  scalar_t* o = out + (((b * out_channels + offset + ch) * D + d) * H + y) * W;
  for (int64_t xb = kVec * threadIdx.x; xb < W; xb += kVec * kLanes * kUnroll) {
    scalar_t v[kUnroll][kVec];
#pragma unroll
    for (int u = 0; u < kUnroll; ++u) {
      const int64_t x = xb + u * kVec * kLanes;
      bool valid[kVec];
#pragma unroll
      for (int j = 0; j < kVec; ++j) valid[j] = x + j >= x0 && x + j < W;
      load4_masked(src + x - shift, valid, v[u]);
    }
#pragma unroll
    for (int u = 0; u < kUnroll; ++u) {
      const int64_t x = xb + u * kVec * kLanes;
      if (x < W) cuda::store4(o + x, v[u], x, W);
    }
  }
}

// Row (b * C + c) * H + y of both input gradients; a thread takes four consecutive x, a
// block kRowsPerBlock rows and kLanes * kVec x.
//   grad_left[x]  = sum_{d <= x} grad[c][d][x]
//   grad_right[x] = sum_{x + d < W} grad[C + c][d][x + d]
template <typename scalar_t>
__global__ void __launch_bounds__(kLanes* kRowsPerBlock)
    concat_backward_kernel(const scalar_t* __restrict__ grad, scalar_t* __restrict__ grad_left,
                           scalar_t* __restrict__ grad_right, uint32_t rows, int64_t D,
                           int64_t W, int64_t grad_channels, int64_t offset,
                           cuda::IntDivider div_H, cuda::IntDivider div_C) {
  using acc = acc_t<scalar_t>;
  // row = (b * C + c) * H + y
  const uint32_t row = blockIdx.x * kRowsPerBlock + threadIdx.y;
  if (row >= rows) return;
  const uint32_t q1 = div_H.div(row), q2 = div_C.div(q1);
  const int64_t H = div_H.divisor, C = div_C.divisor;
  const int64_t y = row - q1 * div_H.divisor;
  const int64_t c = q1 - q2 * div_C.divisor;
  const int64_t b = q2;
  const int64_t plane = H * W;
  const scalar_t* gl = grad + ((b * grad_channels + offset + c) * D * H + y) * W;
  const scalar_t* gr = grad + ((b * grad_channels + offset + C + c) * D * H + y) * W;
  const int64_t x = (int64_t(blockIdx.y) * kLanes + threadIdx.x) * kVec;
  if (x >= W) return;
  acc sl[kVec], sr[kVec];
#pragma unroll
  for (int j = 0; j < kVec; ++j) sl[j] = sr[j] = acc(0);
  const int64_t nl = std::min(D, x + kVec);  // planes with d <= x + j for some j
  const int64_t nr = std::min(D, W - x);     // planes with x + j + d < W for some j
#pragma unroll 4
  for (int64_t d = 0; d < nl; ++d) {
    bool valid[kVec];
#pragma unroll
    for (int j = 0; j < kVec; ++j) valid[j] = x + j >= d && x + j < W;
    scalar_t v[kVec];
    load4_masked(gl + d * plane + x, valid, v);
#pragma unroll
    for (int j = 0; j < kVec; ++j) sl[j] += acc(v[j]);
  }
#pragma unroll 4
  for (int64_t d = 0; d < nr; ++d) {
    const scalar_t* p = gr + d * plane + x + d;
#pragma unroll
    for (int j = 0; j < kVec; ++j)
      if (x + j + d < W) sr[j] += acc(p[j]);
  }
  scalar_t vl[kVec], vr[kVec];
#pragma unroll
  for (int j = 0; j < kVec; ++j) {
    vl[j] = static_cast<scalar_t>(sl[j]);
    vr[j] = static_cast<scalar_t>(sr[j]);
  }
  cuda::store4(grad_left + int64_t(row) * W + x, vl, x, W);
  cuda::store4(grad_right + int64_t(row) * W + x, vr, x, W);
}

// kRowsPerBlock rows per block along x; x_blocks blocks along each row.  Rows are 32-bit
// indices (decoded with IntDivider).
dim3 row_grid(const char* op, int64_t rows, int64_t x_blocks = 1) {
  TORCH_CHECK(rows < (int64_t(1) << 31), op, ": ", rows,
              " image rows exceed the CUDA kernel's 32-bit row index");
  TORCH_CHECK(x_blocks <= 65535, op, ": width ", x_blocks * kLanes * kVec,
              " exceeds the CUDA grid limit");
  return dim3(static_cast<unsigned>(cuda::ceil_div(rows, kRowsPerBlock)),
              static_cast<unsigned>(x_blocks));
}

}  // namespace

template <>
void VolumeKernels<Backend::kCUDA>::concat_volume_into(
    const at::Tensor& l, const at::Tensor& r, int64_t max_disp, at::Tensor& out,
    int64_t channel_offset) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (l.numel() == 0) return;
  const int64_t rows = B * 2 * C * max_disp * H;
  const int64_t out_channels = out.size(1);
  c10::cuda::CUDAGuard guard(l.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "concat_volume_cuda", [&] {
        concat_forward_kernel<scalar_t>
            <<<row_grid("concat_volume", rows), dim3(kLanes, kRowsPerBlock), 0, stream>>>(
                l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
                out.mutable_data_ptr<scalar_t>(), static_cast<uint32_t>(rows), C, W,
                out_channels, channel_offset, cuda::IntDivider(H), cuda::IntDivider(max_disp),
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
        concat_backward_kernel<scalar_t>
            <<<row_grid("concat_volume_backward", rows, cuda::ceil_div(W, kLanes * kVec)),
               dim3(kLanes, kRowsPerBlock), 0, stream>>>(grad.const_data_ptr<scalar_t>(), grad_left.mutable_data_ptr<scalar_t>(),
                         grad_right.mutable_data_ptr<scalar_t>(), static_cast<uint32_t>(rows), D,
                         W, grad_channels, channel_offset, cuda::IntDivider(H),
                         cuda::IntDivider(C));
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CUDA, m) {
  m.impl("concat_volume", TORCH_FN(concat_volume_host<Backend::kCUDA>));
  m.impl("_concat_volume_backward", TORCH_FN(concat_volume_backward_host<Backend::kCUDA>));
}

}  // namespace gwc_ops
