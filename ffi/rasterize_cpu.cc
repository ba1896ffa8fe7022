// Tile rasterizer for 3D Gaussian splatting: the CPU kernel behind udgs_jax.render.
//
// Only the 2D stage lives here: projection (means, EWA covariances, culling, tile
// rectangles) is done in JAX so that autodiff carries it to the means, scales, rotations
// and the camera pose. This file blends the projected Gaussians front to back per 16x16
// tile (forward), walks the same lists back to front for the hand-written backward pass
// (gradients w.r.t. 2D means, conics, opacities and per-Gaussian features), and pushes K
// tangent directions of those inputs through the front-to-back compositing in one pass
// (forward mode, the JVP; udgs_jax transposes it with the backward).
//
// Conventions (those of 3DGS; see udgs_jax/splatting/reference.py for the same maths in
// plain JAX, which the tests compare this kernel against):
//   d = (px - mx, py - my)                pixel (px, py) evaluated at the integer point
//   power = -0.5 (a dx^2 + c dy^2) - b dx dy,  skipped where power > 0
//   alpha = min(0.99, o exp(power)),            skipped where alpha < 1/255
//   a pixel stops before the Gaussian that would take its transmittance below 1e-4
//   out[f] = sum_i feat_i[f] alpha_i T_i  (black background),  T_final = prod (1 - alpha_i)
//
// Features are generic ([N, F]): udgs_jax renders colour and camera depth together as
// F = 4, so that depth is the paper's Eq. 5 and colour its Eq. 3 in one pass.
//
// Exact culling inside a tile: a pixel can only reach alpha >= 1/255 inside the ellipse
// d^T conic d <= 2 log(255 o) (alpha = o exp(-d^T conic d / 2)). Each Gaussian is
// evaluated only on the pixels of that ellipse (row by row, with 0.01 px of slack for
// rounding) that lie in the tile, which gives the same image as evaluating all 256
// pixels, several times faster for small splats.
//
// The number of tile intersections is data dependent; the CPU allocates it freely inside
// the handler. The forward pass returns the depth order of the Gaussians as a residual so
// that the backward and JVP passes rebuild the tile lists in O(intersections) without sorting.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <numeric>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "xla/ffi/api/ffi.h"
#include "rasterize_signature.h"

namespace ffi = xla::ffi;

namespace udgs {

constexpr int kTile = 16;
constexpr int kTilePixels = kTile * kTile;

// Bumped whenever the FFI signature changes; checked from Python to catch stale builds.
extern "C" int udgs_rasterizer_abi_version() { return 4; }

int NumThreads() {
  if (const char* env = std::getenv("UDGS_NUM_THREADS")) {
    int n = std::atoi(env);
    if (n > 0) return n;
  }
  unsigned hc = std::thread::hardware_concurrency();
  return hc == 0 ? 1 : static_cast<int>(hc);
}

// Runs fn(worker, item) for item in [0, n) on up to max_workers threads. Items are handed
// out dynamically (tiles differ a lot in cost) unless `interleaved`: then worker w takes
// items w, w + workers, ... in order, so that what each worker accumulates, and hence
// the floating-point sums of the backward pass, are the same on every run.
template <typename Fn>
void ParallelFor(int64_t n, int max_workers, Fn&& fn, bool interleaved = false) {
  int workers = static_cast<int>(std::min<int64_t>(std::max(1, max_workers), std::max<int64_t>(n, 1)));
  if (workers <= 1) {
    for (int64_t i = 0; i < n; ++i) fn(0, i);
    return;
  }
  std::atomic<int64_t> next{0};
  auto body = [&](int w) {
    if (interleaved) {
      for (int64_t i = w; i < n; i += workers) fn(w, i);
      return;
    }
    for (;;) {
      int64_t i = next.fetch_add(1, std::memory_order_relaxed);
      if (i >= n) break;
      fn(w, i);
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(workers - 1);
  for (int w = 1; w < workers; ++w) pool.emplace_back(body, w);
  body(0);
  for (auto& t : pool) t.join();
}

struct Rect {
  int x0, y0, x1, y1;  // tile indices, half-open
  bool empty() const { return x0 >= x1 || y0 >= y1; }
};

inline Rect ClampedRect(const int32_t* rects, int64_t g, int tiles_x, int tiles_y) {
  Rect r{rects[4 * g + 0], rects[4 * g + 1], rects[4 * g + 2], rects[4 * g + 3]};
  r.x0 = std::clamp(r.x0, 0, tiles_x);
  r.x1 = std::clamp(r.x1, 0, tiles_x);
  r.y0 = std::clamp(r.y0, 0, tiles_y);
  r.y1 = std::clamp(r.y1, 0, tiles_y);
  return r;
}

// Sort key that orders floats (including negatives) as unsigned integers.
template <typename T>
inline uint64_t SortableKey(T v) {
  if constexpr (std::is_same_v<T, float>) {
    uint32_t u;
    std::memcpy(&u, &v, sizeof(u));
    u = (u & 0x80000000u) ? ~u : (u | 0x80000000u);
    return u;
  } else {
    uint64_t u;
    std::memcpy(&u, &v, sizeof(u));
    return (u & 0x8000000000000000ull) ? ~u : (u | 0x8000000000000000ull);
  }
}

// Indices of the Gaussians that touch at least one tile, sorted front to back by depth
// (ties by index, so that the order is deterministic and matches the reference).
// LSD radix sort on (key, index) pairs: a comparison sort of 200k floats alone costs more
// than the blending of a small image.
template <typename T>
int64_t DepthOrder(int64_t n, const T* depths, const int32_t* rects, int tiles_x, int tiles_y,
                   int32_t* order) {
  using Key = std::conditional_t<std::is_same_v<T, float>, uint32_t, uint64_t>;
  std::vector<Key> keys;
  std::vector<int32_t> idx;
  keys.reserve(n);
  idx.reserve(n);
  for (int64_t g = 0; g < n; ++g) {
    if (ClampedRect(rects, g, tiles_x, tiles_y).empty()) continue;
    T z = depths[g];
    if (!std::isfinite(z)) continue;
    keys.push_back(static_cast<Key>(SortableKey(z)));
    idx.push_back(static_cast<int32_t>(g));
  }
  const int64_t m = static_cast<int64_t>(idx.size());
  std::vector<Key> keys2(m);
  std::vector<int32_t> idx2(m);
  constexpr int kBits = 11;
  constexpr int kBuckets = 1 << kBits;
  constexpr int kPasses = (sizeof(Key) * 8 + kBits - 1) / kBits;
  std::vector<int64_t> count(kBuckets);
  for (int pass = 0; pass < kPasses; ++pass) {
    const int shift = pass * kBits;
    std::fill(count.begin(), count.end(), 0);
    for (int64_t i = 0; i < m; ++i) ++count[(keys[i] >> shift) & (kBuckets - 1)];
    // Skip passes where every key falls into one bucket (common for the high bits).
    if (std::any_of(count.begin(), count.end(), [m](int64_t c) { return c == m; })) continue;
    int64_t sum = 0;
    for (int b = 0; b < kBuckets; ++b) {
      int64_t c = count[b];
      count[b] = sum;
      sum += c;
    }
    for (int64_t i = 0; i < m; ++i) {
      int64_t dst = count[(keys[i] >> shift) & (kBuckets - 1)]++;
      keys2[dst] = keys[i];
      idx2[dst] = idx[i];
    }
    keys.swap(keys2);
    idx.swap(idx2);
  }
  std::copy(idx.begin(), idx.end(), order);
  std::fill(order + m, order + n, -1);
  return m;
}

// Per-tile lists of Gaussian indices, each front to back (filled in depth order).
struct TileLists {
  std::vector<int64_t> offsets;  // [tiles + 1]
  std::vector<int32_t> ids;
};

TileLists BuildTileLists(const int32_t* order, int64_t n, const int32_t* rects, int tiles_x, int tiles_y) {
  TileLists lists;
  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  lists.offsets.assign(tiles + 1, 0);
  int64_t m = 0;
  while (m < n && order[m] >= 0) ++m;
  for (int64_t k = 0; k < m; ++k) {
    Rect r = ClampedRect(rects, order[k], tiles_x, tiles_y);
    for (int ty = r.y0; ty < r.y1; ++ty)
      for (int tx = r.x0; tx < r.x1; ++tx) ++lists.offsets[static_cast<int64_t>(ty) * tiles_x + tx + 1];
  }
  for (int64_t t = 0; t < tiles; ++t) lists.offsets[t + 1] += lists.offsets[t];
  lists.ids.resize(lists.offsets[tiles]);
  std::vector<int64_t> fill(lists.offsets.begin(), lists.offsets.end() - 1);
  for (int64_t k = 0; k < m; ++k) {
    const int32_t g = order[k];
    Rect r = ClampedRect(rects, g, tiles_x, tiles_y);
    for (int ty = r.y0; ty < r.y1; ++ty)
      for (int tx = r.x0; tx < r.x1; ++tx) lists.ids[fill[static_cast<int64_t>(ty) * tiles_x + tx]++] = g;
  }
  return lists;
}

// A projected Gaussian as the blending loop needs it.
template <typename T>
struct Splat {
  T mx, my, a, b, c, o;
  T inv_a;
  T k2;                    // alpha >= 1/255 needs d^T conic d <= k2 = 2 log(255 o)
  int px0, py0, px1, py1;  // inclusive pixel box where alpha >= 1/255 is possible
  bool live;

  // Inclusive pixel span of row py inside the ellipse d^T conic d <= k2 (clipped to the
  // box); false if the row misses it. Solves a dx^2 + 2 b dy dx + c dy^2 - k2 <= 0.
  bool RowSpan(int py, int* lo, int* hi) const {
    const T dy = T(py) - my;
    const T disc = b * b * dy * dy - a * (c * dy * dy - k2);
    if (!(disc >= T(0))) return false;
    const T root = std::sqrt(disc), centre = -b * dy;
    // 0.01 px of slack covers rounding in the blending loop's own evaluation of power.
    const T xl = mx + (centre - root) * inv_a - T(0.01), xh = mx + (centre + root) * inv_a + T(0.01);
    *lo = std::max(px0, static_cast<int>(std::max<T>(std::ceil(xl), T(px0) - 1)));
    *hi = std::min(px1, static_cast<int>(std::min<T>(std::floor(xh), T(px1) + 1)));
    return *lo <= *hi;
  }
};

// Per-Gaussian blending constants and the pixel box of its ellipse, in image coordinates
// (clipped to each tile where it is used).
template <typename T>
inline Splat<T> PrepareSplat(const T* means2d, const T* conics, const T* opac, int64_t g, int W, int H) {
  Splat<T> s;
  s.mx = means2d[2 * g];
  s.my = means2d[2 * g + 1];
  s.a = conics[3 * g];
  s.b = conics[3 * g + 1];
  s.c = conics[3 * g + 2];
  s.o = opac[g];
  s.inv_a = T(1) / s.a;
  s.live = false;
  const T det = s.a * s.c - s.b * s.b;
  const T k2 = T(2) * std::log(T(255) * s.o);  // NaN or <= 0 when o is too small
  s.k2 = k2;
  if (!(k2 > T(0)) || !std::isfinite(s.mx) || !std::isfinite(s.my)) return s;
  // Not positive definite never comes from our projection; such a splat is skipped.
  if (!(det > T(0) && s.a > T(0) && s.c > T(0))) return s;
  const T ex = std::sqrt(k2 * s.c / det) + T(0.01);
  const T ey = std::sqrt(k2 * s.a / det) + T(0.01);
  const T fx0 = std::max<T>(T(0), std::floor(s.mx - ex));
  const T fx1 = std::min<T>(T(W - 1), std::ceil(s.mx + ex));
  const T fy0 = std::max<T>(T(0), std::floor(s.my - ey));
  const T fy1 = std::min<T>(T(H - 1), std::ceil(s.my + ey));
  if (!(fx0 <= fx1) || !(fy0 <= fy1)) return s;
  s.px0 = static_cast<int>(fx0);
  s.px1 = static_cast<int>(fx1);
  s.py0 = static_cast<int>(fy0);
  s.py1 = static_cast<int>(fy1);
  s.live = true;
  return s;
}

// The splat restricted to the tile [x0, x1] x [y0, y1]; .live is false if they miss.
template <typename T>
inline Splat<T> ClipToTile(Splat<T> s, int x0, int y0, int x1, int y1) {
  s.px0 = std::max(s.px0, x0);
  s.px1 = std::min(s.px1, x1);
  s.py0 = std::max(s.py0, y0);
  s.py1 = std::min(s.py1, y1);
  s.live = s.live && s.px0 <= s.px1 && s.py0 <= s.py1;
  return s;
}

template <typename T>
std::vector<Splat<T>> PrepareSplats(int64_t n, const T* means2d, const T* conics, const T* opac,
                                    const int32_t* order, int W, int H) {
  std::vector<Splat<T>> splats(n);
  const int64_t chunk = 8192;
  ParallelFor((n + chunk - 1) / chunk, NumThreads(), [&](int, int64_t c) {
    for (int64_t k = c * chunk; k < std::min(n, (c + 1) * chunk); ++k) {
      const int32_t g = order[k];
      if (g < 0) continue;
      splats[g] = PrepareSplat(means2d, conics, opac, g, W, H);
    }
  });
  return splats;
}

// exp for x <= 0. float: 2^n * p(f) with n = round(x log2 e), |f| <= 1/2 and a degree-6
// Taylor polynomial of 2^f (relative error ~1.2e-7, float epsilon), branch-free so that the
// per-row loops below vectorise; libm's expf does not. double keeps std::exp, which the
// float64 gradient checks hold to 1e-12.
template <typename T>
inline T ExpNonPositive(T x) {
  return std::exp(x);
}

template <>
inline float ExpNonPositive<float>(float x) {
  x = std::max(x, -87.0f);
  const float y = x * 1.44269504088896341f;
  const float r = (y + 12582912.0f) - 12582912.0f;  // round to nearest (|y| < 2^22)
  const float f = (y - r) * 0.693147180559945309f;  // e^f = 2^(y - r), |f| <= ln2 / 2
  float p = 1.0f / 720.0f;
  p = p * f + 1.0f / 120.0f;
  p = p * f + 1.0f / 24.0f;
  p = p * f + 1.0f / 6.0f;
  p = p * f + 0.5f;
  p = p * f + 1.0f;
  p = p * f + 1.0f;
  const int32_t bits = (static_cast<int32_t>(r) + 127) << 23;
  return p * __builtin_bit_cast(float, bits);
}

constexpr double kMinAlpha = 1.0 / 255.0;
constexpr double kMaxAlpha = 0.99;
constexpr double kMinTransmittance = 1e-4;

// ---------------------------------------------------------------------------------------
// Forward

template <typename T, int kF>
void Forward(int64_t n, int64_t F_, int W, int H, const T* means2d, const T* conics, const T* opac,
             const T* feats, const T* depths, const int32_t* rects, T* out, T* final_t, int32_t* last,
             int32_t* n_touched, int32_t* order) {
  const int64_t F = kF > 0 ? kF : F_;  // compile-time for the common F = 4 (colour + depth)
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  DepthOrder<T>(n, depths, rects, tiles_x, tiles_y, order);
  TileLists lists = BuildTileLists(order, n, rects, tiles_x, tiles_y);
  const std::vector<Splat<T>> splats = PrepareSplats(n, means2d, conics, opac, order, W, H);
  std::fill(n_touched, n_touched + n, 0);

  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  ParallelFor(tiles, NumThreads(), [&](int, int64_t tile) {
    const int tx = static_cast<int>(tile % tiles_x), ty = static_cast<int>(tile / tiles_x);
    const int x0 = tx * kTile, y0 = ty * kTile;
    const int x1 = std::min(x0 + kTile, W) - 1, y1 = std::min(y0 + kTile, H) - 1;
    const int npix = (x1 - x0 + 1) * (y1 - y0 + 1);
    T trans[kTilePixels];
    T acc[kTilePixels * 8];
    std::vector<T> acc_big;
    T* accp = acc;
    if (F > 8) {
      acc_big.assign(kTilePixels * F, T(0));
      accp = acc_big.data();
    } else {
      std::fill(acc, acc + kTilePixels * F, T(0));
    }
    int32_t last_k[kTilePixels];
    bool done[kTilePixels];
    std::fill(trans, trans + kTilePixels, T(1));
    std::fill(last_k, last_k + kTilePixels, 0);
    std::fill(done, done + kTilePixels, false);
    int ndone = 0;

    const int64_t begin = lists.offsets[tile], end = lists.offsets[tile + 1];
    std::vector<int32_t> touched(end - begin, 0);
    for (int64_t k = begin; k < end && ndone < npix; ++k) {
      const int32_t g = lists.ids[k];
      const Splat<T> s = ClipToTile(splats[g], x0, y0, x1, y1);
      if (!s.live) continue;
      const T* f = feats + g * F;
      const T f0 = f[0], f1 = F > 1 ? f[1] : T(0), f2 = F > 2 ? f[2] : T(0), f3 = F > 3 ? f[3] : T(0);
      int32_t hits = 0;
      for (int py = s.py0; py <= s.py1; ++py) {
        int lo, hi;
        if (!s.RowSpan(py, &lo, &hi)) continue;
        const int len = hi - lo + 1;
        const T dy = T(py) - s.my;
        // Vectorised: the Gaussian's alpha over this row of its ellipse.
        T row_alpha[kTile];
        for (int i = 0; i < len; ++i) {
          const T dx = T(lo + i) - s.mx;
          const T power = T(-0.5) * (s.a * dx * dx + s.c * dy * dy) - s.b * dx * dy;
          const T alpha = std::min(T(kMaxAlpha), s.o * ExpNonPositive(std::min(power, T(0))));
          row_alpha[i] = power > T(0) ? T(0) : alpha;  // power > 0 is skipped like a faint splat
        }
        // Sequential: front-to-back compositing of the pixels that are still open.
        const int row = (py - y0) * kTile + (lo - x0);
        for (int i = 0; i < len; ++i) {
          const int p = row + i;
          const T alpha = row_alpha[i];
          if (done[p] || alpha < T(kMinAlpha)) continue;
          const T test_t = trans[p] * (T(1) - alpha);
          if (test_t < T(kMinTransmittance)) {
            done[p] = true;
            ++ndone;
            continue;
          }
          const T w = alpha * trans[p];
          T* ap = accp + p * F;
          if constexpr (kF == 4) {
            ap[0] += f0 * w;
            ap[1] += f1 * w;
            ap[2] += f2 * w;
            ap[3] += f3 * w;
          } else {
            for (int64_t j = 0; j < F; ++j) ap[j] += f[j] * w;
          }
          trans[p] = test_t;
          last_k[p] = static_cast<int32_t>(k - begin + 1);
          ++hits;
        }
      }
      touched[k - begin] = hits;
    }
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const int p = (py - y0) * kTile + (px - x0);
        const int64_t o = static_cast<int64_t>(py) * W + px;
        final_t[o] = trans[p];
        last[o] = last_k[p];
        std::copy(accp + p * F, accp + (p + 1) * F, out + o * F);
      }
    for (int64_t k = begin; k < end; ++k)
      if (touched[k - begin])
        __atomic_fetch_add(&n_touched[lists.ids[k]], touched[k - begin], __ATOMIC_RELAXED);
  });
}

// ---------------------------------------------------------------------------------------
// Backward

template <typename T, int kF>
void Backward(int64_t n, int64_t F_, int W, int H, const T* means2d, const T* conics, const T* opac,
              const T* feats, const int32_t* rects, const int32_t* order, const T* final_t,
              const int32_t* last, const T* g_out, const T* g_alpha, T* g_means2d, T* g_conics,
              T* g_opac, T* g_feats) {
  const int64_t F = kF > 0 ? kF : F_;
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  TileLists lists = BuildTileLists(order, n, rects, tiles_x, tiles_y);
  const std::vector<Splat<T>> splats = PrepareSplats(n, means2d, conics, opac, order, W, H);
  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  const int workers = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(NumThreads(), tiles)));
  // Gaussians straddling tiles are handled by several workers: each accumulates into its
  // own buffer, summed at the end (deterministic per worker count, no atomics on floats).
  const int64_t stride = 6 + F;  // mx, my, a, b, c, o, feats...
  std::vector<std::vector<T>> grads(workers);

  ParallelFor(tiles, workers, [&](int w, int64_t tile) {
    std::vector<T>& gbuf = grads[w];
    if (gbuf.empty()) gbuf.assign(n * stride, T(0));
    const int tx = static_cast<int>(tile % tiles_x), ty = static_cast<int>(tile / tiles_x);
    const int x0 = tx * kTile, y0 = ty * kTile;
    const int x1 = std::min(x0 + kTile, W) - 1, y1 = std::min(y0 + kTile, H) - 1;
    T trans[kTilePixels], tfinal[kTilePixels], ga[kTilePixels];
    std::vector<T> rest(kTilePixels * F, T(0)), gpix(kTilePixels * F, T(0));
    int32_t last_k[kTilePixels];
    std::fill(last_k, last_k + kTilePixels, 0);
    int32_t max_last = 0;
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const int p = (py - y0) * kTile + (px - x0);
        const int64_t o = static_cast<int64_t>(py) * W + px;
        trans[p] = tfinal[p] = final_t[o];
        ga[p] = g_alpha[o];
        last_k[p] = last[o];
        max_last = std::max(max_last, last_k[p]);
        std::copy(g_out + o * F, g_out + (o + 1) * F, gpix.begin() + p * F);
      }
    const int64_t begin = lists.offsets[tile];
    std::vector<T> gf(F);
    for (int64_t kk = max_last - 1; kk >= 0; --kk) {
      const int32_t g = lists.ids[begin + kk];
      const Splat<T> s = ClipToTile(splats[g], x0, y0, x1, y1);
      if (!s.live) continue;
      const T* f = feats + g * F;
      T gmx = 0, gmy = 0, gca = 0, gcb = 0, gcc = 0, gop = 0;
      std::fill(gf.begin(), gf.end(), T(0));
      T gf0 = 0, gf1 = 0, gf2 = 0, gf3 = 0;
      const T f0 = f[0], f1 = F > 1 ? f[1] : T(0), f2 = F > 2 ? f[2] : T(0), f3 = F > 3 ? f[3] : T(0);
      bool any = false;
      for (int py = s.py0; py <= s.py1; ++py) {
        int lo, hi;
        if (!s.RowSpan(py, &lo, &hi)) continue;
        const int len = hi - lo + 1;
        const T dy = T(py) - s.my;
        T row_gauss[kTile], row_dx[kTile];
        for (int i = 0; i < len; ++i) {
          const T dx = T(lo + i) - s.mx;
          const T power = T(-0.5) * (s.a * dx * dx + s.c * dy * dy) - s.b * dx * dy;
          const T gauss = ExpNonPositive(std::min(power, T(0)));
          row_gauss[i] = power > T(0) ? T(0) : gauss;
          row_dx[i] = dx;
        }
        const int row = (py - y0) * kTile + (lo - x0);
        for (int i = 0; i < len; ++i) {
          const int p = row + i;
          if (kk >= last_k[p]) continue;
          const T gauss = row_gauss[i];
          const T raw = s.o * gauss;
          const T alpha = std::min(T(kMaxAlpha), raw);
          if (alpha < T(kMinAlpha)) continue;
          const T dx = row_dx[i];
          any = true;
          const T one_minus = T(1) - alpha;
          const T t_before = trans[p] / one_minus;
          const T w = alpha * t_before;
          T* rp = rest.data() + p * F;
          const T* gp = gpix.data() + p * F;
          T dl_dalpha = ga[p] * tfinal[p] / one_minus;
          if constexpr (kF == 4) {
            // Spelled out: keeps the four feature gradients in registers.
            const T g0 = gp[0], g1 = gp[1], g2 = gp[2], g3 = gp[3];
            const T r0 = rp[0], r1 = rp[1], r2 = rp[2], r3 = rp[3];
            gf0 += w * g0;
            gf1 += w * g1;
            gf2 += w * g2;
            gf3 += w * g3;
            dl_dalpha += (g0 * (f0 - r0) + g1 * (f1 - r1) + g2 * (f2 - r2) + g3 * (f3 - r3)) * t_before;
            rp[0] = alpha * f0 + one_minus * r0;
            rp[1] = alpha * f1 + one_minus * r1;
            rp[2] = alpha * f2 + one_minus * r2;
            rp[3] = alpha * f3 + one_minus * r3;
          } else {
            for (int64_t j = 0; j < F; ++j) {
              gf[j] += w * gp[j];
              dl_dalpha += gp[j] * (f[j] - rp[j]) * t_before;
              rp[j] = alpha * f[j] + one_minus * rp[j];
            }
          }
          trans[p] = t_before;
          if (raw <= T(kMaxAlpha)) {
            gop += dl_dalpha * gauss;
            const T dl_dpower = dl_dalpha * raw;
            gca += T(-0.5) * dx * dx * dl_dpower;
            gcb += -dx * dy * dl_dpower;
            gcc += T(-0.5) * dy * dy * dl_dpower;
            gmx += (s.a * dx + s.b * dy) * dl_dpower;
            gmy += (s.c * dy + s.b * dx) * dl_dpower;
          }
        }
      }
      if (!any) continue;
      T* gb = gbuf.data() + static_cast<int64_t>(g) * stride;
      gb[0] += gmx;
      gb[1] += gmy;
      gb[2] += gca;
      gb[3] += gcb;
      gb[4] += gcc;
      gb[5] += gop;
      if constexpr (kF == 4) {
        gb[6] += gf0;
        gb[7] += gf1;
        gb[8] += gf2;
        gb[9] += gf3;
      } else {
        for (int64_t j = 0; j < F; ++j) gb[6 + j] += gf[j];
      }
    }
  }, /*interleaved=*/true);

  // Sum the workers' buffers (in parallel over Gaussians).
  const int64_t chunk = 4096;
  ParallelFor((n + chunk - 1) / chunk, workers, [&](int, int64_t c) {
    const int64_t g0 = c * chunk, g1 = std::min(n, g0 + chunk);
    for (int64_t g = g0; g < g1; ++g) {
      T acc[6] = {0, 0, 0, 0, 0, 0};
      for (int64_t j = 0; j < F; ++j) g_feats[g * F + j] = T(0);
      for (const auto& gbuf : grads) {
        if (gbuf.empty()) continue;
        const T* gb = gbuf.data() + g * stride;
        for (int j = 0; j < 6; ++j) acc[j] += gb[j];
        for (int64_t j = 0; j < F; ++j) g_feats[g * F + j] += gb[6 + j];
      }
      g_means2d[2 * g] = acc[0];
      g_means2d[2 * g + 1] = acc[1];
      g_conics[3 * g] = acc[2];
      g_conics[3 * g + 1] = acc[3];
      g_conics[3 * g + 2] = acc[4];
      g_opac[g] = acc[5];
    }
  });
}

// ---------------------------------------------------------------------------------------
// Forward mode (JVP)
//
// K tangent directions of (means2d, conics, opacities, features) pushed through the
// compositing in one front-to-back pass. With w_i = alpha_i T_i and T_{i+1} = T_i (1 - alpha_i):
//   d power   = -0.5 (da dx^2 + dc dy^2) - db dx dy + (a dx + b dy) dmx + (b dx + c dy) dmy
//   d alpha   = do G + o G d power                (0 where the 0.99 clamp is active)
//   d out    += df_i w_i + f_i (d alpha_i T_i + alpha_i dT_i)
//   dT_{i+1}  = dT_i (1 - alpha_i) - T_i d alpha_i,     d alpha_final = -dT_final
// The thresholds (1/255, the 1e-4 stop) are piecewise constant, so the set of contributions
// is the forward's: Gaussian kk of a tile's list is blended into pixel p iff kk < last[p]
// and alpha >= 1/255 (the stop index is past last[p], see the backward). Unlike the forward,
// pixels of a row are independent here (no `done` to test), so the per-tangent updates run
// as vectorisable loops over the row with selects: a NaN of an unused pixel never leaks.

template <typename T, int kF>
void Jvp(int64_t n, int64_t F_, int64_t K, int W, int H, const T* means2d, const T* conics, const T* opac,
         const T* feats, const int32_t* rects, const int32_t* order, const int32_t* last, const T* t_means2d,
         const T* t_conics, const T* t_opac, const T* t_feats, T* d_out, T* d_alpha) {
  const int64_t F = kF > 0 ? kF : F_;
  if (K == 0) return;
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  TileLists lists = BuildTileLists(order, n, rects, tiles_x, tiles_y);
  const std::vector<Splat<T>> splats = PrepareSplats(n, means2d, conics, opac, order, W, H);

  // Per Gaussian and tangent, d power as a polynomial in (dx, dy):
  //   d power = A dx^2 + B dy^2 + C dx dy + D dx + E dy,
  // then d opacity and d features: S = 6 + F numbers, contiguous per Gaussian so that the
  // tile loop reads one block.
  const int64_t S = 6 + F;
  std::vector<T> coef(static_cast<size_t>(n * K * S));
  const int64_t chunk = 4096;
  ParallelFor((n + chunk - 1) / chunk, NumThreads(), [&](int, int64_t c) {
    for (int64_t i = c * chunk; i < std::min(n, (c + 1) * chunk); ++i) {
      const int32_t g = order[i];
      if (g < 0) continue;
      const T a = conics[3 * g], b = conics[3 * g + 1], cc = conics[3 * g + 2];
      for (int64_t k = 0; k < K; ++k) {
        const int64_t kg = k * n + g;
        const T dmx = t_means2d[2 * kg], dmy = t_means2d[2 * kg + 1];
        T* q = coef.data() + (static_cast<int64_t>(g) * K + k) * S;
        q[0] = T(-0.5) * t_conics[3 * kg];
        q[1] = T(-0.5) * t_conics[3 * kg + 2];
        q[2] = -t_conics[3 * kg + 1];
        q[3] = a * dmx + b * dmy;
        q[4] = b * dmx + cc * dmy;
        q[5] = t_opac[kg];
        for (int64_t j = 0; j < F; ++j) q[6 + j] = t_feats[kg * F + j];
      }
    }
  });

  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  const int workers = static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(NumThreads(), tiles)));
  // Per-worker tile state, tangent-major so that a row of pixels is contiguous:
  // dT[k][p] and dacc[k][j][p].
  std::vector<std::vector<T>> state(workers);
  ParallelFor(tiles, workers, [&](int wk, int64_t tile) {
    std::vector<T>& st = state[wk];
    st.assign(static_cast<size_t>(K * (F + 1) * kTilePixels), T(0));
    T* dT = st.data();
    T* dacc = st.data() + K * kTilePixels;
    const int tx = static_cast<int>(tile % tiles_x), ty = static_cast<int>(tile / tiles_x);
    const int x0 = tx * kTile, y0 = ty * kTile;
    const int x1 = std::min(x0 + kTile, W) - 1, y1 = std::min(y0 + kTile, H) - 1;
    T trans[kTilePixels];
    int32_t last_k[kTilePixels];
    std::fill(trans, trans + kTilePixels, T(1));
    std::fill(last_k, last_k + kTilePixels, 0);
    int32_t max_last = 0;
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const int p = (py - y0) * kTile + (px - x0);
        last_k[p] = last[static_cast<int64_t>(py) * W + px];
        max_last = std::max(max_last, last_k[p]);
      }
    const int64_t begin = lists.offsets[tile];
    for (int32_t kk = 0; kk < max_last; ++kk) {
      const int32_t g = lists.ids[begin + kk];
      const Splat<T> s = ClipToTile(splats[g], x0, y0, x1, y1);
      if (!s.live) continue;
      const T* f = feats + g * F;
      const T* cg = coef.data() + static_cast<int64_t>(g) * K * S;
      for (int py = s.py0; py <= s.py1; ++py) {
        int lo, hi;
        if (!s.RowSpan(py, &lo, &hi)) continue;
        const int len = hi - lo + 1;
        const int row = (py - y0) * kTile + (lo - x0);
        const T dy = T(py) - s.my;
        // The forward's alpha on this row (same arithmetic, so the same thresholds), and
        // which pixels it was blended into. Pixels it was not blended into get zeros, so
        // the tangent loops below need no branches; `use` still selects, so that a NaN of
        // an unused pixel (NaN features) does not leak into it.
        T r_dx[kTile], r_gm[kTile], r_rm[kTile], r_al[kTile], r_tb[kTile], r_use[kTile];
        int nuse = 0;
        for (int i = 0; i < len; ++i) {
          const T dx = T(lo + i) - s.mx;
          const T power = T(-0.5) * (s.a * dx * dx + s.c * dy * dy) - s.b * dx * dy;
          const T gauss = power > T(0) ? T(0) : ExpNonPositive(std::min(power, T(0)));
          const T raw = s.o * gauss;
          const T alpha = std::min(T(kMaxAlpha), raw);
          const bool use = kk < last_k[row + i] && !(alpha < T(kMinAlpha));
          const bool pass = use && raw <= T(kMaxAlpha);  // the clamp's derivative, as in the backward
          r_dx[i] = dx;
          r_gm[i] = pass ? gauss : T(0);
          r_rm[i] = pass ? raw : T(0);
          r_al[i] = use ? alpha : T(0);
          r_tb[i] = use ? trans[row + i] : T(0);
          r_use[i] = use ? T(1) : T(0);
          nuse += use;
        }
        if (nuse == 0) continue;
        for (int64_t k = 0; k < K; ++k) {
          const T* q = cg + k * S;
          const T A = q[0], Cy = q[2] * dy + q[3], By = (q[1] * dy + q[4]) * dy, dop = q[5];
          T* __restrict dTk = dT + k * kTilePixels + row;
          T* __restrict dak = dacc + k * F * kTilePixels + row;
          if constexpr (kF == 4) {
            // Spelled out with the features in registers: the loop vectorises over the row.
            const T q0 = q[6], q1 = q[7], q2 = q[8], q3 = q[9], f0 = f[0], f1 = f[1], f2 = f[2], f3 = f[3];
            T* __restrict da0 = dak;
            T* __restrict da1 = dak + kTilePixels;
            T* __restrict da2 = dak + 2 * kTilePixels;
            T* __restrict da3 = dak + 3 * kTilePixels;
            for (int i = 0; i < len; ++i) {
              const T dx = r_dx[i];
              const T dal = dop * r_gm[i] + r_rm[i] * ((A * dx + Cy) * dx + By);
              const T tb = r_tb[i], al = r_al[i], dtb = dTk[i];
              const T dw = dal * tb + al * dtb;  // d (alpha T)
              const T w = al * tb;
              const bool use = r_use[i] != T(0);
              da0[i] += use ? q0 * w + f0 * dw : T(0);
              da1[i] += use ? q1 * w + f1 * dw : T(0);
              da2[i] += use ? q2 * w + f2 * dw : T(0);
              da3[i] += use ? q3 * w + f3 * dw : T(0);
              dTk[i] = use ? dtb * (T(1) - al) - tb * dal : dtb;
            }
          } else {
            for (int i = 0; i < len; ++i) {
              const T dx = r_dx[i];
              const T dal = dop * r_gm[i] + r_rm[i] * ((A * dx + Cy) * dx + By);
              const T tb = r_tb[i], al = r_al[i], dtb = dTk[i];
              const T dw = dal * tb + al * dtb;
              const T w = al * tb;
              const bool use = r_use[i] != T(0);
              for (int64_t j = 0; j < F; ++j) dak[j * kTilePixels + i] += use ? q[6 + j] * w + f[j] * dw : T(0);
              dTk[i] = use ? dtb * (T(1) - al) - tb * dal : dtb;
            }
          }
        }
        for (int i = 0; i < len; ++i)
          if (r_use[i] != T(0)) trans[row + i] = r_tb[i] * (T(1) - r_al[i]);
      }
    }
    const int64_t HW = static_cast<int64_t>(H) * W;
    for (int64_t k = 0; k < K; ++k)
      for (int py = y0; py <= y1; ++py)
        for (int px = x0; px <= x1; ++px) {
          const int p = (py - y0) * kTile + (px - x0);
          const int64_t o = k * HW + static_cast<int64_t>(py) * W + px;
          d_alpha[o] = -dT[k * kTilePixels + p];
          for (int64_t j = 0; j < F; ++j) d_out[o * F + j] = dacc[(k * F + j) * kTilePixels + p];
        }
  });
}

// ---------------------------------------------------------------------------------------
// FFI handlers

template <typename T, typename... Args>
void ForwardDispatch(int64_t n, int64_t F, Args... args) {
  if (F == 4) Forward<T, 4>(n, F, args...);
  else Forward<T, 0>(n, F, args...);
}

template <typename T, typename... Args>
void BackwardDispatch(int64_t n, int64_t F, Args... args) {
  if (F == 4) Backward<T, 4>(n, F, args...);
  else Backward<T, 0>(n, F, args...);
}

template <typename T, typename... Args>
void JvpDispatch(int64_t n, int64_t F, Args... args) {
  if (F == 4) Jvp<T, 4>(n, F, args...);
  else Jvp<T, 0>(n, F, args...);
}

ffi::Error CheckShapes(const ffi::AnyBuffer& means2d, const ffi::AnyBuffer& conics, const ffi::AnyBuffer& opac,
                       const ffi::AnyBuffer& feats, const ffi::AnyBuffer& depths, ffi::Buffer<ffi::S32> rects,
                       int64_t* n, int64_t* F) {
  auto md = means2d.dimensions();
  auto fd = feats.dimensions();
  if (md.size() != 2 || md[1] != 2) return ffi::Error::InvalidArgument("means2d must be [N, 2]");
  *n = md[0];
  if (fd.size() != 2 || fd[0] != *n) return ffi::Error::InvalidArgument("features must be [N, F]");
  *F = fd[1];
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

// The JVP's inputs: the primal arrays as for the forward (no depths: `order` is given) and
// K stacked tangents [K, N, ...] of the four differentiable ones, all of one float dtype.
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
  if (td.size() != 3 || td[1] != *n || td[2] != 2) return ffi::Error::InvalidArgument("means2d tangents must be [K, N, 2]");
  *K = td[0];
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

ffi::Error ForwardImpl(ffi::AnyBuffer means2d, ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats,
                       ffi::AnyBuffer depths, ffi::Buffer<ffi::S32> rects, int64_t width, int64_t height,
                       ffi::Result<ffi::AnyBuffer> out, ffi::Result<ffi::AnyBuffer> final_t,
                       ffi::Result<ffi::Buffer<ffi::S32>> last, ffi::Result<ffi::Buffer<ffi::S32>> n_touched,
                       ffi::Result<ffi::Buffer<ffi::S32>> order) {
  int64_t n, F;
  if (auto e = CheckShapes(means2d, conics, opac, feats, depths, rects, &n, &F); !e.success()) return e;
  if (width <= 0 || height <= 0) return ffi::Error::InvalidArgument("image size must be positive");
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  if (means2d.element_type() == ffi::F32) {
    ForwardDispatch<float>(n, F, W, H, means2d.typed_data<float>(), conics.typed_data<float>(), opac.typed_data<float>(),
                   feats.typed_data<float>(), depths.typed_data<float>(), rects.typed_data(),
                   out->typed_data<float>(), final_t->typed_data<float>(), last->typed_data(),
                   n_touched->typed_data(), order->typed_data());
  } else {
    ForwardDispatch<double>(n, F, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                    opac.typed_data<double>(), feats.typed_data<double>(), depths.typed_data<double>(),
                    rects.typed_data(), out->typed_data<double>(), final_t->typed_data<double>(),
                    last->typed_data(), n_touched->typed_data(), order->typed_data());
  }
  return ffi::Error::Success();
}

ffi::Error BackwardImpl(ffi::AnyBuffer means2d, ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats,
                        ffi::AnyBuffer depths, ffi::Buffer<ffi::S32> rects, ffi::Buffer<ffi::S32> order,
                        ffi::AnyBuffer final_t, ffi::Buffer<ffi::S32> last, ffi::AnyBuffer g_out,
                        ffi::AnyBuffer g_alpha, int64_t width, int64_t height,
                        ffi::Result<ffi::AnyBuffer> g_means2d, ffi::Result<ffi::AnyBuffer> g_conics,
                        ffi::Result<ffi::AnyBuffer> g_opac, ffi::Result<ffi::AnyBuffer> g_feats) {
  int64_t n, F;
  if (auto e = CheckShapes(means2d, conics, opac, feats, depths, rects, &n, &F); !e.success()) return e;
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  if (g_out.element_count() != static_cast<size_t>(W) * H * F)
    return ffi::Error::InvalidArgument("output cotangent must be [H, W, F]");
  if (means2d.element_type() == ffi::F32) {
    BackwardDispatch<float>(n, F, W, H, means2d.typed_data<float>(), conics.typed_data<float>(), opac.typed_data<float>(),
                    feats.typed_data<float>(), rects.typed_data(), order.typed_data(),
                    final_t.typed_data<float>(), last.typed_data(), g_out.typed_data<float>(),
                    g_alpha.typed_data<float>(), g_means2d->typed_data<float>(), g_conics->typed_data<float>(),
                    g_opac->typed_data<float>(), g_feats->typed_data<float>());
  } else {
    BackwardDispatch<double>(n, F, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                     opac.typed_data<double>(), feats.typed_data<double>(), rects.typed_data(),
                     order.typed_data(), final_t.typed_data<double>(), last.typed_data(),
                     g_out.typed_data<double>(), g_alpha.typed_data<double>(), g_means2d->typed_data<double>(),
                     g_conics->typed_data<double>(), g_opac->typed_data<double>(), g_feats->typed_data<double>());
  }
  return ffi::Error::Success();
}

ffi::Error JvpImpl(ffi::AnyBuffer means2d, ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats,
                   ffi::Buffer<ffi::S32> rects, ffi::Buffer<ffi::S32> order, ffi::Buffer<ffi::S32> last,
                   ffi::AnyBuffer t_means2d, ffi::AnyBuffer t_conics, ffi::AnyBuffer t_opac, ffi::AnyBuffer t_feats,
                   int64_t width, int64_t height, ffi::Result<ffi::AnyBuffer> d_out,
                   ffi::Result<ffi::AnyBuffer> d_alpha) {
  int64_t n, F, K;
  if (auto e = CheckJvpShapes(means2d, conics, opac, feats, rects, order, t_means2d, t_conics, t_opac, t_feats, &n,
                              &F, &K);
      !e.success())
    return e;
  if (width <= 0 || height <= 0) return ffi::Error::InvalidArgument("image size must be positive");
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  if (last.element_count() != static_cast<size_t>(W) * H) return ffi::Error::InvalidArgument("last must be [H, W]");
  if (d_out->element_count() != static_cast<size_t>(K * W * H * F) ||
      d_alpha->element_count() != static_cast<size_t>(K * W * H))
    return ffi::Error::InvalidArgument("tangent outputs must be [K, H, W, F] and [K, H, W]");
  if (means2d.element_type() == ffi::F32) {
    JvpDispatch<float>(n, F, K, W, H, means2d.typed_data<float>(), conics.typed_data<float>(), opac.typed_data<float>(),
                       feats.typed_data<float>(), rects.typed_data(), order.typed_data(), last.typed_data(),
                       t_means2d.typed_data<float>(), t_conics.typed_data<float>(), t_opac.typed_data<float>(),
                       t_feats.typed_data<float>(), d_out->typed_data<float>(), d_alpha->typed_data<float>());
  } else {
    JvpDispatch<double>(n, F, K, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                        opac.typed_data<double>(), feats.typed_data<double>(), rects.typed_data(), order.typed_data(),
                        last.typed_data(), t_means2d.typed_data<double>(), t_conics.typed_data<double>(),
                        t_opac.typed_data<double>(), t_feats.typed_data<double>(), d_out->typed_data<double>(),
                        d_alpha->typed_data<double>());
  }
  return ffi::Error::Success();
}

}  // namespace udgs

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeForwardCpu, udgs::ForwardImpl,
                              UDGS_RASTERIZE_FORWARD_SIGNATURE(ffi::Ffi::Bind()));

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeBackwardCpu, udgs::BackwardImpl,
                              UDGS_RASTERIZE_BACKWARD_SIGNATURE(ffi::Ffi::Bind()));

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeJvpCpu, udgs::JvpImpl, UDGS_RASTERIZE_JVP_SIGNATURE(ffi::Ffi::Bind()));
