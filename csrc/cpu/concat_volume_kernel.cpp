// CPU kernels of concat_volume.  The forward is a pure copy: one task per output row
// (b, channel, d, y).  The backward sums the D planes of each half into one row per
// (b, c, y) task, so each gradient element has one writer and a fixed summation order.
// The volume may be a channel slice of a larger [B, Ctot, D, H, W] buffer (cost_volume).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../gwc_math.h"
#include "../volume_host.h"

namespace gwc_ops {
namespace {

using math::acc_t;

constexpr int64_t kConcatGrainRows = 64;

// Channel ch of the volume goes to channel offset + ch of out, which has out_channels.
template <typename scalar_t>
void concat_forward(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                    scalar_t* __restrict__ out, int64_t B, int64_t C, int64_t H, int64_t W,
                    int64_t D, int64_t out_channels, int64_t offset) {
  at::parallel_for(0, B * 2 * C * D * H, kConcatGrainRows, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t y = row % H;
      const int64_t d = (row / H) % D;
      const int64_t ch = (row / (H * D)) % (2 * C);
      const int64_t b = row / (H * D * 2 * C);
      scalar_t* o = out + (((b * out_channels + offset + ch) * D + d) * H + y) * W;
      const int64_t x0 = math::first_valid_x(d, W);
      std::fill(o, o + x0, scalar_t(0));
      if (ch < C) {
        const scalar_t* l = left + ((b * C + ch) * H + y) * W;
        std::copy(l + x0, l + W, o + x0);
      } else {
        const scalar_t* r = right + ((b * C + ch - C) * H + y) * W;
        std::copy(r, r + (W - x0), o + x0);  // out[x] = right[x - d]
      }
    }
  });
}

// The volume's channel ch is channel offset + ch of grad, which has grad_channels.
template <typename scalar_t>
void concat_backward(const scalar_t* __restrict__ grad, scalar_t* __restrict__ grad_left,
                     scalar_t* __restrict__ grad_right, int64_t B, int64_t C, int64_t H,
                     int64_t W, int64_t D, int64_t grad_channels, int64_t offset) {
  using acc = acc_t<scalar_t>;
  const int64_t planes = std::min(D, W);
  const int64_t plane = H * W;
  at::parallel_for(0, B * C * H, 1, [&](int64_t begin, int64_t end) {
    std::vector<acc> sl(W), sr(W);
    for (int64_t task = begin; task < end; ++task) {
      const int64_t y = task % H;
      const int64_t c = (task / H) % C;
      const int64_t b = task / (H * C);
      std::fill(sl.begin(), sl.end(), acc(0));
      std::fill(sr.begin(), sr.end(), acc(0));
      const scalar_t* gl = grad + (((b * grad_channels + offset + c) * D) * H + y) * W;
      const scalar_t* gr = grad + (((b * grad_channels + offset + C + c) * D) * H + y) * W;
      for (int64_t d = 0; d < planes; ++d) {
        const scalar_t* gld = gl + d * plane;
        const scalar_t* grd = gr + d * plane;
        for (int64_t x = d; x < W; ++x) {
          sl[x] += acc(gld[x]);
          sr[x - d] += acc(grd[x]);
        }
      }
      scalar_t* ol = grad_left + ((b * C + c) * H + y) * W;
      scalar_t* orr = grad_right + ((b * C + c) * H + y) * W;
      for (int64_t x = 0; x < W; ++x) {
        ol[x] = static_cast<scalar_t>(sl[x]);
        orr[x] = static_cast<scalar_t>(sr[x]);
      }
    }
  });
}

}  // namespace

template <>
void VolumeKernels<Backend::kCPU>::concat_volume_into(const at::Tensor& l, const at::Tensor& r,
                                                      int64_t max_disp, at::Tensor& out,
                                                      int64_t channel_offset) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (l.numel() == 0) return;
  const int64_t out_channels = out.size(1);
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "concat_volume_cpu", [&] {
        concat_forward<scalar_t>(l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
                                 out.mutable_data_ptr<scalar_t>(), B, C, H, W, max_disp,
                                 out_channels, channel_offset);
      });
}

template <>
void VolumeKernels<Backend::kCPU>::concat_volume_backward_from(const at::Tensor& grad,
                                                               int64_t channel_offset,
                                                               at::Tensor& grad_left,
                                                               at::Tensor& grad_right) {
  const int64_t B = grad_left.size(0), C = grad_left.size(1), H = grad_left.size(2),
                W = grad_left.size(3);
  if (grad_left.numel() == 0) return;
  const int64_t grad_channels = grad.size(1), D = grad.size(2);
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, grad.scalar_type(), "concat_volume_backward_cpu", [&] {
        concat_backward<scalar_t>(grad.const_data_ptr<scalar_t>(),
                                  grad_left.mutable_data_ptr<scalar_t>(),
                                  grad_right.mutable_data_ptr<scalar_t>(), B, C, H, W, D,
                                  grad_channels, channel_offset);
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CPU, m) {
  register_concat_volume<Backend::kCPU>(m);
  // cost_volume: gwc_volume's kernels, then these (volume_host.h).
  register_cost_volume<Backend::kCPU>(m);
}

}  // namespace gwc_ops
