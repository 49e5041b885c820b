// Host side of gwc_volume, concat_volume and cost_volume, shared by the CPU and CUDA
// registrations: checks, layout, allocation.  The kernels write into (and read gradients
// from) a channel slice of a [B, Ctot, D, H, W] volume, so that cost_volume builds
// GwcNet-gc's combined volume with the same kernels and no torch.cat.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include <tuple>

#include "backend.h"
#include "checks.h"

namespace gwc_ops {

// Kernel launchers, defined by csrc/cpu/ and csrc/cuda/{gwc,concat}_volume_kernel.* (which
// set the device and stream).  Tensors are contiguous and checked; out / grad channels
// [channel_offset, channel_offset + n) are the op's.
template <Backend B>
struct VolumeKernels {
  // left, right: [B, C, H, W]; n = num_groups.
  static void gwc_volume_into(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                              int64_t num_groups, at::Tensor& out, int64_t channel_offset);
  // grad_left, grad_right: [B, C, H, W], written.
  static void gwc_volume_backward_from(const at::Tensor& grad, int64_t channel_offset,
                                       const at::Tensor& left, const at::Tensor& right,
                                       int64_t max_disp, int64_t num_groups,
                                       at::Tensor& grad_left, at::Tensor& grad_right);
  // left, right: [B, Cc, H, W]; n = 2 Cc.
  static void concat_volume_into(const at::Tensor& left, const at::Tensor& right,
                                 int64_t max_disp, at::Tensor& out, int64_t channel_offset);
  // grad_left, grad_right: [B, Cc, H, W], written; Cc and D come from their shapes and grad's.
  static void concat_volume_backward_from(const at::Tensor& grad, int64_t channel_offset,
                                          at::Tensor& grad_left, at::Tensor& grad_right);
};

template <Backend B>
at::Tensor gwc_volume_host(const at::Tensor& left, const at::Tensor& right, int64_t max_disp,
                           int64_t num_groups) {
  checks::check_gwc_volume(left, right, max_disp, num_groups);
  check_backend<B>("gwc_volume", left);
  const auto l = left.contiguous();
  const auto r = right.contiguous();
  auto out = at::empty({l.size(0), num_groups, max_disp, l.size(2), l.size(3)}, l.options());
  VolumeKernels<B>::gwc_volume_into(l, r, max_disp, num_groups, out, 0);
  return out;
}

template <Backend B>
std::tuple<at::Tensor, at::Tensor> gwc_volume_backward_host(const at::Tensor& grad,
                                                            const at::Tensor& left,
                                                            const at::Tensor& right,
                                                            int64_t max_disp,
                                                            int64_t num_groups) {
  checks::check_gwc_volume_backward(grad, left, right, max_disp, num_groups);
  check_backend<B>("gwc_volume_backward", left);
  const auto l = left.contiguous();
  const auto r = right.contiguous();
  auto grad_left = at::empty_like(l);
  auto grad_right = at::empty_like(r);
  VolumeKernels<B>::gwc_volume_backward_from(grad.contiguous(), 0, l, r, max_disp, num_groups,
                                             grad_left, grad_right);
  return {grad_left, grad_right};
}

template <Backend B>
at::Tensor concat_volume_host(const at::Tensor& left, const at::Tensor& right,
                              int64_t max_disp) {
  checks::check_concat_volume(left, right, max_disp);
  check_backend<B>("concat_volume", left);
  const auto l = left.contiguous();
  const auto r = right.contiguous();
  auto out = at::empty({l.size(0), 2 * l.size(1), max_disp, l.size(2), l.size(3)}, l.options());
  VolumeKernels<B>::concat_volume_into(l, r, max_disp, out, 0);
  return out;
}

// [B, Cc, H, W] gradients of the concatenation half in channels [offset, offset + 2 Cc) of grad.
template <Backend B>
std::tuple<at::Tensor, at::Tensor> concat_half_backward(const at::Tensor& grad, int64_t concat,
                                                        int64_t channel_offset) {
  auto grad_left = at::empty({grad.size(0), concat, grad.size(3), grad.size(4)}, grad.options());
  auto grad_right = at::empty_like(grad_left);
  VolumeKernels<B>::concat_volume_backward_from(grad, channel_offset, grad_left, grad_right);
  return {grad_left, grad_right};
}

template <Backend B>
std::tuple<at::Tensor, at::Tensor> concat_volume_backward_host(const at::Tensor& grad) {
  checks::check_concat_volume_backward(grad);
  check_backend<B>("concat_volume_backward", grad);
  const auto g = grad.contiguous();
  return concat_half_backward<B>(g, g.size(1) / 2, 0);
}

template <Backend B>
at::Tensor cost_volume_host(const at::Tensor& gwc_left, const at::Tensor& gwc_right,
                            const at::Tensor& concat_left, const at::Tensor& concat_right,
                            int64_t max_disp, int64_t num_groups) {
  checks::check_cost_volume(gwc_left, gwc_right, concat_left, concat_right, max_disp,
                            num_groups);
  check_backend<B>("cost_volume", gwc_left);
  const auto gl = gwc_left.contiguous();
  const auto gr = gwc_right.contiguous();
  const auto cl = concat_left.contiguous();
  const auto cr = concat_right.contiguous();
  auto out = at::empty(
      {gl.size(0), num_groups + 2 * cl.size(1), max_disp, gl.size(2), gl.size(3)}, gl.options());
  VolumeKernels<B>::gwc_volume_into(gl, gr, max_disp, num_groups, out, 0);
  VolumeKernels<B>::concat_volume_into(cl, cr, max_disp, out, num_groups);
  return out;
}

template <Backend B>
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> cost_volume_backward_host(
    const at::Tensor& grad, const at::Tensor& gwc_left, const at::Tensor& gwc_right,
    int64_t max_disp, int64_t num_groups) {
  checks::check_cost_volume_backward(grad, gwc_left, gwc_right, max_disp, num_groups);
  check_backend<B>("cost_volume_backward", gwc_left);
  const auto g = grad.contiguous();
  const auto l = gwc_left.contiguous();
  const auto r = gwc_right.contiguous();
  auto grad_gwc_left = at::empty_like(l);
  auto grad_gwc_right = at::empty_like(r);
  VolumeKernels<B>::gwc_volume_backward_from(g, 0, l, r, max_disp, num_groups, grad_gwc_left,
                                             grad_gwc_right);
  auto [grad_concat_left, grad_concat_right] =
      concat_half_backward<B>(g, (g.size(1) - num_groups) / 2, num_groups);
  return {grad_gwc_left, grad_gwc_right, grad_concat_left, grad_concat_right};
}

// The registrations of one backend (each backend's file calls these in its
// TORCH_LIBRARY_IMPL: gwc_volume's kernel file the first, concat_volume's the other two,
// cost_volume's kernels being gwc_volume's and then concat_volume's).
template <Backend B>
void register_gwc_volume(torch::Library& m) {
  m.impl("gwc_volume", TORCH_FN(gwc_volume_host<B>));
  m.impl("_gwc_volume_backward", TORCH_FN(gwc_volume_backward_host<B>));
}

template <Backend B>
void register_concat_volume(torch::Library& m) {
  m.impl("concat_volume", TORCH_FN(concat_volume_host<B>));
  m.impl("_concat_volume_backward", TORCH_FN(concat_volume_backward_host<B>));
}

template <Backend B>
void register_cost_volume(torch::Library& m) {
  m.impl("cost_volume", TORCH_FN(cost_volume_host<B>));
  m.impl("_cost_volume_backward", TORCH_FN(cost_volume_backward_host<B>));
}

}  // namespace gwc_ops
