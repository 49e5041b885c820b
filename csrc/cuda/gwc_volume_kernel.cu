// CUDA kernels of gwc_volume.
//
// Both kernels are register-tiled on 4 consecutive pixels per thread, so that one aligned
// 4-wide shared-memory load of staged features serves up to 32 multiply-adds.
// - Forward: a persistent grid walks tiles of kXT = 128 consecutive pixels p = y * W + x of
//   one (b, g) plane (a tile may span rows) by kDB = 48 disparities; a block of 32 x 6
//   threads takes a tile, each thread 4 pixels by kDPT = 8 disparities (32 sums in
//   registers), the channels streaming through a 4-slot ring of cp.async stages.
// - Backward: a block of 32 x 4 threads per (b, g, y) row and 128-pixel x tile computes
//   both input gradients; each thread owns 4 x by 2 channels of a chunk of kCC = 8 and
//   walks all disparities in steps of kDPT, the steps' output-gradient tiles streaming
//   through a 2-slot ring.
// Features are staged with zeros outside the image, which makes every x < d term vanish;
// the x < d outputs are set to exactly 0.  No atomics: each output element has one writer
// and a fixed summation order, so results are deterministic.  The volume may be a channel
// slice of a larger [B, Ctot, D, H, W] buffer (cost_volume).
#include <ATen/Dispatch.h>
#include <ATen/core/Tensor.h>
#include <torch/library.h>

#include <algorithm>
#include <type_traits>

#include "../gwc_math.h"
#include "../volume_host.h"
#include "cuda_utils.cuh"

namespace gwc_ops {
namespace {

using math::acc_t;

constexpr int kVec = 4;            // consecutive x per thread
constexpr int kTX = 32;            // threads along x
constexpr int kXT = kVec * kTX;    // pixels per tile: of a plane (forward), of a row (backward)
constexpr int kDPT = 8;            // disparities per thread (a multiple of kVec: alignment)
constexpr int kWin = kDPT + kVec;  // feature window a thread reads per channel
constexpr int kCC = 8;             // channels staged per step

// ---------------------------------------------------------------------------------------
// Forward.  A persistent grid (a few blocks per SM) walks the tiles: kXT consecutive pixels
// p = y * W + x of one (b, g) plane, kDB disparities.  A tile may span rows: output (d, p)
// with x >= d needs right[y][x - d], the flat right[p - d] of the same row, and the outputs
// with x < d, whose flat window reaches into the row above, are set to 0.  So every tile
// but a plane's last is full: tiles of one row left a partial tile at the end of every row
// when W is not a multiple of kXT (W = 240: 112 pixels), and a partial tile costs nearly
// as much as a full one (bench/NOTES.md).  A tile is computed in stages of kCC channels;
// the stages' feature runs stream into a ring of kStages shared-memory buffers with
// asynchronous copies issued kStages - 1 stages ahead, across tile boundaries, so the load
// latency hides behind the arithmetic and the stores of earlier tiles.  Runs are
// staged in scalar_t, zero outside the plane, in copies of kE elements: kE *
// sizeof(scalar_t) = 16 bytes where H * W and the pointers allow, else one element.  Group
// g is channel offset + g of out, which has out_channels channels.
constexpr int kTD = 6;
constexpr int kDB = kTD * kDPT;  // disparities per tile
constexpr int kThreadsF = kTX * kTD;
constexpr int kRW = kDB + kXT;   // staged right values per channel: p0 - d0 - kDB + [0, kRW)
constexpr int kStages = 4;
constexpr int kStageElems = kCC * (kXT + kRW);
// Staged windows start at multiples of 16 elements (p0, d0 and kDB are), so a copy of
// kE | 16 elements never straddles p = 0, nor p = H * W when kE | H * W.
static_assert(kXT % 16 == 0 && kDB % 16 == 0, "tile origins must be 16-element aligned");

// Half types also get a float copy of the current stage (see kConvertOnce).
size_t forward_smem_bytes(size_t elem_size) {
  return kStages * kStageElems * elem_size + (elem_size == 2 ? kStageElems * sizeof(float) : 0);
}
static_assert(kStageElems % 4 == 0 && kStages * kStageElems * 2 % 16 == 0,
              "4-element conversion steps of the stages of half types");

// Blocks per SM the register budget is set for (double accumulators need twice the
// registers): 4 gives the float kernel 80 registers, and was faster than 3, 5 or 6
// (bench/NOTES.md).  GWC_FWD_BLOCKS_PER_SM overrides it, for benchmarking.
#ifndef GWC_FWD_BLOCKS_PER_SM
#define GWC_FWD_BLOCKS_PER_SM 4
#endif
template <typename scalar_t>
constexpr int kForwardBlocksPerSM = sizeof(acc_t<scalar_t>) > 4 ? 2 : GWC_FWD_BLOCKS_PER_SM;

template <typename scalar_t, int kE>
__global__ void __launch_bounds__(kThreadsF, kForwardBlocksPerSM<scalar_t>)
    gwc_forward_kernel(const scalar_t* __restrict__ left, const scalar_t* __restrict__ right,
                       scalar_t* __restrict__ out, int64_t C, int64_t H, int64_t W, int64_t D,
                       int64_t cpg, acc_t<scalar_t> scale, int64_t out_channels, int64_t offset,
                       uint32_t tiles, cuda::IntDivider div_chunks, cuda::IntDivider div_dtiles,
                       cuda::IntDivider div_ptiles, cuda::IntDivider div_W, cuda::IntDivider div_G) {
  using acc = acc_t<scalar_t>;
  // Half types: each stage, once landed, is converted to float in shared memory once, so
  // that the multiply-adds read floats: converting at each use costs 16 conversions per
  // 32 multiply-adds, and the bf16 kernel is bound by instruction issue.
  constexpr bool kConvertOnce = sizeof(scalar_t) == 2;
  using staged_t = std::conditional_t<kConvertOnce, float, scalar_t>;
  extern __shared__ __align__(32) unsigned char smem_raw[];
  scalar_t* ring = reinterpret_cast<scalar_t*>(smem_raw);
  float* converted = reinterpret_cast<float*>(ring + kStages * kStageElems);

  const int tx = threadIdx.x, td = threadIdx.y;
  const int tid = td * kTX + tx;
  const int64_t plane = H * W;
  const uint32_t chunks = div_chunks.divisor;
  const uint32_t my_tiles = (tiles - blockIdx.x + gridDim.x - 1) / gridDim.x;
  const uint32_t stages = my_tiles * chunks;

  // Stage s of this block: tile blockIdx.x + (s / chunks) * gridDim.x, channel chunk
  // s % chunks.  Tiles are numbered ((b * G + g) * ptiles + pixel tile) * dtiles + disparity
  // tile.  32-bit indices (the host checks the sizes) and dividers.
  struct Tile {
    int64_t b, g, p0, d0;
  };
  auto tile_at = [&](uint32_t t) {
    const uint32_t pt = div_dtiles.div(t);
    const uint32_t bg = div_ptiles.div(pt);
    const uint32_t b = div_G.div(bg);
    return Tile{b, bg - b * div_G.divisor, int64_t(pt - bg * div_ptiles.divisor) * kXT,
                int64_t(t - pt * div_dtiles.divisor) * kDB};
  };
  auto tile_of = [&](uint32_t s) { return tile_at(blockIdx.x + div_chunks.div(s) * gridDim.x); };

  // Starts the copies of stage s into its ring slot (flat pixel indices of the planes):
  //   ls[c][i] = left[c0 + c][p0 + i],  rs[c][i] = right[c0 + c][p0 - d0 - kDB + i].
  auto issue = [&](uint32_t s) {
    if (s >= stages) return;
    const Tile t = tile_of(s);
    const int64_t c0 = int64_t(s - div_chunks.div(s) * chunks) * kCC;
    const int64_t feat = (t.b * C + t.g * cpg) * plane;  // the group's first plane
    scalar_t* ls = ring + (s % kStages) * kStageElems;
    scalar_t* rs = ls + kCC * kXT;
    // Fixed trip counts (the last one guarded) keep the copies straight-line code.  The
    // bounds tests are on i, against plane - p0 and plane - pr0 (32 bits: the host checks).
    const int64_t pr0 = t.p0 - t.d0 - kDB;  // the right window's first p
    const int cn = static_cast<int>(cpg - c0 < kCC ? cpg - c0 : kCC);
    const int lmax = static_cast<int>(plane - t.p0 < kXT ? plane - t.p0 : kXT);
    const int rmin = static_cast<int>(pr0 >= 0 ? 0 : -pr0 < kRW ? -pr0 : kRW);
    const int rmax = static_cast<int>(plane - pr0 < kRW ? plane - pr0 : kRW);
    const scalar_t* lsrc = left + feat + c0 * plane + t.p0;
    const scalar_t* rsrc = right + feat + c0 * plane + pr0;
    constexpr int kBytes = kE * sizeof(scalar_t);
    constexpr int kLeftChunks = kCC * kXT / kE, kRightChunks = kCC * kRW / kE;
#pragma unroll
    for (int q = 0; q < cuda::ceil_div(kLeftChunks, kThreadsF); ++q) {
      const int k = tid + q * kThreadsF;
      if (kLeftChunks % kThreadsF != 0 && k >= kLeftChunks) break;
      const int c = k / (kXT / kE), i = k % (kXT / kE) * kE;
      const bool valid = c < cn && i < lmax;
      cuda::cp_async<kBytes>(ls + c * kXT + i, valid ? lsrc + c * plane + i : left, valid);
    }
#pragma unroll
    for (int q = 0; q < cuda::ceil_div(kRightChunks, kThreadsF); ++q) {
      const int k = tid + q * kThreadsF;
      if (kRightChunks % kThreadsF != 0 && k >= kRightChunks) break;
      const int c = k / (kRW / kE), i = k % (kRW / kE) * kE;
      const bool valid = c < cn && i >= rmin && i < rmax;
      cuda::cp_async<kBytes>(rs + c * kRW + i, valid ? rsrc + c * plane + i : right, valid);
    }
  };

  // Thread window in rs: right[p + j - d] for d = d0 + td*kDPT + i is rs[c][base + kDPT + j - i].
  const int base = kVec * tx + kDB - kDPT * (td + 1);
#pragma unroll
  for (int p = 0; p < kStages - 1; ++p) {
    issue(p);
    cuda::cp_async_commit();
  }
  // One tile, its channel chunks as consecutive stages, per trip.  (As one loop over the
  // stages, with the sums written and reset after a tile's last chunk, the bf16 kernel's
  // SASS moved all 32 sums between registers twice per stage.)
  uint32_t s = 0;
  for (uint32_t k = 0; k < my_tiles; ++k) {
    acc sum[kDPT][kVec];
#pragma unroll
    for (int i = 0; i < kDPT; ++i)
#pragma unroll
      for (int j = 0; j < kVec; ++j) sum[i][j] = acc(0);
    for (int64_t c0 = 0; c0 < cpg; c0 += kCC, ++s) {
      cuda::cp_async_wait<kStages - 2>();  // this thread's copies of stage s have landed
      __syncthreads();  // everyone's have, and everyone is done with stage s - 1's slot
      issue(s + kStages - 1);  // into stage s - 1's slot
      cuda::cp_async_commit();  // (an empty group past the end keeps the wait count right)

      const staged_t* ls;
      if constexpr (kConvertOnce) {
        const scalar_t* slot = ring + (s % kStages) * kStageElems;
        for (int e = 4 * tid; e < kStageElems; e += 4 * kThreadsF) {
          float f[4];
          cuda::load4(slot + e, f);
          *reinterpret_cast<float4*>(converted + e) = make_float4(f[0], f[1], f[2], f[3]);
        }
        __syncthreads();  // the float stage is complete; the next stage's first barrier
                          // keeps it until every thread is done with it
        ls = converted;
      } else {
        ls = ring + (s % kStages) * kStageElems;
      }
      const staged_t* rs = ls + kCC * kXT;
      const int cn = static_cast<int>(cpg - c0 < kCC ? cpg - c0 : kCC);
#pragma unroll 2
      for (int c = 0; c < cn; ++c) {
        acc l[kVec], w[kWin];
        cuda::load4(ls + c * kXT + kVec * tx, l);
#pragma unroll
        for (int q = 0; q < kWin / kVec; ++q) {
          acc t[kVec];
          cuda::load4(rs + c * kRW + base + kVec * q, t);
#pragma unroll
          for (int j = 0; j < kVec; ++j) w[kVec * q + j] = t[j];
        }
#pragma unroll
        for (int i = 0; i < kDPT; ++i)
#pragma unroll
          for (int j = 0; j < kVec; ++j) sum[i][j] += l[j] * w[kDPT + j - i];
      }
    }

    // Write the tile's disparities.  32-bit p, x and d (the host checks the sizes) and one
    // output pointer stepped a plane per disparity: a 64-bit index recomputed for every
    // store costs more instructions than the tile's multiply-adds.
    const Tile t = tile_at(blockIdx.x + k * gridDim.x);
    const int p = static_cast<int>(t.p0) + kVec * tx;
    const int d_first = static_cast<int>(t.d0) + kDPT * td;
    // The columns of the thread's pixels; they may run on into the next row (rows, for
    // W < kVec).
    const int W32 = static_cast<int>(div_W.divisor);
    int x[kVec];
    x[0] = p - static_cast<int>(div_W.div(p)) * W32;
#pragma unroll
    for (int j = 1; j < kVec; ++j) x[j] = x[j - 1] + 1 == W32 ? 0 : x[j - 1] + 1;
    scalar_t* o = out + ((t.b * out_channels + offset + t.g) * D + d_first) * plane + p;
    // One aligned vector store per disparity where the four p are in the plane and every
    // disparity's vector is aligned (then all are: they are whole planes apart).
    const bool vec = p + kVec <= plane && (reinterpret_cast<uintptr_t>(o) |
                                       static_cast<uintptr_t>(plane * sizeof(scalar_t))) %
                                              sizeof(cuda::Vec4<scalar_t>) ==
                                          0;
    // A warp whose threads all store kDPT whole vectors with no x < d element (x[0] + kVec
    // - 1 < W: no wrap) takes the short path, without the per-element tests, which are
    // about a third of a tile's instructions in the bf16 kernel.  A warp is
    // one td, so its disparities are common; most warps of a row's interior qualify.
    const bool interior = vec && d_first + kDPT <= D && x[0] + kVec <= W32 &&
                          x[0] >= d_first + kDPT - 1;
    if (__all_sync(0xffffffffu, interior)) {
#pragma unroll
      for (int i = 0; i < kDPT; ++i) {
        scalar_t v[kVec];
#pragma unroll
        for (int j = 0; j < kVec; ++j) v[j] = static_cast<scalar_t>(sum[i][j] * scale);
        // Streaming stores: the volume is written once and is several times L2.
        cuda::store4_aligned<scalar_t, true>(o, v);
        o += plane;
      }
    } else if (p < plane && d_first < D) {
      const int n = static_cast<int>(D - d_first < kDPT ? D - d_first : kDPT);
#pragma unroll
      for (int i = 0; i < kDPT; ++i) {
        if (i < n) {
          scalar_t v[kVec];
#pragma unroll
          for (int j = 0; j < kVec; ++j)
            v[j] = x[j] >= d_first + i ? static_cast<scalar_t>(sum[i][j] * scale) : scalar_t(0);
          if (vec)
            cuda::store4_aligned<scalar_t, true>(o, v);
          else
            cuda::store4(o, v, p, plane);
        }
        o += plane;
      }
    }
  }
  cuda::cp_async_wait<0>();  // no copy may outlive the block
}

// Launches the forward for one element type and copy width on a grid of as many blocks
// as fit on the GPU at once (fewer for small volumes).
template <typename scalar_t, int kE>
void launch_forward(const at::Tensor& l, const at::Tensor& r, at::Tensor& out, int64_t max_disp,
                    int64_t num_groups, int64_t channel_offset, cudaStream_t stream) {
  using acc = acc_t<scalar_t>;
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  const int64_t ptiles = cuda::ceil_div(H * W, kXT), dtiles = cuda::ceil_div(max_disp, kDB);
  const int64_t tiles = B * num_groups * ptiles * dtiles;
  const int64_t cpg = C / num_groups;
  const int64_t chunks = cuda::ceil_div(cpg, kCC);
  TORCH_CHECK(tiles * chunks < (int64_t(1) << 31), "gwc_volume: B * num_groups * ceil(H * W / ",
              kXT, ") * ceil(max_disp / ", kDB, ") * ceil(C / num_groups / ", kCC, ") = ",
              tiles * chunks, " stages exceed the CUDA kernel's 32-bit stage index");
  TORCH_CHECK(H * W < (int64_t(1) << 31) - kXT && max_disp < (int64_t(1) << 30),
              "gwc_volume: H * W = ", H * W, " must be under 2^31 - ", kXT, " and max_disp ",
              max_disp, " under 2^30 for the CUDA kernel's 32-bit pixel index and d");
  const size_t smem = forward_smem_bytes(sizeof(scalar_t));
  auto kernel = gwc_forward_kernel<scalar_t, kE>;
  cuda::allow_dynamic_smem(kernel, smem);
  int per_sm = 0, sms = 0;
  C10_CUDA_CHECK(cudaOccupancyMaxActiveBlocksPerMultiprocessor(&per_sm, kernel, kThreadsF, smem));
  C10_CUDA_CHECK(cudaDeviceGetAttribute(&sms, cudaDevAttrMultiProcessorCount, l.device().index()));
  const int64_t blocks = std::min<int64_t>(tiles, int64_t(std::max(per_sm, 1)) * sms);
  kernel<<<static_cast<unsigned>(blocks), dim3(kTX, kTD), smem, stream>>>(
      l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(), out.mutable_data_ptr<scalar_t>(),
      C, H, W, max_disp, cpg, acc(1) / acc(cpg), out.size(1), channel_offset,
      static_cast<uint32_t>(tiles), cuda::IntDivider(chunks), cuda::IntDivider(dtiles),
      cuda::IntDivider(ptiles), cuda::IntDivider(W), cuda::IntDivider(num_groups));
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

// ---------------------------------------------------------------------------------------
// Backward.  Block: one (b, g, y) row and one x tile of kXT pixels; it loops over the
// group's channels in chunks of kCC (kTC thread rows of kCPT channels each) and, for each
// chunk, over the disparities in steps of kDPT.
//   grad_left[c][x]  = scale * sum_d go[d][x] * right[c][x - d]      (x >= d)
//   grad_right[c][x] = scale * sum_d go[d][x + d] * left[c][x + d]   (x + d < W)
// The steps' go tiles stream through a ring of kStagesB shared-memory slots, copied
// asynchronously kStagesB - 1 steps ahead, so that no step waits on its loads (a prefetch
// into registers instead costs half the occupancy).  A chunk's feature rows are copied with
// its first step.  go of group g is channel offset + g of grad, which has grad_channels
// channels.
// The rows of go shifted by d that grad_right reads are copied an element at a time, except
// for 2-byte types on the vector path: cp.async has no 2-byte copy, so element copies would
// be plain loads and stores, and each step would wait on global memory before its
// arithmetic.  These types copy row dl + dd from x0 + dl in whole 16-byte vectors instead
// (kShiftVec) and read it dd elements on (load4_at).
constexpr int kTC = 4;
constexpr int kCPT = kCC / kTC;
constexpr int kThreadsB = kTX * kTC;
static_assert(kThreadsB == kXT, "the shifted go rows are copied one column per thread");
// Ring depth of the backward; GWC_BWD_STAGES overrides it, for benchmarking.
#ifndef GWC_BWD_STAGES
#define GWC_BWD_STAGES 2
#endif
constexpr int kStagesB = GWC_BWD_STAGES;
static_assert(kStagesB >= 2, "the backward ring needs two slots to overlap copies and compute");
template <typename scalar_t, int kE>
constexpr bool kShiftVec = sizeof(scalar_t) == 2 && kE > 1;
// Row stride of gh: kShiftVec rows hold kXT + kE elements, so that a row's reads at offsets
// dd + [0, kXT) with dd < kDPT = kE stay in it.
template <typename scalar_t, int kE>
constexpr int kGhStride = kShiftVec<scalar_t, kE> ? kXT + kE : kXT;
// One ring slot: gs and gh below.
template <typename scalar_t, int kE>
constexpr int kGoElems = kDPT * (kXT + kGhStride<scalar_t, kE>);

// Shared memory of the backward, in elements: the feature rows and the ring.
template <typename scalar_t, int kE>
int64_t backward_smem_elems(int64_t span) {
  return 2 * kCC * span + kStagesB * kGoElems<scalar_t, kE>;
}

// The four elements p[off + j], j < 4, of a 2-byte type, converted to A.  p is 8-byte
// aligned shared memory and off in [0, 8), a constant once the caller's loop is unrolled:
// one or two aligned 8-byte loads, then for bfloat16 one instruction per element from the
// word that holds it (cuda::bf16_in_word), for half a byte permute per word for odd off.
template <typename T, typename A>
__device__ __forceinline__ void load4_at(const T* p, int off, A (&out)[kVec]) {
  static_assert(sizeof(T) == 2 && sizeof(cuda::Vec4<T>) == sizeof(uint2), "a 2-byte type");
  const int s = off % 4;
  const uint2* q = reinterpret_cast<const uint2*>(p) + off / 4;
  const uint2 a = q[0], b = s == 0 ? make_uint2(0, 0) : q[1];
  const uint32_t w[4] = {a.x, a.y, b.x, b.y};
  if constexpr (std::is_same_v<T, c10::BFloat16> && std::is_same_v<A, float>) {
#pragma unroll
    for (int j = 0; j < kVec; ++j) out[j] = cuda::bf16_in_word(w[(s + j) / 2], (s + j) % 2);
  } else {
    uint32_t r[2];
#pragma unroll
    for (int k = 0; k < 2; ++k)
      r[k] = s % 2 == 0 ? w[s / 2 + k] : __byte_perm(w[s / 2 + k], w[s / 2 + k + 1], 0x5432);
    const cuda::Vec4<T> v = __builtin_bit_cast(cuda::Vec4<T>, make_uint2(r[0], r[1]));
#pragma unroll
    for (int j = 0; j < kVec; ++j) out[j] = static_cast<A>(v.v[j]);
  }
}

// Blocks per SM the backward's register budget is set for: 8 (64 registers) fills an SM
// with 128-thread blocks, as the shared memory allows.
#ifndef GWC_BWD_BLOCKS_PER_SM
#define GWC_BWD_BLOCKS_PER_SM 8
#endif
template <typename scalar_t>
constexpr int kBackwardBlocksPerSM = sizeof(acc_t<scalar_t>) > 4 ? 4 : GWC_BWD_BLOCKS_PER_SM;

template <typename scalar_t, int kE>
__global__ void __launch_bounds__(kThreadsB, kBackwardBlocksPerSM<scalar_t>)
    gwc_backward_kernel(const scalar_t* __restrict__ grad, const scalar_t* __restrict__ left,
                        const scalar_t* __restrict__ right, scalar_t* __restrict__ grad_left,
                        scalar_t* __restrict__ grad_right, int64_t C, int64_t H, int64_t W,
                        int64_t D, int64_t G, int64_t cpg, int planes, int span,
                        acc_t<scalar_t> scale, int64_t grad_channels, int64_t offset,
                        cuda::IntDivider div_xtiles) {
  using acc = acc_t<scalar_t>;
  // Shared memory, in scalar_t, zero outside the image and for d >= planes:
  //   rs[kCC][span]   right[c][x0 - dpad + i]   (dpad: planes rounded up to kDPT)
  //   lw[kCC][span]   left[c][x0 + i]
  //   kStagesB slots of gs[kDPT][kXT] = go[dl + dd][x0 + i] and
  //                     gh[kDPT][kXT] = go[dl + dd][x0 + i + dl + dd] (row shifted left by d),
  //                     for kShiftVec gh[kDPT][kXT + kE] = go[dl + dd][x0 + dl + i]
  constexpr bool kVecGh = kShiftVec<scalar_t, kE>;
  constexpr int kGoSlot = kGoElems<scalar_t, kE>, kGh = kGhStride<scalar_t, kE>;
  static_assert(!kVecGh || kDPT == kE,
                "kShiftVec rows start at multiples of kE and are read at offsets dd < kE");
  extern __shared__ __align__(32) unsigned char smem_raw[];
  scalar_t* rs = reinterpret_cast<scalar_t*>(smem_raw);
  scalar_t* lw = rs + kCC * span;
  scalar_t* ring = lw + kCC * span;

  // Adjacent blocks take adjacent x tiles of a row: a tile's shifted gh rows reach into the
  // next tile's go, which its neighbour reads at about the same time (from L2, not DRAM).
  const uint32_t row = div_xtiles.div(blockIdx.x);
  const int64_t x0 = int64_t(blockIdx.x - row * div_xtiles.divisor) * kXT;
  const int64_t y = row % H;
  const int64_t bg = row / H;
  const int64_t b = bg / G;
  const int64_t g = bg % G;
  const int tx = threadIdx.x, tc = threadIdx.y;
  const int tid = tc * kTX + tx;
  const int64_t plane = H * W;
  const uint32_t plane32 = static_cast<uint32_t>(plane);
  const int64_t feat = ((b * C + g * cpg) * H + y) * W;
  const int dpad = (planes + kDPT - 1) / kDPT * kDPT;
  const int dsteps = dpad / kDPT;
  // go[d][x0 + i] = go_tile[d * plane + i]
  const scalar_t* go_tile = grad + (b * grad_channels + offset + g) * D * plane + y * W + x0;
  // W - x0, clamped to the largest i + d a copy tests against it (fits 32 bits).
  const int xlim = static_cast<int>(std::min<int64_t>(W - x0, kXT + dpad));
  constexpr int kBytes = kE * sizeof(scalar_t);

  // The feature rows of channels [c0, c0 + kCC).
  auto issue_features = [&](int64_t c0) {
    const int per_row = span / kE;
    for (int k = tid; k < kCC * per_row; k += kThreadsB) {
      const int c = k / per_row, i = (k - c * per_row) * kE;
      const bool ch = c0 + c < cpg;
      const int64_t src = feat + (c0 + c) * plane + x0;
      const bool vr = ch && i >= dpad - x0 && i - dpad < xlim, vl = ch && i < xlim;
      cuda::cp_async<kBytes>(rs + c * span + i, vr ? right + src - dpad + i : right, vr);
      cuda::cp_async<kBytes>(lw + c * span + i, vl ? left + src + i : left, vl);
    }
  };
  // The go tiles of step s (disparities s * kDPT + [0, kDPT)) into ring slot s % kStagesB.
  // The shifted rows start at x0 + d, so they are copied an element at a time (kShiftVec:
  // from x0 + dl, a multiple of kE, in vectors).
  auto issue_go = [&](int s) {
    if (s >= dsteps) return;
    const int dl = s * kDPT;
    scalar_t* gs = ring + (s % kStagesB) * kGoSlot;
    scalar_t* gh = gs + kDPT * kXT;
    // 32-bit offsets into the group's go planes (the host checks D * H * W < 2^31).
    const uint32_t base = uint32_t(dl) * plane32;
    constexpr int kPerThread = kDPT * kXT / kE / kThreadsB;
    static_assert(kPerThread * kE * kThreadsB == kDPT * kXT, "gs copies must split evenly");
#pragma unroll
    for (int q = 0; q < kPerThread; ++q) {
      const int k = tid + q * kThreadsB;
      const int dd = k / (kXT / kE), i = k % (kXT / kE) * kE;
      const bool valid = dl + dd < planes && i < xlim;
      cuda::cp_async<kBytes>(gs + dd * kXT + i, go_tile + (valid ? base + dd * plane32 + i : 0),
                             valid);
    }
    if constexpr (kVecGh) {
      // W, x0 and dl are multiples of kE, so a vector is all in the row or all past it.
      constexpr int kPerRow = kGh / kE, kCopies = kDPT * kPerRow;
#pragma unroll
      for (int q = 0; q < cuda::ceil_div(kCopies, kThreadsB); ++q) {
        const int k = tid + q * kThreadsB;
        if (kCopies % kThreadsB != 0 && k >= kCopies) break;
        const int dd = k / kPerRow, i = k % kPerRow * kE;
        const bool valid = dl + dd < planes && dl + i < xlim;
        cuda::cp_async<kBytes>(gh + dd * kGh + i,
                               go_tile + (valid ? base + dd * plane32 + dl + i : 0), valid);
      }
    } else {
      // go[dl + dd][x0 + tid + dl + dd], walked down the diagonal
      uint32_t off = base + tid + dl;
      int xi = tid + dl;
#pragma unroll
      for (int dd = 0; dd < kDPT; ++dd) {
        const bool valid = dd < planes - dl && xi < xlim;
        cuda::cp_async<sizeof(scalar_t)>(gh + dd * kXT + tid, go_tile + (valid ? off : 0), valid);
        off += plane32 + 1;
        ++xi;
      }
    }
  };

  const int64_t x = x0 + kVec * tx;
  for (int64_t c0 = 0; c0 < cpg; c0 += kCC) {
    issue_features(c0);  // joins the group of step 0
#pragma unroll
    for (int p = 0; p < kStagesB - 1; ++p) {
      issue_go(p);
      cuda::cp_async_commit();
    }

    acc gl[kCPT][kVec], gr[kCPT][kVec];
#pragma unroll
    for (int p = 0; p < kCPT; ++p)
#pragma unroll
      for (int j = 0; j < kVec; ++j) gl[p][j] = gr[p][j] = acc(0);

#pragma unroll 1
    for (int s = 0; s < dsteps; ++s) {
      cuda::cp_async_wait<kStagesB - 2>();  // this thread's copies of step s have landed
      __syncthreads();  // everyone's have, and everyone is done with step s - 1's slot
      issue_go(s + kStagesB - 1);  // into step s - 1's slot
      cuda::cp_async_commit();  // (an empty group past the end keeps the wait count right)

      const int dl = s * kDPT;
      const scalar_t* gs = ring + (s % kStagesB) * kGoSlot;
      const scalar_t* gh = gs + kDPT * kXT;
      // The feature windows of the thread's kCPT channels, then one disparity's go at a time.
      acc w[kCPT][kWin];
      // right[x + j - (dl + i)] = rs[c][rbase + kDPT + j - i]
      const int rbase = dpad - dl - kDPT + kVec * tx;
#pragma unroll
      for (int p = 0; p < kCPT; ++p)
#pragma unroll
        for (int q = 0; q < kWin / kVec; ++q) {
          acc t[kVec];
          cuda::load4(rs + (tc * kCPT + p) * span + rbase + kVec * q, t);
#pragma unroll
          for (int j = 0; j < kVec; ++j) w[p][kVec * q + j] = t[j];
        }
      // Outputs with x + j < d are constant zeros: their go must not count.  With
      // lim = dl - x0 (clamped, so 32 bits hold it), that is kVec * tx + j < lim + i.
      const int lim = static_cast<int>(std::max<int64_t>(dl - x0, -2 * kXT));
      const bool edge = kVec * tx < lim + kDPT;
#pragma unroll
      for (int i = 0; i < kDPT; ++i) {
        acc v[kVec];
        cuda::load4(gs + i * kXT + kVec * tx, v);
        if (edge) {
#pragma unroll
          for (int j = 0; j < kVec; ++j)
            if (kVec * tx + j < lim + i) v[j] = acc(0);
        }
#pragma unroll
        for (int p = 0; p < kCPT; ++p)
#pragma unroll
          for (int j = 0; j < kVec; ++j) gl[p][j] += v[j] * w[p][kDPT + j - i];
      }
      // left[x + j + dl + i] = lw[c][dl + kVec * tx + i + j]
#pragma unroll
      for (int p = 0; p < kCPT; ++p)
#pragma unroll
        for (int q = 0; q < kWin / kVec; ++q) {
          acc t[kVec];
          cuda::load4(lw + (tc * kCPT + p) * span + dl + kVec * tx + kVec * q, t);
#pragma unroll
          for (int j = 0; j < kVec; ++j) w[p][kVec * q + j] = t[j];
        }
#pragma unroll
      for (int i = 0; i < kDPT; ++i) {
        acc v[kVec];
        if constexpr (kVecGh)
          load4_at(gh + i * kGh + kVec * tx, i, v);
        else
          cuda::load4(gh + i * kXT + kVec * tx, v);
#pragma unroll
        for (int p = 0; p < kCPT; ++p)
#pragma unroll
          for (int j = 0; j < kVec; ++j) gr[p][j] += v[j] * w[p][i + j];
      }
    }

#pragma unroll
    for (int p = 0; p < kCPT; ++p) {
      const int64_t c = c0 + tc * kCPT + p;
      if (c < cpg && x < W) {
        scalar_t vl[kVec], vr[kVec];
#pragma unroll
        for (int j = 0; j < kVec; ++j) {
          vl[j] = static_cast<scalar_t>(gl[p][j] * scale);
          vr[j] = static_cast<scalar_t>(gr[p][j] * scale);
        }
        cuda::store4(grad_left + feat + c * plane + x, vl, x, W);
        cuda::store4(grad_right + feat + c * plane + x, vr, x, W);
      }
    }
    cuda::cp_async_wait<0>();
    __syncthreads();  // the chunk's rows and slots are consumed before the next chunk's copies
  }
}

// Launches the backward for one element type and copy width.
template <typename scalar_t, int kE>
void launch_backward(const at::Tensor& grad, int64_t channel_offset, const at::Tensor& l,
                     const at::Tensor& r, int64_t max_disp, int64_t num_groups,
                     at::Tensor& grad_left, at::Tensor& grad_right, cudaStream_t stream) {
  using acc = acc_t<scalar_t>;
  const int64_t B = l.size(0), C = l.size(1), H = l.size(2), W = l.size(3);
  const int64_t planes = std::min(max_disp, W);  // planes d >= W hold no valid pixel
  const int64_t span = kXT + cuda::ceil_div(planes, kDPT) * kDPT;
  const size_t smem = backward_smem_elems<scalar_t, kE>(span) * sizeof(scalar_t);
  int max_smem = 0;
  C10_CUDA_CHECK(cudaDeviceGetAttribute(&max_smem, cudaDevAttrMaxSharedMemoryPerBlockOptin,
                                        l.device().index()));
  TORCH_CHECK(smem <= static_cast<size_t>(max_smem), "gwc_volume_backward: min(max_disp, W) = ",
              planes, " needs ", smem, " bytes of shared memory per block on CUDA, more than the ",
              max_smem, " this GPU allows");
  TORCH_CHECK(max_disp * H * W < (int64_t(1) << 31), "gwc_volume_backward: max_disp * H * W = ",
              max_disp * H * W, " exceeds the CUDA kernel's 32-bit offsets within a group's volume");
  const int64_t xtiles = cuda::ceil_div(W, kXT);
  const int64_t blocks = B * num_groups * H * xtiles;
  TORCH_CHECK(blocks < (int64_t(1) << 31), "gwc_volume_backward: B * num_groups * H * ceil(W / ",
              kXT, ") = ", blocks, " exceeds the CUDA grid limit of 2^31 - 1");
  auto kernel = gwc_backward_kernel<scalar_t, kE>;
  cuda::allow_dynamic_smem(kernel, smem);
  kernel<<<static_cast<unsigned>(blocks), dim3(kTX, kTC), smem, stream>>>(
      grad.const_data_ptr<scalar_t>(), l.const_data_ptr<scalar_t>(), r.const_data_ptr<scalar_t>(),
      grad_left.mutable_data_ptr<scalar_t>(), grad_right.mutable_data_ptr<scalar_t>(), C, H, W,
      max_disp, num_groups, C / num_groups, static_cast<int>(planes), static_cast<int>(span),
      acc(1) / acc(C / num_groups), grad.size(1), channel_offset, cuda::IntDivider(xtiles));
  C10_CUDA_KERNEL_LAUNCH_CHECK();
}

}  // namespace

template <>
void VolumeKernels<Backend::kCUDA>::gwc_volume_into(
    const at::Tensor& l, const at::Tensor& r, int64_t max_disp, int64_t num_groups,
    at::Tensor& out, int64_t channel_offset) {
  const int64_t W = l.size(3);
  if (l.size(0) * l.size(2) * W == 0) return;
  c10::cuda::CUDAGuard guard(l.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_cuda", [&] {
        // kE elements per copy where every staged plane starts 16-byte aligned (the copies
        // are of runs of a plane, which may span rows).
        constexpr int kE = 16 / sizeof(scalar_t);
        const bool wide = cuda::rows_aligned(l.size(2) * W, kE, sizeof(scalar_t),
                                             {l.const_data_ptr(), r.const_data_ptr()});
        if (wide)
          launch_forward<scalar_t, kE>(l, r, out, max_disp, num_groups, channel_offset, stream);
        else
          launch_forward<scalar_t, 1>(l, r, out, max_disp, num_groups, channel_offset, stream);
      });
}

template <>
void VolumeKernels<Backend::kCUDA>::gwc_volume_backward_from(
    const at::Tensor& grad, int64_t channel_offset, const at::Tensor& l, const at::Tensor& r,
    int64_t max_disp, int64_t num_groups, at::Tensor& grad_left, at::Tensor& grad_right) {
  if (l.numel() == 0) return;
  c10::cuda::CUDAGuard guard(l.device());
  auto stream = c10::cuda::getCurrentCUDAStream();
  AT_DISPATCH_FLOATING_TYPES_AND2(
      at::kHalf, at::kBFloat16, l.scalar_type(), "gwc_volume_backward_cuda", [&] {
        // kE elements per copy of the unshifted rows where every row of the output
        // gradient and the features starts 16-byte aligned.
        constexpr int kE = 16 / sizeof(scalar_t);
        const bool wide = cuda::rows_aligned(
            l.size(3), kE, sizeof(scalar_t),
            {grad.const_data_ptr(), l.const_data_ptr(), r.const_data_ptr()});
        if (wide)
          launch_backward<scalar_t, kE>(grad, channel_offset, l, r, max_disp, num_groups,
                                        grad_left, grad_right, stream);
        else
          launch_backward<scalar_t, 1>(grad, channel_offset, l, r, max_disp, num_groups,
                                       grad_left, grad_right, stream);
      });
}

TORCH_LIBRARY_IMPL(gwc_ops, CUDA, m) {
  register_gwc_volume<Backend::kCUDA>(m);
}

}  // namespace gwc_ops
