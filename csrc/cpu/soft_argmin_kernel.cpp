// CPU kernels of soft_argmin.  One task per (b, y) image row: the W pixels of the row are
// updated together, kSoftArgminChunk planes at a time (push_chunk, as on the GPU), so the
// strided disparity axis is read in contiguous rows of W values.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "../gwc_math.h"
#include "../soft_argmin_host.h"

namespace gwc_ops {
namespace {

using math::acc_t;

// stats (nullable): [2, B*H*W] log-sum-exp then disparity, in acc_t<scalar_t>.
template <typename scalar_t>
void soft_argmin_forward_kernel(const scalar_t* __restrict__ cost, scalar_t* __restrict__ disp,
                                acc_t<scalar_t>* __restrict__ stats, int64_t B, int64_t D,
                                int64_t H, int64_t W) {
  using acc = acc_t<scalar_t>;
  constexpr int kN = math::kSoftArgminChunk;
  const int64_t plane = H * W;
  const int64_t pixels = B * plane;
  at::parallel_for(0, B * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<math::SoftArgminState<acc>> state(W);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t y = row % H;
      const int64_t b = row / H;
      const scalar_t* c = cost + (b * D * H + y) * W;
      for (auto& s : state) s.init();
      for (int64_t k0 = 0; k0 < D; k0 += kN) {
        const scalar_t* ck = c + k0 * plane;
        const int64_t n = std::min<int64_t>(kN, D - k0);
        for (int64_t x = 0; x < W; ++x) {
          acc v[kN];
          for (int64_t j = 0; j < kN; ++j)
            v[j] = j < n ? acc(ck[j * plane + x]) : acc(-INFINITY);
          state[x].push_chunk(v, acc(k0));
        }
      }
      for (int64_t x = 0; x < W; ++x) {
        const int64_t p = row * W + x;
        const acc d = state[x].disparity();
        disp[p] = static_cast<scalar_t>(d);
        if (stats != nullptr) {
          stats[p] = state[x].logsumexp();
          stats[pixels + p] = d;
        }
      }
    }
  });
}

template <typename scalar_t>
void soft_argmin_backward_kernel(const scalar_t* __restrict__ grad,
                                 const scalar_t* __restrict__ cost,
                                 const acc_t<scalar_t>* __restrict__ stats,
                                 scalar_t* __restrict__ grad_cost, int64_t B, int64_t D,
                                 int64_t H, int64_t W) {
  using acc = acc_t<scalar_t>;
  const int64_t pixels = B * H * W;
  const acc* lse = stats;
  const acc* disp = stats + pixels;
  at::parallel_for(0, B * D * H, 16, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t y = row % H;
      const int64_t k = (row / H) % D;
      const int64_t b = row / (H * D);
      const int64_t pix = (b * H + y) * W;
      const scalar_t* c = cost + row * W;
      scalar_t* gc = grad_cost + row * W;
      for (int64_t x = 0; x < W; ++x)
        gc[x] = static_cast<scalar_t>(math::soft_argmin_grad(
            acc(grad[pix + x]), acc(c[x]), lse[pix + x], disp[pix + x], acc(k)));
    }
  });
}

}  // namespace

template <>
void SoftArgminKernels<Backend::kCPU>::forward(const at::Tensor& cost, at::Tensor& disp,
                                               at::Tensor& stats) {
  const int64_t B = cost.size(0), D = cost.size(1), H = cost.size(2), W = cost.size(3);
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, cost.scalar_type(), "soft_argmin_cpu", [&] {
        soft_argmin_forward_kernel<scalar_t>(
            cost.const_data_ptr<scalar_t>(), disp.mutable_data_ptr<scalar_t>(),
            stats.defined() ? stats.mutable_data_ptr<acc_t<scalar_t>>() : nullptr, B, D, H, W);
      });
}

template <>
void SoftArgminKernels<Backend::kCPU>::backward(const at::Tensor& grad, const at::Tensor& cost,
                                                const at::Tensor& stats, at::Tensor& grad_cost) {
  const int64_t B = cost.size(0), D = cost.size(1), H = cost.size(2), W = cost.size(3);
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, cost.scalar_type(), "soft_argmin_backward_cpu", [&] {
        soft_argmin_backward_kernel<scalar_t>(
            grad.const_data_ptr<scalar_t>(), cost.const_data_ptr<scalar_t>(),
            stats.const_data_ptr<acc_t<scalar_t>>(), grad_cost.mutable_data_ptr<scalar_t>(), B,
            D, H, W);
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CPU, m) {
  register_soft_argmin<Backend::kCPU>(m);
}

}  // namespace gwc_ops
