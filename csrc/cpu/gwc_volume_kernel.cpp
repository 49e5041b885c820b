// CPU kernels of gwc_volume: one task per (batch, group, image row), so every output
// element is written by exactly one thread in a fixed order (results do not depend on the
// thread count) and a task's left/right rows (C/G x W values each) stay in L1 while all
// disparities are computed from them.  The volume may be a channel slice of a larger
// [B, Ctot, D, H, W] buffer (cost_volume writes it next to the concatenation volume).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>
#include <vector>

#include "../gwc_math.h"
#include "../macros.h"
#include "../volume_host.h"

namespace gwc_ops {
namespace {

using math::acc_t;

// Rows handled per parallel task chunk: each row costs about C/G * D * W multiply-adds.
constexpr int64_t kGwcGrainRows = 4;

// Output pixels computed together: their sums stay in registers across the channel loop,
// so each multiply-add costs two loads and no store.
constexpr int64_t kBlock = 16;

// out[j] = scale * sum_c l[c * stride + j] * r[c * stride + j], j < N
template <typename scalar_t, int64_t N>
inline void correlate_block(const scalar_t* __restrict__ l, const scalar_t* __restrict__ r,
                            scalar_t* __restrict__ out, int64_t channels, int64_t stride,
                            acc_t<scalar_t> scale) {
  acc_t<scalar_t> sum[N] = {};
  for (int64_t c = 0; c < channels; ++c, l += stride, r += stride)
    for (int64_t j = 0; j < N; ++j) sum[j] += acc_t<scalar_t>(l[j]) * acc_t<scalar_t>(r[j]);
  for (int64_t j = 0; j < N; ++j) out[j] = static_cast<scalar_t>(sum[j] * scale);
}

// A task's C/G feature rows lie H*W apart in the input; rows a power of two apart fall into
// one L1 set and evict each other, so each task first packs them into a dense buffer.
template <typename scalar_t>
inline void pack_rows(const scalar_t* src, scalar_t* dst, int64_t rows, int64_t stride,
                      int64_t width) {
  for (int64_t c = 0; c < rows; ++c) std::copy(src + c * stride, src + c * stride + width, dst + c * width);
}

// Tasks [begin, end) of the forward: one task per (b, g, y) row.  Group g goes to channel
// offset + g of out, which has out_channels channels.
template <typename scalar_t>
GWC_CPU_MULTIVERSION void gwc_forward_tasks(const scalar_t* __restrict__ left,
                                            const scalar_t* __restrict__ right,
                                            scalar_t* __restrict__ out, int64_t C, int64_t H,
                                            int64_t W, int64_t D, int64_t G,
                                            int64_t out_channels, int64_t offset,
                                            int64_t begin, int64_t end) {
  using acc = acc_t<scalar_t>;
  const int64_t cpg = C / G;
  const int64_t plane = H * W;
  const acc scale = acc(1) / acc(cpg);
  std::vector<scalar_t> lbuf(cpg * W), rbuf(cpg * W);
  for (int64_t task = begin; task < end; ++task) {
    const int64_t y = task % H;
    const int64_t bg = task / H;  // b * G + g
    const int64_t b = bg / G;
    const int64_t g = bg % G;
    const int64_t feat = ((b * C + g * cpg) * H + y) * W;
    pack_rows(left + feat, lbuf.data(), cpg, plane, W);
    pack_rows(right + feat, rbuf.data(), cpg, plane, W);
    const scalar_t* l = lbuf.data();
    const scalar_t* r = rbuf.data();
    scalar_t* o = out + (((b * out_channels + offset + g) * D) * H + y) * W;
    for (int64_t d = 0; d < D; ++d, o += plane) {
      const int64_t x0 = math::first_valid_x(d, W);
      std::fill(o, o + x0, scalar_t(0));
      int64_t x = x0;
      for (; x + kBlock <= W; x += kBlock)
        correlate_block<scalar_t, kBlock>(l + x, r + x - d, o + x, cpg, W, scale);
      for (; x < W; ++x) correlate_block<scalar_t, 1>(l + x, r + x - d, o + x, cpg, W, scale);
    }
  }
}

// grad_left[c, x]  = 1/cpg * sum_{d <= x} grad[d, x] * right[c, x - d]
// grad_right[c, x] = 1/cpg * sum_{x + d < W} grad[d, x + d] * left[c, x + d]
// A task owns the C/G channels of one group at one row for both gradients: no atomics.
// grad[d] of group g is channel offset + g of grad, which has grad_channels channels.
template <typename scalar_t>
GWC_CPU_MULTIVERSION void gwc_backward_tasks(const scalar_t* __restrict__ grad,
                                             const scalar_t* __restrict__ left,
                                             const scalar_t* __restrict__ right,
                                             scalar_t* __restrict__ grad_left,
                                             scalar_t* __restrict__ grad_right, int64_t C,
                                             int64_t H, int64_t W, int64_t D, int64_t G,
                                             int64_t grad_channels, int64_t offset,
                                             int64_t begin, int64_t end) {
  using acc = acc_t<scalar_t>;
  const int64_t cpg = C / G;
  const int64_t plane = H * W;
  const acc scale = acc(1) / acc(cpg);
  const int64_t planes = std::min(D, W);  // planes d >= W hold no valid pixel
  std::vector<acc> gl(cpg * W), gr(cpg * W), go(W);
  std::vector<scalar_t> lbuf(cpg * W), rbuf(cpg * W);
  for (int64_t task = begin; task < end; ++task) {
    const int64_t y = task % H;
    const int64_t bg = task / H;
    const int64_t b = bg / G;
    const int64_t g = bg % G;
    const int64_t feat = ((b * C + g * cpg) * H + y) * W;
    pack_rows(left + feat, lbuf.data(), cpg, plane, W);
    pack_rows(right + feat, rbuf.data(), cpg, plane, W);
    std::fill(gl.begin(), gl.end(), acc(0));
    std::fill(gr.begin(), gr.end(), acc(0));
    const scalar_t* grow = grad + (((b * grad_channels + offset + g) * D) * H + y) * W;
    for (int64_t d = 0; d < planes; ++d) {
      const scalar_t* gd = grow + d * plane;
      acc* __restrict__ gs = go.data();
      for (int64_t x = d; x < W; ++x) gs[x] = acc(gd[x]) * scale;
      for (int64_t c = 0; c < cpg; ++c) {
        const scalar_t* lc = lbuf.data() + c * W;
        const scalar_t* rc = rbuf.data() + c * W;
        acc* __restrict__ glc = gl.data() + c * W;
        acc* __restrict__ grc = gr.data() + c * W;
        for (int64_t x = d; x < W; ++x) {
          glc[x] += gs[x] * acc(rc[x - d]);
          grc[x - d] += gs[x] * acc(lc[x]);
        }
      }
    }
    for (int64_t c = 0; c < cpg; ++c) {
      scalar_t* gl_out = grad_left + feat + c * plane;
      scalar_t* gr_out = grad_right + feat + c * plane;
      for (int64_t x = 0; x < W; ++x) {
        gl_out[x] = static_cast<scalar_t>(gl[c * W + x]);
        gr_out[x] = static_cast<scalar_t>(gr[c * W + x]);
      }
    }
  }
}

}  // namespace

template <>
void VolumeKernels<Backend::kCPU>::gwc_volume_into(const at::Tensor& l, const at::Tensor& r,
                                                   int64_t max_disp, int64_t num_groups,
                                                   at::Tensor& out, int64_t channel_offset) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (B * H * W == 0) return;
  const int64_t out_channels = out.size(1);
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_cpu", [&] {
        const auto* lp = l.const_data_ptr<scalar_t>();
        const auto* rp = r.const_data_ptr<scalar_t>();
        auto* op = out.mutable_data_ptr<scalar_t>();
        at::parallel_for(0, B * num_groups * H, kGwcGrainRows, [&](int64_t begin, int64_t end) {
          gwc_forward_tasks<scalar_t>(lp, rp, op, C, H, W, max_disp, num_groups, out_channels,
                                      channel_offset, begin, end);
        });
      });
}

template <>
void VolumeKernels<Backend::kCPU>::gwc_volume_backward_from(
    const at::Tensor& grad, int64_t channel_offset, const at::Tensor& l, const at::Tensor& r,
    int64_t max_disp, int64_t num_groups, at::Tensor& grad_left, at::Tensor& grad_right) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  if (l.numel() == 0) return;
  const int64_t grad_channels = grad.size(1);
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cpu", [&] {
        const auto* gp = grad.const_data_ptr<scalar_t>();
        const auto* lp = l.const_data_ptr<scalar_t>();
        const auto* rp = r.const_data_ptr<scalar_t>();
        auto* glp = grad_left.mutable_data_ptr<scalar_t>();
        auto* grp = grad_right.mutable_data_ptr<scalar_t>();
        at::parallel_for(0, B * num_groups * H, kGwcGrainRows, [&](int64_t begin, int64_t end) {
          gwc_backward_tasks<scalar_t>(gp, lp, rp, glp, grp, C, H, W, max_disp, num_groups,
                                       grad_channels, channel_offset, begin, end);
        });
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CPU, m) {
  register_gwc_volume<Backend::kCPU>(m);
}

}  // namespace gwc_ops
