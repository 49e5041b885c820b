// An experiment, not part of the library (issue 3): the bandwidth ceilings of the concat
// kernels, built as a separate extension by concat_ceilings.py and timed beside the
// library's concat_volume forward and backward.  read_ceiling reads a buffer once (16-byte
// loads, kU in flight per thread, every warp access 512 contiguous bytes) and write_ceiling
// writes one (16-byte streaming stores): what a kernel as short as these ops, moving the
// same bytes one way, can reach on the card.  On an H200 (2026-12-21) a write of the bf16
// forward's 70.8 MB at Scene Flow's shape took 25.5 us under --l2 paid, 67% of the floor
// that the copy bandwidth (read plus write) sets, and a read of the backward's 71 MB 19.8 us.
#include <torch/extension.h>

#include "../../csrc/cuda/cuda_utils.cuh"

namespace {

using gwc_ops::cuda::load16_nc;
constexpr int kThreads = 256;

// Over a flat buffer of n16 16-byte vectors, vector index block * 256 * kU + u * 256 +
// thread.  The read XOR-folds its words into one float per thread, so that no load is dead.

template <int kU>
__global__ void __launch_bounds__(kThreads)
    read_kernel(const uint4* __restrict__ src, float* __restrict__ sink, int64_t n16) {
  const int64_t base = int64_t(blockIdx.x) * kThreads * kU + threadIdx.x;
  uint4 w[kU];
#pragma unroll
  for (int u = 0; u < kU; ++u)
    w[u] = base + u * kThreads < n16 ? load16_nc(src + base + u * kThreads) : make_uint4(0, 0, 0, 0);
  uint32_t acc = 0;
#pragma unroll
  for (int u = 0; u < kU; ++u) acc ^= w[u].x ^ w[u].y ^ w[u].z ^ w[u].w;
  sink[int64_t(blockIdx.x) * kThreads + threadIdx.x] = __uint_as_float(acc);
}

template <int kU>
__global__ void __launch_bounds__(kThreads) write_kernel(uint4* __restrict__ dst, int64_t n16) {
  const int64_t base = int64_t(blockIdx.x) * kThreads * kU + threadIdx.x;
#pragma unroll
  for (int u = 0; u < kU; ++u)
    if (base + u * kThreads < n16) __stcs(dst + base + u * kThreads, make_uint4(0, 0, 0, 0));
}

void read_ceiling(const torch::Tensor& src, torch::Tensor sink, int64_t u) {
  const int64_t n16 = src.numel() * src.element_size() / 16;
  auto stream = c10::cuda::getCurrentCUDAStream();
  auto go = [&](auto kernel, int ku) {
    const int64_t blocks = gwc_ops::cuda::ceil_div(n16, kThreads * ku);
    TORCH_CHECK(sink.numel() >= blocks * kThreads, "sink too small");
    kernel<<<blocks, kThreads, 0, stream>>>(reinterpret_cast<const uint4*>(src.data_ptr()),
                                            sink.data_ptr<float>(), n16);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  };
  if (u == 4) return go(read_kernel<4>, 4);
  if (u == 8) return go(read_kernel<8>, 8);
  if (u == 16) return go(read_kernel<16>, 16);
  TORCH_CHECK(false, "u 4, 8 or 16");
}

void write_ceiling(torch::Tensor dst, int64_t u) {
  const int64_t n16 = dst.numel() * dst.element_size() / 16;
  auto stream = c10::cuda::getCurrentCUDAStream();
  auto go = [&](auto kernel, int ku) {
    kernel<<<gwc_ops::cuda::ceil_div(n16, kThreads * ku), kThreads, 0, stream>>>(
        reinterpret_cast<uint4*>(dst.data_ptr()), n16);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  };
  if (u == 4) return go(write_kernel<4>, 4);
  if (u == 8) return go(write_kernel<8>, 8);
  if (u == 16) return go(write_kernel<16>, 16);
  TORCH_CHECK(false, "u 4, 8 or 16");
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("read_ceiling", &read_ceiling);
  m.def("write_ceiling", &write_ceiling);
}
