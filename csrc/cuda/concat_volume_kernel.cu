// CUDA kernels of concat_volume.  The forward is a copy: a block stages a feature row in
// shared memory once and writes its disparities' output rows from there.  The backward
// sums, for each input-gradient element, its D planes in a fixed order (split over the
// warps of a block, then combined): deterministic, no atomics, every gradient element read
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
constexpr int kWarps = 8;          // forward: output rows written at once by a block
constexpr int kMaxXTile = 1024;    // forward: x per block at most
constexpr int kMaxDTile = 64;      // forward: disparities per block at most
constexpr int kVec = 4;            // backward: consecutive x per lane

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

// Forward: a block takes one source row (b, channel, y) of left or right, an x tile and
// a tile of dt disparities.  It stages the row's window in shared memory once (zeros
// outside the image, so the right half's x < d outputs come out 0 by themselves) and its
// warps then write the tile's output rows from it, one warp per row, 32 consecutive x per
// store: every feature element is read from global memory once per tile instead of once
// per disparity, and the index decoding is paid once per block.  (The first version, one
// warp per output row loading its own copy, reached 47-66% of the floor: a short-lived
// warp's load had to return before its only stores.)
//   left half:  out[c][d][x]     = x >= d ? left[c][x] : 0,  window win[i] = left[x0 + i]
//   right half: out[C + c][d][x] = right[c][x - d] (0 for x < d),
//               window win[i] = right[x0 - d0 - dt + i], so x - d is win[x - x0 + dt - dd]
// with d = d0 + dd.
template <typename scalar_t>
__global__ void __launch_bounds__(kLanes* kWarps)
    concat_forward_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                          scalar_t* __restrict__ out, int64_t C, int64_t W, int64_t D, int xt,
                          int dt, int64_t out_channels, int64_t offset,
                          cuda::IntDivider div_dtiles, cuda::IntDivider div_xtiles,
                          cuda::IntDivider div_H, cuda::IntDivider div_2C) {
  extern __shared__ __align__(16) unsigned char smem_raw[];
  scalar_t* win = reinterpret_cast<scalar_t*>(smem_raw);
  // blockIdx.x = (row * xtiles + x tile) * dtiles + d tile, row = (b * 2C + ch) * H + y
  const uint32_t rx = div_dtiles.div(blockIdx.x);
  const uint32_t row = div_xtiles.div(rx);
  const uint32_t q1 = div_H.div(row), b = div_2C.div(q1);
  const int64_t H = div_H.divisor;
  const int64_t d0 = int64_t(blockIdx.x - rx * div_dtiles.divisor) * dt;
  const int64_t x0 = int64_t(rx - row * div_xtiles.divisor) * xt;
  const int64_t y = row - q1 * div_H.divisor;
  const int64_t ch = q1 - b * div_2C.divisor;
  const bool is_left = ch < C;
  const scalar_t* src = (is_left ? left : right) + ((b * C + (is_left ? ch : ch - C)) * H + y) * W;
  const int64_t xs = is_left ? x0 : x0 - d0 - dt;  // the window's first x
  const int tid = threadIdx.y * kLanes + threadIdx.x;
  for (int i = tid; i < xt + dt; i += kLanes * kWarps) {
    const int64_t xi = xs + i;
    win[i] = xi >= 0 && xi < W ? src[xi] : scalar_t(0);
  }
  __syncthreads();

  const int dn = static_cast<int>(std::min<int64_t>(dt, D - d0));
  const int xn = static_cast<int>(std::min<int64_t>(xt, W - x0));
  scalar_t* o = out + (((b * out_channels + offset + ch) * D + d0) * H + y) * W + x0;
  for (int dd = threadIdx.y; dd < dn; dd += kWarps) {
    const int64_t d = d0 + dd;
    scalar_t* od = o + dd * H * W;
    if (is_left) {
#pragma unroll 4
      for (int i = threadIdx.x; i < xn; i += kLanes) od[i] = x0 + i >= d ? win[i] : scalar_t(0);
    } else {
      const scalar_t* w = win + dt - dd;
#pragma unroll 4
      for (int i = threadIdx.x; i < xn; i += kLanes) od[i] = w[i];
    }
  }
}

// Backward: a block takes kXB consecutive x of one row (b * C + c) * H + y of both input
// gradients; its kSplit warps sum interleaved subsets of the D planes (warp k: d = k,
// k + kSplit, ...), each lane four consecutive x, and the partial sums are added in a fixed
// order through shared memory: deterministic, no atomics, and kSplit times the loads in
// flight of a thread per x (the first version, a thread summing all D planes of its x, had
// too few threads at GwcNet's 12-channel size to keep the memory busy).
//   grad_left[x]  = sum_{d <= x} grad[c][d][x]
//   grad_right[x] = sum_{x + d < W} grad[C + c][d][x + d]
constexpr int kSplit = 8;
constexpr int kXB = kLanes * kVec;

template <typename scalar_t>
__global__ void __launch_bounds__(kLanes* kSplit)
    concat_backward_kernel(const scalar_t* __restrict__ grad, scalar_t* __restrict__ grad_left,
                           scalar_t* __restrict__ grad_right, int64_t D, int64_t W,
                           int64_t grad_channels, int64_t offset, cuda::IntDivider div_xblocks,
                           cuda::IntDivider div_H, cuda::IntDivider div_C) {
  using acc = acc_t<scalar_t>;
  __shared__ acc part[2][kSplit][kXB];  // [left, right][warp][x]
  // blockIdx.x = row * xblocks + x block, row = (b * C + c) * H + y
  const uint32_t row = div_xblocks.div(blockIdx.x);
  const int64_t xb = int64_t(blockIdx.x - row * div_xblocks.divisor) * kXB;
  const uint32_t q1 = div_H.div(row), q2 = div_C.div(q1);
  const int64_t H = div_H.divisor, C = div_C.divisor;
  const int64_t y = row - q1 * div_H.divisor;
  const int64_t c = q1 - q2 * div_C.divisor;
  const int64_t b = q2;
  const int64_t plane = H * W;
  const scalar_t* gl = grad + ((b * grad_channels + offset + c) * D * H + y) * W;
  const scalar_t* gr = grad + ((b * grad_channels + offset + C + c) * D * H + y) * W;
  const int lane = threadIdx.x, k = threadIdx.y;
  const int64_t x = xb + kVec * lane;
  acc sl[kVec], sr[kVec];
#pragma unroll
  for (int j = 0; j < kVec; ++j) sl[j] = sr[j] = acc(0);
  if (x < W) {
    const int64_t nl = std::min(D, x + kVec);  // planes with d <= x + j for some j
    const int64_t nr = std::min(D, W - x);     // planes with x + j + d < W for some j
#pragma unroll 2
    for (int64_t d = k; d < nl; d += kSplit) {
      bool valid[kVec];
#pragma unroll
      for (int j = 0; j < kVec; ++j) valid[j] = x + j >= d && x + j < W;
      scalar_t v[kVec];
      load4_masked(gl + d * plane + x, valid, v);
#pragma unroll
      for (int j = 0; j < kVec; ++j) sl[j] += acc(v[j]);
    }
#pragma unroll 2
    for (int64_t d = k; d < nr; d += kSplit) {
      const scalar_t* p = gr + d * plane + x + d;
#pragma unroll
      for (int j = 0; j < kVec; ++j)
        if (x + j + d < W) sr[j] += acc(p[j]);
    }
  }
#pragma unroll
  for (int j = 0; j < kVec; ++j) {
    part[0][k][kVec * lane + j] = sl[j];
    part[1][k][kVec * lane + j] = sr[j];
  }
  __syncthreads();
  // Thread t adds the kSplit partial sums of x = xb + t % kXB of gradient t / kXB, in order.
  static_assert(kLanes * kSplit == 2 * kXB, "one output element per thread");
  const int t = k * kLanes + lane;
  const int side = t / kXB, i = t % kXB;
  if (xb + i < W) {
    acc sum = part[side][0][i];
#pragma unroll
    for (int w = 1; w < kSplit; ++w) sum += part[side][w][i];
    (side == 0 ? grad_left : grad_right)[int64_t(row) * W + xb + i] = static_cast<scalar_t>(sum);
  }
}

}  // namespace

template <>
void VolumeKernels<Backend::kCUDA>::concat_volume_into(
    const at::Tensor& l, const at::Tensor& r, int64_t max_disp, at::Tensor& out,
    int64_t channel_offset) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (l.numel() == 0) return;
  // x tile: the row rounded up to whole warps, at most kMaxXTile; d tile: at most kMaxDTile.
  const int64_t xt = std::min<int64_t>(cuda::ceil_div(W, kLanes) * kLanes, kMaxXTile);
  const int64_t dt = std::min<int64_t>(max_disp, kMaxDTile);
  const int64_t xtiles = cuda::ceil_div(W, xt), dtiles = cuda::ceil_div(max_disp, dt);
  const int64_t blocks = B * 2 * C * H * xtiles * dtiles;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "concat_volume: B * 2C * H * ceil(W / ", xt,
              ") * ceil(max_disp / ", dt, ") = ", blocks,
              " exceeds the CUDA kernel's 32-bit tile index");
  const int64_t out_channels = out.size(1);
  c10::cuda::CUDAGuard guard(l.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "concat_volume_cuda", [&] {
        const size_t smem = (xt + dt) * sizeof(scalar_t);  // at most 8.5 KB
        concat_forward_kernel<scalar_t>
            <<<static_cast<unsigned>(blocks), dim3(kLanes, kWarps), smem, stream>>>(
                l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
                out.mutable_data_ptr<scalar_t>(), C, W, max_disp, static_cast<int>(xt),
                static_cast<int>(dt), out_channels, channel_offset, cuda::IntDivider(dtiles),
                cuda::IntDivider(xtiles), cuda::IntDivider(H), cuda::IntDivider(2 * C));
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
  const int64_t xblocks = cuda::ceil_div(W, kXB);
  const int64_t blocks = B * C * H * xblocks;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "concat_volume_backward: B * C * H * ceil(W / ", kXB,
              ") = ", blocks, " exceeds the CUDA grid limit of 2^31 - 1");
  const int64_t grad_channels = grad.size(1), D = grad.size(2);
  c10::cuda::CUDAGuard guard(grad.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, grad.scalar_type(), "concat_volume_backward_cuda", [&] {
        concat_backward_kernel<scalar_t>
            <<<static_cast<unsigned>(blocks), dim3(kLanes, kSplit), 0, stream>>>(
                grad.const_data_ptr<scalar_t>(), grad_left.mutable_data_ptr<scalar_t>(),
                grad_right.mutable_data_ptr<scalar_t>(), D, W, grad_channels, channel_offset,
                cuda::IntDivider(xblocks), cuda::IntDivider(H), cuda::IntDivider(C));
        C10_CUDA_KERNEL_LAUNCH_CHECK();
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CUDA, m) {
  m.impl("concat_volume", TORCH_FN(concat_volume_host<Backend::kCUDA>));
  m.impl("_concat_volume_backward", TORCH_FN(concat_volume_backward_host<Backend::kCUDA>));
}

}  // namespace gwc_ops
