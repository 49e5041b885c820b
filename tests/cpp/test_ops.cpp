// C++ test of the libtorch build: every op called through the dispatcher (and the C++ API
// of ops.h), forward values against a direct loop, and a backward pass through the
// Autograd-key registration.
#include <torch/torch.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>

#include <gwc_ops/ops.h>

namespace {

int failures = 0;

void expect(bool ok, const char* what) {
  std::printf("%s: %s\n", ok ? "ok  " : "FAIL", what);
  if (!ok) ++failures;
}

// out[b, g, d, y, x] by the definition, one element at a time.
torch::Tensor gwc_loop(const torch::Tensor& l, const torch::Tensor& r, int64_t D, int64_t G) {
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3), cpg = C / G;
  auto out = torch::zeros({B, G, D, H, W}, l.options());
  auto la = l.accessor<double, 4>(), ra = r.accessor<double, 4>();
  auto oa = out.accessor<double, 5>();
  for (int64_t b = 0; b < B; ++b)
    for (int64_t g = 0; g < G; ++g)
      for (int64_t d = 0; d < D; ++d)
        for (int64_t y = 0; y < H; ++y)
          for (int64_t x = d; x < W; ++x) {
            double s = 0;
            for (int64_t c = g * cpg; c < (g + 1) * cpg; ++c) s += la[b][c][y][x] * ra[b][c][y][x - d];
            oa[b][g][d][y][x] = s / cpg;
          }
  return out;
}

}  // namespace

int main() {
  torch::manual_seed(0);
  const auto opts = torch::TensorOptions().dtype(torch::kFloat64);
  auto left = torch::randn({2, 6, 3, 7}, opts).requires_grad_();
  auto right = torch::randn({2, 6, 3, 7}, opts).requires_grad_();

  // Through the dispatcher by name, as any C++ caller without our header would.
  auto op = c10::Dispatcher::singleton().findSchemaOrThrow("gwc_ops::gwc_volume", "");
  auto gwc = op.typed<torch::Tensor(const torch::Tensor&, const torch::Tensor&, int64_t, int64_t)>()
                 .call(left, right, 9, 3);
  expect(gwc.sizes() == torch::IntArrayRef({2, 3, 9, 3, 7}), "gwc_volume shape");
  expect(torch::allclose(gwc, gwc_loop(left.detach(), right.detach(), 9, 3), 1e-12, 1e-12),
         "gwc_volume values match the definition");

  auto cat = gwc_ops::concat_volume(left, right, 4);
  expect(torch::equal(cat.index({torch::indexing::Slice(), torch::indexing::Slice(0, 6), 2,
                                 torch::indexing::Slice(), torch::indexing::Slice(2)}),
                      left.detach().index({"...", torch::indexing::Slice(2)})),
         "concat_volume left half");
  expect(torch::equal(cat.index({torch::indexing::Slice(), torch::indexing::Slice(6), 2,
                                 torch::indexing::Slice(), torch::indexing::Slice(2)}),
                      right.detach().index({"...", torch::indexing::Slice(torch::indexing::None, -2)})),
         "concat_volume right half");

  auto cost = torch::randn({2, 5, 3, 4}, opts).requires_grad_();
  auto disp = gwc_ops::soft_argmin(cost);
  auto expected = (torch::softmax(cost.detach(), 1) *
                   torch::arange(5, opts).view({1, 5, 1, 1})).sum(1);
  expect(torch::allclose(disp, expected, 1e-12, 1e-12), "soft_argmin values");

  // Backward through the C++ autograd registration, against the same formulas in ATen.
  (gwc.sum() + cat.pow(2).sum() + disp.sum()).backward();
  auto l2 = left.detach().clone().requires_grad_();
  auto r2 = right.detach().clone().requires_grad_();
  auto c2 = cost.detach().clone().requires_grad_();
  auto ref_gwc = torch::zeros({2, 3, 9, 3, 7}, opts);
  for (int64_t d = 0; d < 7; ++d) {
    using torch::indexing::Slice;
    auto prod = l2.index({"...", Slice(d)}) * r2.index({"...", Slice(torch::indexing::None, 7 - d)});
    ref_gwc.index_put_({Slice(), Slice(), d, Slice(), Slice(d)}, prod.view({2, 3, 2, 3, 7 - d}).mean(2));
  }
  auto ref_cat = torch::zeros({2, 12, 4, 3, 7}, opts);
  for (int64_t d = 0; d < 4; ++d) {
    using torch::indexing::Slice;
    ref_cat.index_put_({Slice(), Slice(0, 6), d, Slice(), Slice(d)}, l2.index({"...", Slice(d)}));
    ref_cat.index_put_({Slice(), Slice(6), d, Slice(), Slice(d)},
                       r2.index({"...", Slice(torch::indexing::None, 7 - d)}));
  }
  auto ref_disp = (torch::softmax(c2, 1) * torch::arange(5, opts).view({1, 5, 1, 1})).sum(1);
  (ref_gwc.sum() + ref_cat.pow(2).sum() + ref_disp.sum()).backward();
  expect(torch::allclose(left.grad(), l2.grad(), 1e-10, 1e-12), "grad of left");
  expect(torch::allclose(right.grad(), r2.grad(), 1e-10, 1e-12), "grad of right");
  expect(torch::allclose(cost.grad(), c2.grad(), 1e-10, 1e-12), "grad of cost");

  // The one-pass combined volume and the fused head, through the C++ API.
  auto both = gwc_ops::cost_volume(left.detach(), right.detach(), left.detach(), right.detach(), 4, 3);
  expect(torch::equal(both, torch::cat({gwc_ops::gwc_volume(left.detach(), right.detach(), 4, 3),
                                        gwc_ops::concat_volume(left.detach(), right.detach(), 4)},
                                       1)),
         "cost_volume equals gwc_volume and concat_volume concatenated");
  auto low = torch::randn({2, 1, 3, 2, 4}, opts).requires_grad_();
  auto head = gwc_ops::upsample_soft_argmin(low, 12, {5, 9});
  auto up = torch::nn::functional::interpolate(
      low.detach(), torch::nn::functional::InterpolateFuncOptions()
                        .size(std::vector<int64_t>{12, 5, 9})
                        .mode(torch::kTrilinear)
                        .align_corners(false));
  auto ref_head = (torch::softmax(up.squeeze(1), 1) * torch::arange(12, opts).view({1, 12, 1, 1})).sum(1);
  expect(torch::allclose(head, ref_head, 1e-12, 1e-12), "upsample_soft_argmin values");
  head.sum().backward();
  expect(low.grad().sizes() == low.sizes(), "upsample_soft_argmin gradient has the cost's shape");

  bool threw = false;
  try {
    gwc_ops::gwc_volume(left, right, 4, 4);
  } catch (const c10::Error& e) {
    threw = std::string(e.what()).find("divisible by num_groups") != std::string::npos;
  }
  expect(threw, "bad num_groups raises a clear error");

  std::printf("%d failed\n", failures);
  return failures == 0 ? EXIT_SUCCESS : EXIT_FAILURE;
}
