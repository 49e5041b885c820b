// Host side of soft_argmin, shared by the CPU and CUDA registrations: checks, layout and
// allocation of the disparity, the statistics the backward reads and the cost gradient.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include <tuple>

#include "backend.h"
#include "checks.h"

namespace gwc_ops {

// Kernel launchers, defined by csrc/cpu/ and csrc/cuda/soft_argmin_kernel.* (which set the
// device and stream).  Tensors are contiguous and non-empty.
template <Backend B>
struct SoftArgminKernels {
  // cost [B, D, H, W] -> disp [B, H, W]; stats [2, B, H, W] (log-sum-exp, disparity, in the
  // accumulation type) or undefined when not wanted.
  static void forward(const at::Tensor& cost, at::Tensor& disp, at::Tensor& stats);
  // grad [B, H, W], stats as above -> grad_cost [B, D, H, W].
  static void backward(const at::Tensor& grad, const at::Tensor& cost, const at::Tensor& stats,
                       at::Tensor& grad_cost);
};

template <Backend B>
std::tuple<at::Tensor, at::Tensor> soft_argmin_with_stats_host(const at::Tensor& cost,
                                                                bool with_stats) {
  checks::check_cost("soft_argmin", cost);
  check_backend<B>("soft_argmin", cost);
  const auto c = cost.contiguous();
  const int64_t batch = c.size(0), H = c.size(2), W = c.size(3);
  auto disp = at::empty({batch, H, W}, c.options());
  auto stats = with_stats ? at::empty({2, batch, H, W},
                                      c.options().dtype(
                                          checks::soft_argmin_stats_dtype(c.scalar_type())))
                          : at::Tensor();
  if (disp.numel() > 0) SoftArgminKernels<B>::forward(c, disp, stats);
  return {disp, stats};
}

template <Backend B>
at::Tensor soft_argmin_host(const at::Tensor& cost) {
  return std::get<0>(soft_argmin_with_stats_host<B>(cost, /*with_stats=*/false));
}

template <Backend B>
std::tuple<at::Tensor, at::Tensor> soft_argmin_forward_host(const at::Tensor& cost) {
  return soft_argmin_with_stats_host<B>(cost, /*with_stats=*/true);
}

template <Backend B>
at::Tensor soft_argmin_backward_host(const at::Tensor& grad, const at::Tensor& cost,
                                     const at::Tensor& stats) {
  checks::check_soft_argmin_backward(grad, cost, stats);
  check_backend<B>("soft_argmin_backward", cost);
  const auto c = cost.contiguous();
  auto grad_cost = at::empty_like(c);
  if (grad_cost.numel() > 0)
    SoftArgminKernels<B>::backward(grad.contiguous(), c, stats.contiguous(), grad_cost);
  return grad_cost;
}

// The registrations of one backend (each backend's file calls this in its TORCH_LIBRARY_IMPL).
template <Backend B>
void register_soft_argmin(torch::Library& m) {
  m.impl("soft_argmin", TORCH_FN(soft_argmin_host<B>));
  m.impl("_soft_argmin_forward", TORCH_FN(soft_argmin_forward_host<B>));
  m.impl("_soft_argmin_backward", TORCH_FN(soft_argmin_backward_host<B>));
}

}  // namespace gwc_ops
