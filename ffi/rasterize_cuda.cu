// Tile rasterizer for 3D Gaussian splatting: the CUDA kernel behind udgs_jax.render.
//
// Same FFI signature, conventions and outputs as ffi/rasterize_cpu.cc (read its header
// comment first): XLA registers this file's handlers under the same target names for the
// "CUDA" platform, so `render` picks them whenever JAX runs on a GPU.
//
// Forward (one FFI call, all on the XLA compute stream):
//   1. depth order: keys = sortable bits of the depth (uint32 for float32, uint64 for
//      float64), culled Gaussians (empty clamped rect or non-finite depth) get the largest
//      key; cub::DeviceRadixSort::SortPairs (stable, values = index) gives the front-to-back
//      order with ties by index, exactly the CPU's DepthOrder. It is the `order` output
//      ([N], -1 padded), the residual the backward pass rebuilds the tile lists from.
//   2. per-entry tile counts (clamped rect area) in that order, cub::DeviceScan::InclusiveSum
//      (int64) -> offsets.
//   3. the total number of tile intersections is read back to the host (a 8-byte
//      cudaMemcpyAsync + cudaStreamSynchronize: one documented sync per call, as in 3DGS)
//      and exactly that much device scratch is taken from XLA's allocator through
//      ffi::ScratchAllocator (freed by XLA when the handler returns; XLA's allocator is
//      stream ordered, so the kernels enqueued here may still be running). Why a sync and
//      not a capacity + overflow flag: the FFI has no way to re-run a call from the device,
//      so an overflow would need a host check anyway; a data-independent upper bound
//      (N * tiles) is gigabytes for SLAM-sized maps. The handler is therefore not
//      command-buffer (CUDA graph) compatible and is registered without that trait.
//   4. duplication: entry k writes (tile id, Gaussian) for every tile of its rect, in depth
//      order; a stable radix sort on the tile id alone (bits [0, ceil(log2 tiles))) then
//      yields per-tile lists that are front to back, i.e. the same lists as the CPU's
//      BuildTileLists. Tile ranges from the sorted keys.
//   5. blending: one 16x16 thread block per tile, Gaussians staged through shared memory in
//      batches of 256; every pixel of the tile is evaluated (the CPU's exact per-Gaussian
//      pixel box is only a shortcut: outside it alpha < 1/255, so the image is the same).
//      `last` is the index + 1 within the tile's list (the same definition as the CPU, and
//      consistent with this backward pass). n_touched: per-batch hit counters in shared
//      memory (warp ballot + popc, one shared atomic per warp), then one global atomicAdd
//      per (Gaussian, tile).
//   Features are blended in chunks of up to 8 per launch (registers hold the per-pixel
//   accumulators); the first chunk also writes final_T, last and n_touched.
//
// Backward: steps 2-4 again from `order` (no depth sort), then per tile the pixels walk their
// lists back to front from their `last`, with the CPU's formulas; each per-Gaussian gradient
// is summed across the warp with __shfl_down_sync (skipped when no lane of the warp touched
// the Gaussian) and lane 0 issues the atomicAdds into the zero-initialised outputs.
//
// Forward mode (JVP): steps 2-4 from `order`, then one thread per pixel walks its list front
// to back up to its `last` and carries up to 6 tangent directions in registers (more
// directions: one launch per 6), writing its own d_out / d_alpha (no atomics).
//
// float32 and float64 (atomicAdd on double needs sm_60+; we build for sm_80 / sm_90).
// Do not build with --use_fast_math: expf / division must stay IEEE so that the thresholds
// (1/255, 0.99, 1e-4) fall where the CPU kernel puts them.

#include <cuda_runtime.h>

#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_scan.cuh>

#include <cstdint>
#include <limits>
#include <string>
#include <type_traits>

#include "xla/ffi/api/ffi.h"
#include "rasterize_signature.h"

namespace ffi = xla::ffi;

namespace udgs_cuda {

constexpr int kTile = 16;
constexpr int kBlock = kTile * kTile;
constexpr unsigned kFullMask = 0xffffffffu;

// Same value as udgs_rasterizer_abi_version() in rasterize_cpu.cc; checked from Python.
extern "C" int udgs_rasterizer_cuda_abi_version() { return 4; }

constexpr double kMinAlpha = 1.0 / 255.0;
constexpr double kMaxAlpha = 0.99;
constexpr double kMinTransmittance = 1e-4;

// ---------------------------------------------------------------------------------------
// Device helpers

template <typename T>
struct SortKey;
template <>
struct SortKey<float> {
  using Type = uint32_t;
};
template <>
struct SortKey<double> {
  using Type = unsigned long long;
};

__device__ __forceinline__ uint32_t SortableKey(float v) {
  uint32_t u = __float_as_uint(v);
  return (u & 0x80000000u) ? ~u : (u | 0x80000000u);
}
__device__ __forceinline__ unsigned long long SortableKey(double v) {
  unsigned long long u = static_cast<unsigned long long>(__double_as_longlong(v));
  return (u & 0x8000000000000000ull) ? ~u : (u | 0x8000000000000000ull);
}

struct Rect {
  int x0, y0, x1, y1;
  __device__ bool empty() const { return x0 >= x1 || y0 >= y1; }
  __device__ int64_t area() const { return empty() ? 0 : int64_t(x1 - x0) * int64_t(y1 - y0); }
};

__device__ __forceinline__ int Clamp(int v, int hi) { return v < 0 ? 0 : (v > hi ? hi : v); }

__device__ __forceinline__ Rect ClampedRect(const int32_t* rects, int64_t g, int tiles_x, int tiles_y) {
  Rect r;
  r.x0 = Clamp(rects[4 * g + 0], tiles_x);
  r.y0 = Clamp(rects[4 * g + 1], tiles_y);
  r.x1 = Clamp(rects[4 * g + 2], tiles_x);
  r.y1 = Clamp(rects[4 * g + 3], tiles_y);
  return r;
}

template <typename T>
__device__ __forceinline__ bool DepthLive(const T* depths, const int32_t* rects, int64_t g, int tiles_x,
                                          int tiles_y) {
  return !ClampedRect(rects, g, tiles_x, tiles_y).empty() && isfinite(depths[g]);
}

// The CPU's LoadSplat liveness: alpha >= 1/255 is reachable and the centre is finite.
template <typename T>
__device__ __forceinline__ bool SplatLive(T mx, T my, T o) {
  const T k2 = T(2) * log(T(255) * o);
  return (k2 > T(0)) && isfinite(mx) && isfinite(my);
}

// std::min(0.99, raw) exactly (NaN -> 0.99), as the CPU kernel computes it.
template <typename T>
__device__ __forceinline__ T ClampAlpha(T raw) {
  return (raw < T(kMaxAlpha)) ? raw : T(kMaxAlpha);
}

template <typename T>
__device__ __forceinline__ T WarpSum(T v) {
#pragma unroll
  for (int off = 16; off > 0; off >>= 1) v += __shfl_down_sync(kFullMask, v, off);
  return v;
}

// ---------------------------------------------------------------------------------------
// List building kernels

template <typename T>
__global__ void DepthKeysKernel(int64_t n, const T* __restrict__ depths, const int32_t* __restrict__ rects,
                                int tiles_x, int tiles_y, typename SortKey<T>::Type* __restrict__ keys,
                                int32_t* __restrict__ idx) {
  const int64_t g = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (g >= n) return;
  using K = typename SortKey<T>::Type;
  keys[g] = DepthLive(depths, rects, g, tiles_x, tiles_y) ? SortableKey(depths[g]) : static_cast<K>(~K(0));
  idx[g] = static_cast<int32_t>(g);
}

// Culled Gaussians sort last (their key is the maximum, which no finite depth reaches), so
// the order is the live prefix of the sorted indices, -1 padded.
template <typename T>
__global__ void WriteOrderKernel(int64_t n, const int32_t* __restrict__ sorted_idx, const T* __restrict__ depths,
                                 const int32_t* __restrict__ rects, int tiles_x, int tiles_y,
                                 int32_t* __restrict__ order) {
  const int64_t k = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (k >= n) return;
  const int32_t g = sorted_idx[k];
  order[k] = DepthLive(depths, rects, g, tiles_x, tiles_y) ? g : -1;
}

__global__ void CountsKernel(int64_t n, const int32_t* __restrict__ order, const int32_t* __restrict__ rects,
                             int tiles_x, int tiles_y, int64_t* __restrict__ counts) {
  const int64_t k = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (k >= n) return;
  const int32_t g = order[k];
  counts[k] = g < 0 ? 0 : ClampedRect(rects, g, tiles_x, tiles_y).area();
}

__global__ void DuplicateKernel(int64_t n, const int32_t* __restrict__ order, const int32_t* __restrict__ rects,
                                int tiles_x, int tiles_y, const int64_t* __restrict__ incl,
                                const int64_t* __restrict__ counts, uint32_t* __restrict__ keys,
                                int32_t* __restrict__ vals) {
  const int64_t k = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (k >= n) return;
  const int32_t g = order[k];
  if (g < 0) return;
  const Rect r = ClampedRect(rects, g, tiles_x, tiles_y);
  int64_t off = incl[k] - counts[k];
  for (int ty = r.y0; ty < r.y1; ++ty)
    for (int tx = r.x0; tx < r.x1; ++tx) {
      keys[off] = static_cast<uint32_t>(ty * tiles_x + tx);
      vals[off] = g;
      ++off;
    }
}

__global__ void RangesKernel(int64_t total, const uint32_t* __restrict__ keys, int2* __restrict__ ranges) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= total) return;
  const uint32_t t = keys[i];
  if (i == 0 || keys[i - 1] != t) ranges[t].x = static_cast<int>(i);
  if (i == total - 1 || keys[i + 1] != t) ranges[t].y = static_cast<int>(i + 1);
}

// ---------------------------------------------------------------------------------------
// Blending kernels. Grid (tiles_x, tiles_y), block (16, 16): thread (x, y) is pixel
// (16 bx + x, 16 by + y). FC: compile-time feature chunk; nf <= FC features of this launch
// start at column foff.

template <typename T, int FC>
__global__ void __launch_bounds__(kBlock)
    BlendForwardKernel(const int2* __restrict__ ranges, const int32_t* __restrict__ ids, int W, int H,
                       const T* __restrict__ means2d, const T* __restrict__ conics, const T* __restrict__ opac,
                       const T* __restrict__ feats, int64_t F, int foff, int nf, bool first, T* __restrict__ out,
                       T* __restrict__ final_t, int32_t* __restrict__ last, int32_t* __restrict__ n_touched) {
  __shared__ int32_t s_id[kBlock];
  __shared__ T s_geo[kBlock * 6];  // mx, my, a, b, c, o
  __shared__ T s_f[kBlock * FC];
  __shared__ int s_live[kBlock];
  __shared__ int s_hits[kBlock];

  const int tile = blockIdx.y * gridDim.x + blockIdx.x;
  const int tid = threadIdx.y * kTile + threadIdx.x;
  const int lane = tid & 31;
  const int px = blockIdx.x * kTile + threadIdx.x, py = blockIdx.y * kTile + threadIdx.y;
  const bool inside = px < W && py < H;
  const T fx = T(px), fy = T(py);
  const int2 range = ranges[tile];
  const int count = range.y - range.x;

  bool done = !inside;
  T tr = T(1);
  T acc[FC];
#pragma unroll
  for (int j = 0; j < FC; ++j) acc[j] = T(0);
  int32_t last_k = 0;

  for (int base = 0; base < count; base += kBlock) {
    if (__syncthreads_count(done) == kBlock) break;
    const int k = base + tid;
    if (k < count) {
      const int32_t g = ids[range.x + k];
      const T mx = means2d[2 * g], my = means2d[2 * g + 1], o = opac[g];
      s_id[tid] = g;
      s_geo[6 * tid + 0] = mx;
      s_geo[6 * tid + 1] = my;
      s_geo[6 * tid + 2] = conics[3 * g];
      s_geo[6 * tid + 3] = conics[3 * g + 1];
      s_geo[6 * tid + 4] = conics[3 * g + 2];
      s_geo[6 * tid + 5] = o;
      s_live[tid] = SplatLive(mx, my, o);
#pragma unroll
      for (int j = 0; j < FC; ++j) s_f[FC * tid + j] = j < nf ? feats[int64_t(g) * F + foff + j] : T(0);
    }
    s_hits[tid] = 0;
    __syncthreads();
    const int nb = min(kBlock, count - base);
    for (int j = 0; j < nb; ++j) {
      if (__all_sync(kFullMask, done)) break;  // uniform per warp: its hits are all zero from here
      bool hit = false;
      if (!done && s_live[j]) {
        const T dx = fx - s_geo[6 * j + 0], dy = fy - s_geo[6 * j + 1];
        const T a = s_geo[6 * j + 2], b = s_geo[6 * j + 3], c = s_geo[6 * j + 4], o = s_geo[6 * j + 5];
        const T power = T(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy;
        if (!(power > T(0))) {
          const T alpha = ClampAlpha(o * exp(power));
          if (!(alpha < T(kMinAlpha))) {
            const T test_t = tr * (T(1) - alpha);
            if (test_t < T(kMinTransmittance)) {
              done = true;
            } else {
              const T w = alpha * tr;
#pragma unroll
              for (int q = 0; q < FC; ++q) acc[q] += s_f[FC * j + q] * w;
              tr = test_t;
              last_k = base + j + 1;
              hit = true;
            }
          }
        }
      }
      if (first) {
        const unsigned votes = __ballot_sync(kFullMask, hit);
        if (lane == 0 && votes) atomicAdd(&s_hits[j], __popc(votes));
      }
    }
    __syncthreads();
    if (first && k < count && s_hits[tid]) atomicAdd(&n_touched[s_id[tid]], s_hits[tid]);
  }

  if (inside) {
    const int64_t pix = int64_t(py) * W + px;
    if (first) {
      final_t[pix] = tr;
      last[pix] = last_k;
    }
#pragma unroll
    for (int j = 0; j < FC; ++j)
      if (j < nf) out[pix * F + foff + j] = acc[j];
  }
}

template <typename T, int FC>
__global__ void __launch_bounds__(kBlock)
    BlendBackwardKernel(const int2* __restrict__ ranges, const int32_t* __restrict__ ids, int W, int H,
                        const T* __restrict__ means2d, const T* __restrict__ conics, const T* __restrict__ opac,
                        const T* __restrict__ feats, int64_t F, int foff, int nf, bool first,
                        const T* __restrict__ final_t, const int32_t* __restrict__ last,
                        const T* __restrict__ g_out, const T* __restrict__ g_alpha, T* __restrict__ g_means2d,
                        T* __restrict__ g_conics, T* __restrict__ g_opac, T* __restrict__ g_feats) {
  __shared__ int32_t s_id[kBlock];
  __shared__ T s_geo[kBlock * 6];
  __shared__ T s_f[kBlock * FC];
  __shared__ int s_live[kBlock];
  __shared__ int s_max_last;

  const int tile = blockIdx.y * gridDim.x + blockIdx.x;
  const int tid = threadIdx.y * kTile + threadIdx.x;
  const int lane = tid & 31;
  const int px = blockIdx.x * kTile + threadIdx.x, py = blockIdx.y * kTile + threadIdx.y;
  const bool inside = px < W && py < H;
  const T fx = T(px), fy = T(py);
  const int2 range = ranges[tile];
  const int64_t pix = int64_t(py) * W + px;

  const T tfinal = inside ? final_t[pix] : T(1);
  const int32_t last_k = inside ? last[pix] : 0;
  const T ga = (inside && first) ? g_alpha[pix] : T(0);
  T tr = tfinal;
  T gp[FC], rest[FC];
#pragma unroll
  for (int j = 0; j < FC; ++j) {
    gp[j] = (inside && j < nf) ? g_out[pix * F + foff + j] : T(0);
    rest[j] = T(0);
  }

  if (tid == 0) s_max_last = 0;
  __syncthreads();
  if (last_k > 0) atomicMax(&s_max_last, last_k);
  __syncthreads();
  const int nmax = min(s_max_last, range.y - range.x);

  for (int top = nmax; top > 0; top -= kBlock) {
    const int lo = max(0, top - kBlock);
    __syncthreads();  // the previous batch is consumed
    const int k = lo + tid;
    if (k < top) {
      const int32_t g = ids[range.x + k];
      const T mx = means2d[2 * g], my = means2d[2 * g + 1], o = opac[g];
      s_id[tid] = g;
      s_geo[6 * tid + 0] = mx;
      s_geo[6 * tid + 1] = my;
      s_geo[6 * tid + 2] = conics[3 * g];
      s_geo[6 * tid + 3] = conics[3 * g + 1];
      s_geo[6 * tid + 4] = conics[3 * g + 2];
      s_geo[6 * tid + 5] = o;
      s_live[tid] = SplatLive(mx, my, o);
#pragma unroll
      for (int j = 0; j < FC; ++j) s_f[FC * tid + j] = j < nf ? feats[int64_t(g) * F + foff + j] : T(0);
    }
    __syncthreads();
    for (int kk = top - 1; kk >= lo; --kk) {
      const int j = kk - lo;
      if (!s_live[j]) continue;  // uniform across the block
      bool contrib = false;
      T gmx = 0, gmy = 0, gca = 0, gcb = 0, gcc = 0, gop = 0;
      T gf[FC];
#pragma unroll
      for (int q = 0; q < FC; ++q) gf[q] = T(0);
      if (kk < last_k) {
        const T dx = fx - s_geo[6 * j + 0], dy = fy - s_geo[6 * j + 1];
        const T a = s_geo[6 * j + 2], b = s_geo[6 * j + 3], c = s_geo[6 * j + 4], o = s_geo[6 * j + 5];
        const T power = T(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy;
        if (!(power > T(0))) {
          const T gauss = exp(power);
          const T raw = o * gauss;
          const T alpha = ClampAlpha(raw);
          if (!(alpha < T(kMinAlpha))) {
            contrib = true;
            const T one_minus = T(1) - alpha;
            const T t_before = tr / one_minus;
            const T w = alpha * t_before;
            T dl_dalpha = ga * tfinal / one_minus;
#pragma unroll
            for (int q = 0; q < FC; ++q) {
              const T f = s_f[FC * j + q];
              gf[q] = w * gp[q];
              dl_dalpha += gp[q] * (f - rest[q]) * t_before;
              rest[q] = alpha * f + one_minus * rest[q];
            }
            tr = t_before;
            if (raw <= T(kMaxAlpha)) {
              gop = dl_dalpha * gauss;
              const T dl_dpower = dl_dalpha * raw;
              gca = T(-0.5) * dx * dx * dl_dpower;
              gcb = -dx * dy * dl_dpower;
              gcc = T(-0.5) * dy * dy * dl_dpower;
              gmx = (a * dx + b * dy) * dl_dpower;
              gmy = (c * dy + b * dx) * dl_dpower;
            }
          }
        }
      }
      if (!__any_sync(kFullMask, contrib)) continue;  // uniform per warp
      gmx = WarpSum(gmx);
      gmy = WarpSum(gmy);
      gca = WarpSum(gca);
      gcb = WarpSum(gcb);
      gcc = WarpSum(gcc);
      gop = WarpSum(gop);
#pragma unroll
      for (int q = 0; q < FC; ++q) gf[q] = WarpSum(gf[q]);
      if (lane == 0) {
        const int64_t g = s_id[j];
        atomicAdd(&g_means2d[2 * g], gmx);
        atomicAdd(&g_means2d[2 * g + 1], gmy);
        atomicAdd(&g_conics[3 * g], gca);
        atomicAdd(&g_conics[3 * g + 1], gcb);
        atomicAdd(&g_conics[3 * g + 2], gcc);
        atomicAdd(&g_opac[g], gop);
#pragma unroll
        for (int q = 0; q < FC; ++q)
          if (q < nf) atomicAdd(&g_feats[g * F + foff + q], gf[q]);
      }
    }
  }
}

// Forward mode (JVP): the CPU kernel's formulas (see Jvp in rasterize_cpu.cc), one thread per
// pixel walking its list front to back up to its `last`, with KC tangent directions in
// registers (dT[KC], dacc[KC][FC]). A staged Gaussian carries KC * (6 + FC) tangent
// coefficients, so batches are kJvpBatch Gaussians rather than a block's worth (shared
// memory). Pixels write their own outputs: no atomics.
constexpr int kJvpBatch = 32;
constexpr int kJvpTangents = 6;  // KC: a pose's six directions in one launch

template <typename T, int FC, int KC>
__global__ void __launch_bounds__(kBlock)
    BlendJvpKernel(const int2* __restrict__ ranges, const int32_t* __restrict__ ids, int W, int H,
                   const T* __restrict__ means2d, const T* __restrict__ conics, const T* __restrict__ opac,
                   const T* __restrict__ feats, int64_t n, int64_t F, int foff, int nf, int koff, int nk, bool first,
                   const int32_t* __restrict__ last, const T* __restrict__ t_means2d,
                   const T* __restrict__ t_conics, const T* __restrict__ t_opac, const T* __restrict__ t_feats,
                   T* __restrict__ d_out, T* __restrict__ d_alpha) {
  constexpr int S = 6 + FC;  // A, B, C, D, E of d power, d opacity, d features
  __shared__ int32_t s_id[kJvpBatch];
  __shared__ T s_geo[kJvpBatch * 6];
  __shared__ T s_f[kJvpBatch * FC];
  __shared__ T s_coef[kJvpBatch * KC * S];
  __shared__ int s_live[kJvpBatch];
  __shared__ int s_max_last;

  const int tile = blockIdx.y * gridDim.x + blockIdx.x;
  const int tid = threadIdx.y * kTile + threadIdx.x;
  const int px = blockIdx.x * kTile + threadIdx.x, py = blockIdx.y * kTile + threadIdx.y;
  const bool inside = px < W && py < H;
  const T fx = T(px), fy = T(py);
  const int2 range = ranges[tile];
  const int64_t pix = int64_t(py) * W + px;
  const int32_t last_k = inside ? last[pix] : 0;

  T tr = T(1);
  T dT[KC];
  T dacc[KC][FC];
#pragma unroll
  for (int q = 0; q < KC; ++q) {
    dT[q] = T(0);
#pragma unroll
    for (int j = 0; j < FC; ++j) dacc[q][j] = T(0);
  }

  if (tid == 0) s_max_last = 0;
  __syncthreads();
  if (last_k > 0) atomicMax(&s_max_last, last_k);
  __syncthreads();
  const int nmax = min(s_max_last, range.y - range.x);

  for (int base = 0; base < nmax; base += kJvpBatch) {
    const int nb = min(kJvpBatch, nmax - base);
    __syncthreads();  // the previous batch is consumed
    if (tid < nb) {
      const int32_t g = ids[range.x + base + tid];
      const T mx = means2d[2 * g], my = means2d[2 * g + 1], o = opac[g];
      s_id[tid] = g;
      s_geo[6 * tid + 0] = mx;
      s_geo[6 * tid + 1] = my;
      s_geo[6 * tid + 2] = conics[3 * g];
      s_geo[6 * tid + 3] = conics[3 * g + 1];
      s_geo[6 * tid + 4] = conics[3 * g + 2];
      s_geo[6 * tid + 5] = o;
      s_live[tid] = SplatLive(mx, my, o);
#pragma unroll
      for (int j = 0; j < FC; ++j) s_f[FC * tid + j] = j < nf ? feats[int64_t(g) * F + foff + j] : T(0);
    }
    __syncthreads();
    // d power = A dx^2 + B dy^2 + C dx dy + D dx + E dy per (Gaussian, direction).
    for (int idx = tid; idx < nb * KC; idx += kBlock) {
      const int j = idx / KC, q = idx % KC;
      T* c = s_coef + (j * KC + q) * S;
      if (q < nk) {
        const int64_t kg = int64_t(koff + q) * n + s_id[j];
        const T a = s_geo[6 * j + 2], b = s_geo[6 * j + 3], cc = s_geo[6 * j + 4];
        const T dmx = t_means2d[2 * kg], dmy = t_means2d[2 * kg + 1];
        c[0] = T(-0.5) * t_conics[3 * kg];
        c[1] = T(-0.5) * t_conics[3 * kg + 2];
        c[2] = -t_conics[3 * kg + 1];
        c[3] = a * dmx + b * dmy;
        c[4] = b * dmx + cc * dmy;
        c[5] = t_opac[kg];
#pragma unroll
        for (int f = 0; f < FC; ++f) c[6 + f] = f < nf ? t_feats[kg * F + foff + f] : T(0);
      } else {
#pragma unroll
        for (int f = 0; f < S; ++f) c[f] = T(0);
      }
    }
    __syncthreads();
    for (int j = 0; j < nb; ++j) {
      if (!s_live[j] || base + j >= last_k) continue;
      const T dx = fx - s_geo[6 * j + 0], dy = fy - s_geo[6 * j + 1];
      const T a = s_geo[6 * j + 2], b = s_geo[6 * j + 3], c = s_geo[6 * j + 4], o = s_geo[6 * j + 5];
      const T power = T(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy;
      if (power > T(0)) continue;
      const T gauss = exp(power);
      const T raw = o * gauss;
      const T alpha = ClampAlpha(raw);
      if (alpha < T(kMinAlpha)) continue;
      const bool pass = raw <= T(kMaxAlpha);  // the clamp's derivative, as in the backward
      const T w = alpha * tr, one_minus = T(1) - alpha;
#pragma unroll
      for (int q = 0; q < KC; ++q) {
        const T* cq = s_coef + (j * KC + q) * S;
        const T dpow = (cq[0] * dx + cq[2] * dy + cq[3]) * dx + (cq[1] * dy + cq[4]) * dy;
        const T dal = pass ? cq[5] * gauss + raw * dpow : T(0);
        const T dw = dal * tr + alpha * dT[q];
#pragma unroll
        for (int f = 0; f < FC; ++f) dacc[q][f] += cq[6 + f] * w + s_f[FC * j + f] * dw;
        dT[q] = dT[q] * one_minus - tr * dal;
      }
      tr = tr * one_minus;
    }
  }

  if (inside) {
    const int64_t hw = int64_t(H) * W;
#pragma unroll
    for (int q = 0; q < KC; ++q) {
      if (q >= nk) continue;
      const int64_t o = int64_t(koff + q) * hw + pix;
      if (first) d_alpha[o] = -dT[q];
#pragma unroll
      for (int f = 0; f < FC; ++f)
        if (f < nf) d_out[o * F + foff + f] = dacc[q][f];
    }
  }
}

// ---------------------------------------------------------------------------------------
// Host side

#define UDGS_CUDA_CHECK(expr)                                                                 \
  do {                                                                                        \
    cudaError_t _err = (expr);                                                                \
    if (_err != cudaSuccess)                                                                  \
      return ffi::Error::Internal(std::string("udgs CUDA rasterizer: ") + #expr + ": " +      \
                                  cudaGetErrorString(_err));                                  \
  } while (0)

#define UDGS_RETURN_IF_ERROR(expr)     \
  do {                                 \
    ffi::Error _e = (expr);            \
    if (!_e.success()) return _e;      \
  } while (0)

class Scratch {
 public:
  explicit Scratch(ffi::ScratchAllocator& alloc) : alloc_(alloc) {}
  template <typename U>
  ffi::Error Get(size_t count, U** ptr) {
    const size_t bytes = (count == 0 ? 1 : count) * sizeof(U);
    std::optional<void*> p = alloc_.Allocate(bytes, 256);
    if (!p.has_value() || *p == nullptr)
      return ffi::Error::Internal("udgs CUDA rasterizer: could not allocate " + std::to_string(bytes) +
                                  " bytes of scratch memory");
    *ptr = static_cast<U*>(*p);
    return ffi::Error::Success();
  }

 private:
  ffi::ScratchAllocator& alloc_;
};

inline unsigned Blocks(int64_t n, int threads = 256) { return static_cast<unsigned>((n + threads - 1) / threads); }

inline int BitsFor(int64_t v) {  // bits needed to represent v - 1 (at least 1)
  int b = 1;
  while ((int64_t(1) << b) < v) ++b;
  return b;
}

struct TileLists {
  int2* ranges = nullptr;       // [tiles] (begin, end) into ids
  const int32_t* ids = nullptr;  // [total] Gaussian indices, per tile front to back
  int64_t total = 0;
};

// Steps 2-4 of the header: per-tile lists from the depth order (-1 padded).
ffi::Error BuildTileLists(cudaStream_t stream, Scratch& scratch, int64_t n, const int32_t* order,
                          const int32_t* rects, int tiles_x, int tiles_y, TileLists* lists) {
  const int64_t tiles = int64_t(tiles_x) * tiles_y;
  UDGS_RETURN_IF_ERROR(scratch.Get(tiles, &lists->ranges));
  UDGS_CUDA_CHECK(cudaMemsetAsync(lists->ranges, 0, tiles * sizeof(int2), stream));
  lists->total = 0;
  if (n == 0) return ffi::Error::Success();

  int64_t *counts, *incl;
  UDGS_RETURN_IF_ERROR(scratch.Get(n, &counts));
  UDGS_RETURN_IF_ERROR(scratch.Get(n, &incl));
  CountsKernel<<<Blocks(n), 256, 0, stream>>>(n, order, rects, tiles_x, tiles_y, counts);
  UDGS_CUDA_CHECK(cudaGetLastError());
  size_t temp_bytes = 0;
  UDGS_CUDA_CHECK(cub::DeviceScan::InclusiveSum(nullptr, temp_bytes, counts, incl, static_cast<int>(n), stream));
  char* temp;
  UDGS_RETURN_IF_ERROR(scratch.Get(temp_bytes, &temp));
  UDGS_CUDA_CHECK(cub::DeviceScan::InclusiveSum(temp, temp_bytes, counts, incl, static_cast<int>(n), stream));

  // The one host round trip: the number of (tile, Gaussian) pairs sizes the sort buffers.
  int64_t total = 0;
  UDGS_CUDA_CHECK(cudaMemcpyAsync(&total, incl + (n - 1), sizeof(int64_t), cudaMemcpyDeviceToHost, stream));
  UDGS_CUDA_CHECK(cudaStreamSynchronize(stream));
  if (total < 0 || total > std::numeric_limits<int32_t>::max())
    return ffi::Error::Internal("udgs CUDA rasterizer: " + std::to_string(total) +
                                " tile intersections exceed the int32 range");
  lists->total = total;
  if (total == 0) return ffi::Error::Success();

  uint32_t *keys_in, *keys_out;
  int32_t *vals_in, *vals_out;
  UDGS_RETURN_IF_ERROR(scratch.Get(total, &keys_in));
  UDGS_RETURN_IF_ERROR(scratch.Get(total, &keys_out));
  UDGS_RETURN_IF_ERROR(scratch.Get(total, &vals_in));
  UDGS_RETURN_IF_ERROR(scratch.Get(total, &vals_out));
  DuplicateKernel<<<Blocks(n), 256, 0, stream>>>(n, order, rects, tiles_x, tiles_y, incl, counts, keys_in,
                                                 vals_in);
  UDGS_CUDA_CHECK(cudaGetLastError());
  const int end_bit = BitsFor(tiles);
  const int items = static_cast<int>(total);
  temp_bytes = 0;
  UDGS_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, temp_bytes, keys_in, keys_out, vals_in, vals_out, items,
                                                  0, end_bit, stream));
  UDGS_RETURN_IF_ERROR(scratch.Get(temp_bytes, &temp));
  UDGS_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys_in, keys_out, vals_in, vals_out, items, 0,
                                                  end_bit, stream));
  RangesKernel<<<Blocks(total), 256, 0, stream>>>(total, keys_out, lists->ranges);
  UDGS_CUDA_CHECK(cudaGetLastError());
  lists->ids = vals_out;
  return ffi::Error::Success();
}

// Features per launch: 4 covers render's colour + depth in one pass; wider inputs use
// chunks of 8.
inline int ChunkWidth(int64_t F) { return F <= 4 ? 4 : 8; }

template <typename T>
ffi::Error Forward(cudaStream_t stream, Scratch& scratch, int64_t n, int64_t F, int W, int H, const T* means2d,
                   const T* conics, const T* opac, const T* feats, const T* depths, const int32_t* rects, T* out,
                   T* final_t, int32_t* last, int32_t* n_touched, int32_t* order) {
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  if (n > 0) {
    UDGS_CUDA_CHECK(cudaMemsetAsync(n_touched, 0, n * sizeof(int32_t), stream));
    using K = typename SortKey<T>::Type;
    K *keys_in, *keys_out;
    int32_t *idx_in, *idx_out;
    UDGS_RETURN_IF_ERROR(scratch.Get(n, &keys_in));
    UDGS_RETURN_IF_ERROR(scratch.Get(n, &keys_out));
    UDGS_RETURN_IF_ERROR(scratch.Get(n, &idx_in));
    UDGS_RETURN_IF_ERROR(scratch.Get(n, &idx_out));
    DepthKeysKernel<T><<<Blocks(n), 256, 0, stream>>>(n, depths, rects, tiles_x, tiles_y, keys_in, idx_in);
    UDGS_CUDA_CHECK(cudaGetLastError());
    size_t temp_bytes = 0;
    UDGS_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(nullptr, temp_bytes, keys_in, keys_out, idx_in, idx_out,
                                                    static_cast<int>(n), 0, int(sizeof(K) * 8), stream));
    char* temp;
    UDGS_RETURN_IF_ERROR(scratch.Get(temp_bytes, &temp));
    UDGS_CUDA_CHECK(cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys_in, keys_out, idx_in, idx_out,
                                                    static_cast<int>(n), 0, int(sizeof(K) * 8), stream));
    WriteOrderKernel<T><<<Blocks(n), 256, 0, stream>>>(n, idx_out, depths, rects, tiles_x, tiles_y, order);
    UDGS_CUDA_CHECK(cudaGetLastError());
  }
  TileLists lists;
  UDGS_RETURN_IF_ERROR(BuildTileLists(stream, scratch, n, order, rects, tiles_x, tiles_y, &lists));

  const dim3 grid(tiles_x, tiles_y), block(kTile, kTile);
  const int fc = ChunkWidth(F);
  for (int64_t foff = 0; foff == 0 || foff < F; foff += fc) {
    const int nf = static_cast<int>(F - foff < fc ? F - foff : fc);
    const bool first = foff == 0;
    if (fc == 4)
      BlendForwardKernel<T, 4><<<grid, block, 0, stream>>>(lists.ranges, lists.ids, W, H, means2d, conics, opac,
                                                           feats, F, int(foff), nf, first, out, final_t, last,
                                                           n_touched);
    else
      BlendForwardKernel<T, 8><<<grid, block, 0, stream>>>(lists.ranges, lists.ids, W, H, means2d, conics, opac,
                                                           feats, F, int(foff), nf, first, out, final_t, last,
                                                           n_touched);
    UDGS_CUDA_CHECK(cudaGetLastError());
  }
  return ffi::Error::Success();
}

template <typename T>
ffi::Error Backward(cudaStream_t stream, Scratch& scratch, int64_t n, int64_t F, int W, int H, const T* means2d,
                    const T* conics, const T* opac, const T* feats, const int32_t* rects, const int32_t* order,
                    const T* final_t, const int32_t* last, const T* g_out, const T* g_alpha, T* g_means2d,
                    T* g_conics, T* g_opac, T* g_feats) {
  if (n == 0) return ffi::Error::Success();
  UDGS_CUDA_CHECK(cudaMemsetAsync(g_means2d, 0, 2 * n * sizeof(T), stream));
  UDGS_CUDA_CHECK(cudaMemsetAsync(g_conics, 0, 3 * n * sizeof(T), stream));
  UDGS_CUDA_CHECK(cudaMemsetAsync(g_opac, 0, n * sizeof(T), stream));
  if (F > 0) UDGS_CUDA_CHECK(cudaMemsetAsync(g_feats, 0, n * F * sizeof(T), stream));
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  TileLists lists;
  UDGS_RETURN_IF_ERROR(BuildTileLists(stream, scratch, n, order, rects, tiles_x, tiles_y, &lists));
  if (lists.total == 0) return ffi::Error::Success();

  const dim3 grid(tiles_x, tiles_y), block(kTile, kTile);
  const int fc = ChunkWidth(F);
  for (int64_t foff = 0; foff == 0 || foff < F; foff += fc) {
    const int nf = static_cast<int>(F - foff < fc ? F - foff : fc);
    const bool first = foff == 0;
    if (fc == 4)
      BlendBackwardKernel<T, 4><<<grid, block, 0, stream>>>(lists.ranges, lists.ids, W, H, means2d, conics, opac,
                                                            feats, F, int(foff), nf, first, final_t, last, g_out,
                                                            g_alpha, g_means2d, g_conics, g_opac, g_feats);
    else
      BlendBackwardKernel<T, 8><<<grid, block, 0, stream>>>(lists.ranges, lists.ids, W, H, means2d, conics, opac,
                                                            feats, F, int(foff), nf, first, final_t, last, g_out,
                                                            g_alpha, g_means2d, g_conics, g_opac, g_feats);
    UDGS_CUDA_CHECK(cudaGetLastError());
  }
  return ffi::Error::Success();
}

template <typename T>
ffi::Error Jvp(cudaStream_t stream, Scratch& scratch, int64_t n, int64_t F, int64_t K, int W, int H,
               const T* means2d, const T* conics, const T* opac, const T* feats, const int32_t* rects,
               const int32_t* order, const int32_t* last, const T* t_means2d, const T* t_conics, const T* t_opac,
               const T* t_feats, T* d_out, T* d_alpha) {
  if (K == 0) return ffi::Error::Success();
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  TileLists lists;
  UDGS_RETURN_IF_ERROR(BuildTileLists(stream, scratch, n, order, rects, tiles_x, tiles_y, &lists));
  // Every launch writes its whole (tangent, feature) block, N = 0 included: no memset.
  const dim3 grid(tiles_x, tiles_y), block(kTile, kTile);
  const int fc = ChunkWidth(F);
  for (int64_t koff = 0; koff < K; koff += kJvpTangents) {
    const int nk = static_cast<int>(K - koff < kJvpTangents ? K - koff : kJvpTangents);
    for (int64_t foff = 0; foff == 0 || foff < F; foff += fc) {
      const int nf = static_cast<int>(F - foff < fc ? F - foff : fc);
      const bool first = foff == 0;
      if (fc == 4)
        BlendJvpKernel<T, 4, kJvpTangents><<<grid, block, 0, stream>>>(
            lists.ranges, lists.ids, W, H, means2d, conics, opac, feats, n, F, int(foff), nf, int(koff), nk, first,
            last, t_means2d, t_conics, t_opac, t_feats, d_out, d_alpha);
      else
        BlendJvpKernel<T, 8, kJvpTangents><<<grid, block, 0, stream>>>(
            lists.ranges, lists.ids, W, H, means2d, conics, opac, feats, n, F, int(foff), nf, int(koff), nk, first,
            last, t_means2d, t_conics, t_opac, t_feats, d_out, d_alpha);
      UDGS_CUDA_CHECK(cudaGetLastError());
    }
  }
  return ffi::Error::Success();
}

// ---------------------------------------------------------------------------------------
// FFI handlers (argument checks identical to the CPU kernel)

ffi::Error CheckShapes(const ffi::AnyBuffer& means2d, const ffi::AnyBuffer& conics, const ffi::AnyBuffer& opac,
                       const ffi::AnyBuffer& feats, const ffi::AnyBuffer& depths, ffi::Buffer<ffi::S32> rects,
                       int64_t* n, int64_t* F) {
  auto md = means2d.dimensions();
  auto fd = feats.dimensions();
  if (md.size() != 2 || md[1] != 2) return ffi::Error::InvalidArgument("means2d must be [N, 2]");
  *n = md[0];
  if (fd.size() != 2 || fd[0] != *n) return ffi::Error::InvalidArgument("features must be [N, F]");
  *F = fd[1];
  if (*n > std::numeric_limits<int32_t>::max())
    return ffi::Error::InvalidArgument("the CUDA rasterizer supports at most 2^31 - 1 Gaussians");
  if (conics.element_count() != static_cast<size_t>(3 * *n)) return ffi::Error::InvalidArgument("conics must be [N, 3]");
  if (opac.element_count() != static_cast<size_t>(*n)) return ffi::Error::InvalidArgument("opacities must be [N]");
  if (depths.element_count() != static_cast<size_t>(*n)) return ffi::Error::InvalidArgument("depths must be [N]");
  if (rects.element_count() != static_cast<size_t>(4 * *n)) return ffi::Error::InvalidArgument("rects must be [N, 4]");
  auto dt = means2d.element_type();
  if (dt != ffi::F32 && dt != ffi::F64) return ffi::Error::InvalidArgument("rasterizer supports float32 and float64");
  for (const ffi::AnyBuffer* b : {&conics, &opac, &feats, &depths})
    if (b->element_type() != dt) return ffi::Error::InvalidArgument("all float inputs must share one dtype");
  return ffi::Error::Success();
}

ffi::Error ForwardImpl(cudaStream_t stream, ffi::ScratchAllocator scratch_alloc, ffi::AnyBuffer means2d,
                       ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats, ffi::AnyBuffer depths,
                       ffi::Buffer<ffi::S32> rects, int64_t width, int64_t height, ffi::Result<ffi::AnyBuffer> out,
                       ffi::Result<ffi::AnyBuffer> final_t, ffi::Result<ffi::Buffer<ffi::S32>> last,
                       ffi::Result<ffi::Buffer<ffi::S32>> n_touched, ffi::Result<ffi::Buffer<ffi::S32>> order) {
  int64_t n, F;
  UDGS_RETURN_IF_ERROR(CheckShapes(means2d, conics, opac, feats, depths, rects, &n, &F));
  if (width <= 0 || height <= 0) return ffi::Error::InvalidArgument("image size must be positive");
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  Scratch scratch(scratch_alloc);
  if (means2d.element_type() == ffi::F32)
    return Forward<float>(stream, scratch, n, F, W, H, means2d.typed_data<float>(), conics.typed_data<float>(),
                          opac.typed_data<float>(), feats.typed_data<float>(), depths.typed_data<float>(),
                          rects.typed_data(), out->typed_data<float>(), final_t->typed_data<float>(),
                          last->typed_data(), n_touched->typed_data(), order->typed_data());
  return Forward<double>(stream, scratch, n, F, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                         opac.typed_data<double>(), feats.typed_data<double>(), depths.typed_data<double>(),
                         rects.typed_data(), out->typed_data<double>(), final_t->typed_data<double>(),
                         last->typed_data(), n_touched->typed_data(), order->typed_data());
}

ffi::Error BackwardImpl(cudaStream_t stream, ffi::ScratchAllocator scratch_alloc, ffi::AnyBuffer means2d,
                        ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats, ffi::AnyBuffer depths,
                        ffi::Buffer<ffi::S32> rects, ffi::Buffer<ffi::S32> order, ffi::AnyBuffer final_t,
                        ffi::Buffer<ffi::S32> last, ffi::AnyBuffer g_out, ffi::AnyBuffer g_alpha, int64_t width,
                        int64_t height, ffi::Result<ffi::AnyBuffer> g_means2d, ffi::Result<ffi::AnyBuffer> g_conics,
                        ffi::Result<ffi::AnyBuffer> g_opac, ffi::Result<ffi::AnyBuffer> g_feats) {
  int64_t n, F;
  UDGS_RETURN_IF_ERROR(CheckShapes(means2d, conics, opac, feats, depths, rects, &n, &F));
  if (width <= 0 || height <= 0) return ffi::Error::InvalidArgument("image size must be positive");
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  if (g_out.element_count() != static_cast<size_t>(W) * H * F)
    return ffi::Error::InvalidArgument("output cotangent must be [H, W, F]");
  Scratch scratch(scratch_alloc);
  if (means2d.element_type() == ffi::F32)
    return Backward<float>(stream, scratch, n, F, W, H, means2d.typed_data<float>(), conics.typed_data<float>(),
                           opac.typed_data<float>(), feats.typed_data<float>(), rects.typed_data(),
                           order.typed_data(), final_t.typed_data<float>(), last.typed_data(),
                           g_out.typed_data<float>(), g_alpha.typed_data<float>(), g_means2d->typed_data<float>(),
                           g_conics->typed_data<float>(), g_opac->typed_data<float>(), g_feats->typed_data<float>());
  return Backward<double>(stream, scratch, n, F, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                          opac.typed_data<double>(), feats.typed_data<double>(), rects.typed_data(),
                          order.typed_data(), final_t.typed_data<double>(), last.typed_data(),
                          g_out.typed_data<double>(), g_alpha.typed_data<double>(), g_means2d->typed_data<double>(),
                          g_conics->typed_data<double>(), g_opac->typed_data<double>(),
                          g_feats->typed_data<double>());
}

// The JVP's inputs: primal arrays as for the forward (no depths: `order` is given) and K
// stacked tangents [K, N, ...], all of one float dtype (as CheckJvpShapes on the CPU).
ffi::Error CheckJvpShapes(const ffi::AnyBuffer& means2d, const ffi::AnyBuffer& conics, const ffi::AnyBuffer& opac,
                          const ffi::AnyBuffer& feats, ffi::Buffer<ffi::S32> rects, ffi::Buffer<ffi::S32> order,
                          const ffi::AnyBuffer& t_means2d, const ffi::AnyBuffer& t_conics,
                          const ffi::AnyBuffer& t_opac, const ffi::AnyBuffer& t_feats, int64_t* n, int64_t* F,
                          int64_t* K) {
  auto md = means2d.dimensions();
  auto fd = feats.dimensions();
  auto td = t_means2d.dimensions();
  if (md.size() != 2 || md[1] != 2) return ffi::Error::InvalidArgument("means2d must be [N, 2]");
  *n = md[0];
  if (fd.size() != 2 || fd[0] != *n) return ffi::Error::InvalidArgument("features must be [N, F]");
  *F = fd[1];
  if (td.size() != 3 || td[1] != *n || td[2] != 2)
    return ffi::Error::InvalidArgument("means2d tangents must be [K, N, 2]");
  *K = td[0];
  if (*n > std::numeric_limits<int32_t>::max())
    return ffi::Error::InvalidArgument("the CUDA rasterizer supports at most 2^31 - 1 Gaussians");
  const size_t kn = static_cast<size_t>(*K * *n);
  if (conics.element_count() != static_cast<size_t>(3 * *n)) return ffi::Error::InvalidArgument("conics must be [N, 3]");
  if (opac.element_count() != static_cast<size_t>(*n)) return ffi::Error::InvalidArgument("opacities must be [N]");
  if (rects.element_count() != static_cast<size_t>(4 * *n)) return ffi::Error::InvalidArgument("rects must be [N, 4]");
  if (order.element_count() != static_cast<size_t>(*n)) return ffi::Error::InvalidArgument("order must be [N]");
  if (t_conics.element_count() != 3 * kn) return ffi::Error::InvalidArgument("conics tangents must be [K, N, 3]");
  if (t_opac.element_count() != kn) return ffi::Error::InvalidArgument("opacity tangents must be [K, N]");
  if (t_feats.element_count() != kn * static_cast<size_t>(*F))
    return ffi::Error::InvalidArgument("feature tangents must be [K, N, F]");
  auto dt = means2d.element_type();
  if (dt != ffi::F32 && dt != ffi::F64) return ffi::Error::InvalidArgument("rasterizer supports float32 and float64");
  for (const ffi::AnyBuffer* b : {&conics, &opac, &feats, &t_means2d, &t_conics, &t_opac, &t_feats})
    if (b->element_type() != dt) return ffi::Error::InvalidArgument("all float inputs must share one dtype");
  return ffi::Error::Success();
}

ffi::Error JvpImpl(cudaStream_t stream, ffi::ScratchAllocator scratch_alloc, ffi::AnyBuffer means2d,
                   ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats, ffi::Buffer<ffi::S32> rects,
                   ffi::Buffer<ffi::S32> order, ffi::Buffer<ffi::S32> last, ffi::AnyBuffer t_means2d,
                   ffi::AnyBuffer t_conics, ffi::AnyBuffer t_opac, ffi::AnyBuffer t_feats, int64_t width,
                   int64_t height, ffi::Result<ffi::AnyBuffer> d_out, ffi::Result<ffi::AnyBuffer> d_alpha) {
  int64_t n, F, K;
  UDGS_RETURN_IF_ERROR(
      CheckJvpShapes(means2d, conics, opac, feats, rects, order, t_means2d, t_conics, t_opac, t_feats, &n, &F, &K));
  if (width <= 0 || height <= 0) return ffi::Error::InvalidArgument("image size must be positive");
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  if (last.element_count() != static_cast<size_t>(W) * H) return ffi::Error::InvalidArgument("last must be [H, W]");
  if (d_out->element_count() != static_cast<size_t>(K * W * H * F) ||
      d_alpha->element_count() != static_cast<size_t>(K * W * H))
    return ffi::Error::InvalidArgument("tangent outputs must be [K, H, W, F] and [K, H, W]");
  Scratch scratch(scratch_alloc);
  if (means2d.element_type() == ffi::F32)
    return Jvp<float>(stream, scratch, n, F, K, W, H, means2d.typed_data<float>(), conics.typed_data<float>(),
                      opac.typed_data<float>(), feats.typed_data<float>(), rects.typed_data(), order.typed_data(),
                      last.typed_data(), t_means2d.typed_data<float>(), t_conics.typed_data<float>(),
                      t_opac.typed_data<float>(), t_feats.typed_data<float>(), d_out->typed_data<float>(),
                      d_alpha->typed_data<float>());
  return Jvp<double>(stream, scratch, n, F, K, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                     opac.typed_data<double>(), feats.typed_data<double>(), rects.typed_data(), order.typed_data(),
                     last.typed_data(), t_means2d.typed_data<double>(), t_conics.typed_data<double>(),
                     t_opac.typed_data<double>(), t_feats.typed_data<double>(), d_out->typed_data<double>(),
                     d_alpha->typed_data<double>());
}

}  // namespace udgs_cuda

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeForwardCuda, udgs_cuda::ForwardImpl,
                              UDGS_RASTERIZE_FORWARD_SIGNATURE(ffi::Ffi::Bind().Ctx<ffi::PlatformStream<cudaStream_t>>().Ctx<ffi::ScratchAllocator>()));

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeBackwardCuda, udgs_cuda::BackwardImpl,
                              UDGS_RASTERIZE_BACKWARD_SIGNATURE(ffi::Ffi::Bind().Ctx<ffi::PlatformStream<cudaStream_t>>().Ctx<ffi::ScratchAllocator>()));

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeJvpCuda, udgs_cuda::JvpImpl,
                              UDGS_RASTERIZE_JVP_SIGNATURE(ffi::Ffi::Bind().Ctx<ffi::PlatformStream<cudaStream_t>>().Ctx<ffi::ScratchAllocator>()));
