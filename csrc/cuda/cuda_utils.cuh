// Helpers shared by the CUDA kernels: launch checks, four-wide loads and stores, and
// asynchronous global-to-shared copies.
#pragma once

#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <cuda_runtime.h>

#include <cstdint>
#include <initializer_list>
#include <type_traits>

namespace gwc_ops {
namespace cuda {

__host__ __device__ constexpr int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }

// Division of 32-bit indices n < 2^31 by a divisor fixed at launch, as a multiply-high and
// a shift (the round-up method of Granlund and Montgomery): a 64-bit `/` or `%` is a call
// of a ~100-instruction routine on the GPU, which in the index decoding of a tile loop
// costs more than the tile's arithmetic.
struct IntDivider {
  uint32_t divisor = 1, multiplier = 0, shift = 0;

  IntDivider() = default;
  explicit IntDivider(int64_t d) : divisor(static_cast<uint32_t>(d)) {
    TORCH_CHECK(d >= 1 && d <= (int64_t(1) << 31), "IntDivider: divisor ", d, " out of range");
    while (shift < 32 && (uint64_t(1) << shift) < d) ++shift;
    multiplier = static_cast<uint32_t>(((uint64_t(1) << 32) * ((uint64_t(1) << shift) - d)) / d + 1);
  }
  __device__ __forceinline__ uint32_t div(uint32_t n) const {
    return (__umulhi(n, multiplier) + n) >> shift;
  }
};

// Whether rows of `width` elements of `elem_bytes` each, starting at every one of `bases`,
// all begin at multiples of `elems` elements in bytes, so that they can be read and written
// `elems` at a time with aligned vector accesses.
inline bool rows_aligned(int64_t width, int64_t elems, int64_t elem_bytes,
                         std::initializer_list<const void*> bases) {
  if (width % elems != 0) return false;
  for (const void* p : bases)
    if (reinterpret_cast<uintptr_t>(p) % (elems * elem_bytes) != 0) return false;
  return true;
}

// Lets `kernel` take `bytes` of dynamic shared memory: above the 48 KB default a kernel
// must opt in.
template <typename Kernel>
void allow_dynamic_smem(Kernel kernel, size_t bytes) {
  if (bytes > 48 * 1024)
    C10_CUDA_CHECK(cudaFuncSetAttribute(kernel, cudaFuncAttributeMaxDynamicSharedMemorySize,
                                        static_cast<int>(bytes)));
}

// The 16 bytes at p, 16-byte aligned global memory that the kernel does not write, by one
// ld.global.nc.v4.  Unlike a plain vector load, nvcc does not split it into one load per
// element when its elements are used at shifted positions (ptxas may still leave out the
// words that are not used).
__device__ __forceinline__ uint4 load16_nc(const void* p) {
  uint4 r;
  asm("ld.global.nc.v4.u32 {%0, %1, %2, %3}, [%4];"
      : "=r"(r.x), "=r"(r.y), "=r"(r.z), "=r"(r.w)
      : "l"(p));
  return r;
}

// Four consecutive elements, aligned so that one 16-byte (8 for half types) store writes them.
template <typename T>
struct alignas(4 * sizeof(T)) Vec4 {
  T v[4];
};

// *p = v with st.global.cs (evict-first) stores of 16 bytes (or one of 8), for outputs
// written once and far larger than L2; V is a vector type of 8 or 16k bytes, p aligned to it.
template <typename V>
__device__ __forceinline__ void store_streaming(V* p, const V& v) {
  if constexpr (sizeof(V) % 16 == 0) {
#pragma unroll
    for (int k = 0; k < int(sizeof(V) / 16); ++k)
      __stcs(reinterpret_cast<uint4*>(p) + k, reinterpret_cast<const uint4*>(&v)[k]);
  } else {
    static_assert(sizeof(V) == 8, "store_streaming: a vector of 8 or 16k bytes");
    __stcs(reinterpret_cast<uint2*>(p), *reinterpret_cast<const uint2*>(&v));
  }
}

// *p = v, with store_streaming where kStreaming, else a plain vector store.
template <bool kStreaming, typename V>
__device__ __forceinline__ void store_vec(V* p, const V& v) {
  if constexpr (kStreaming) {
    store_streaming(p, v);
  } else {
    *p = v;
  }
}

// Stores vals[0..4) at p[0..4) with one vector store; p is aligned for Vec4<T>.  With
// kStreaming the store is st.global.cs (evict-first), for outputs written once and far
// larger than L2, whose lines then drain faster (bench/NOTES.md).
template <typename T, bool kStreaming = false>
__device__ __forceinline__ void store4_aligned(T* p, const T (&vals)[4]) {
  Vec4<T> v;
#pragma unroll
  for (int j = 0; j < 4; ++j) v.v[j] = vals[j];
  store_vec<kStreaming>(reinterpret_cast<Vec4<T>*>(p), v);
}

// Stores vals[0..4) at p[0..4) for the elements with x + j < width; one vector store when
// all four are in the row and p is aligned for it.
template <typename T>
__device__ __forceinline__ void store4(T* p, const T (&vals)[4], int64_t x, int64_t width) {
  if (x + 3 < width && (reinterpret_cast<uintptr_t>(p) % sizeof(Vec4<T>)) == 0) {
    store4_aligned(p, vals);
  } else {
#pragma unroll
    for (int j = 0; j < 4; ++j)
      if (x + j < width) p[j] = vals[j];
  }
}

// Element k (0: the lower half, 1: the upper) of the two bfloat16 packed in w, as float.
// Its 16 bits are the float's upper half, so this is one shift or one mask; converting
// the element itself takes a byte permute and a shift for the upper one, instructions that
// count in kernels bound by their issue (the bf16 gwc_volume backward).
__device__ __forceinline__ float bf16_in_word(uint32_t w, int k) {
  return __uint_as_float(k == 0 ? w << 16 : w & 0xffff0000u);
}

// Four consecutive values at p (shared or global), aligned for Vec4<T>, converted to A.
template <typename T, typename A>
__device__ __forceinline__ void load4(const T* p, A (&out)[4]) {
  if constexpr (std::is_same_v<T, c10::BFloat16> && std::is_same_v<A, float>) {
    const uint2 v = *reinterpret_cast<const uint2*>(p);
#pragma unroll
    for (int j = 0; j < 4; ++j) out[j] = bf16_in_word(j < 2 ? v.x : v.y, j % 2);
  } else {
    const Vec4<T> v = *reinterpret_cast<const Vec4<T>*>(p);
#pragma unroll
    for (int j = 0; j < 4; ++j) out[j] = static_cast<A>(v.v[j]);
  }
}

// An unsigned type of each copy width, for the plain-copy path of cp_async.
template <int kBytes>
struct CopyWord;
template <>
struct CopyWord<2> {
  using type = unsigned short;
};
template <>
struct CopyWord<4> {
  using type = unsigned int;
};
template <>
struct CopyWord<8> {
  using type = uint2;
};
template <>
struct CopyWord<16> {
  using type = uint4;
};

// kBytes bytes from global src to shared dst, or zeros when !valid (src is then not read).
// From sm_80 on this is an asynchronous copy (cp.async, completed by cp_async_wait);
// before sm_80, and for copies under the 4-byte minimum of cp.async, a plain load and
// store.  kBytes is 2, 4, 8 or 16 and both addresses are aligned to it.
template <int kBytes>
__device__ __forceinline__ void cp_async(void* dst, const void* src, bool valid) {
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
  if constexpr (kBytes >= 4) {
    const unsigned s = static_cast<unsigned>(__cvta_generic_to_shared(dst));
    asm volatile("cp.async.ca.shared.global [%0], [%1], %2, %3;\n" ::"r"(s), "l"(src),
                 "n"(kBytes), "r"(valid ? kBytes : 0));
    return;
  }
#endif
  using Word = typename CopyWord<kBytes>::type;
  *reinterpret_cast<Word*>(dst) = valid ? *reinterpret_cast<const Word*>(src) : Word{};
}

// Closes the group of cp_async copies issued since the last commit.
__device__ __forceinline__ void cp_async_commit() {
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
  asm volatile("cp.async.commit_group;\n" ::);
#endif
}

// Waits until at most kPending of this thread's committed groups are still in flight.
template <int kPending>
__device__ __forceinline__ void cp_async_wait() {
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
  asm volatile("cp.async.wait_group %0;\n" ::"n"(kPending));
#endif
}

}  // namespace cuda
}  // namespace gwc_ops
