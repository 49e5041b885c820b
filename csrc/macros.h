// Portable qualifiers for code shared between the CPU (g++) and CUDA (nvcc) kernels.
#pragma once

#if defined(__CUDACC__) || defined(__HIPCC__)
#define GWC_HD __host__ __device__ __forceinline__
#else
#define GWC_HD inline
#endif

// CPU hot loops get a second, AVX2+FMA build chosen at load time by the CPU's features
// (GCC function multi-versioning), so the wheel stays runnable on any x86-64.
#if defined(__x86_64__) && defined(__linux__) && defined(__GNUC__) && !defined(__clang__) && \
    !defined(__CUDACC__)
#define GWC_CPU_MULTIVERSION __attribute__((target_clones("arch=haswell", "default")))
#else
#define GWC_CPU_MULTIVERSION
#endif

// Full unrolling of a short fixed-trip loop in shared code, spelled for each compiler (the
// CUDA spelling is an unknown pragma to g++): register arrays indexed by the loop counter
// stay in registers only when the loop is unrolled.
#if defined(__CUDACC__) || defined(__HIPCC__)
#define GWC_UNROLL _Pragma("unroll")
#else
#define GWC_UNROLL _Pragma("GCC unroll 16")
#endif
