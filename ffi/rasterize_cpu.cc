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
// evaluated only on the rows of that ellipse that lie in the tile, and on each row only on
// a window that covers the pixels of its span (with 0.01 px of slack for rounding); the
// alpha test decides within the window, which gives the same image as evaluating all 256
// pixels (see WindowList).
//
// SIMD: for a given Gaussian the pixels of a tile row are independent in all three passes
// (the order dependence is along the Gaussian list, per pixel), so each pass works on
// 8-pixel windows of a tile row as vectors, with the per-pixel conditions (open, stopped,
// blend bound) as lane masks and selects instead of branches; where every input of a
// splat is finite the masks zero its contribution instead (a NaN or inf takes the exact,
// selecting path, so that it only reaches the pixels it is blended into). The vectors are
// GCC/Clang generic vectors: the compiler lowers one 8-lane float vector to one AVX
// register or two SSE2/NEON ones, so the same source builds for any x86-64 or aarch64
// (-march=native, the default, picks the builder's own SIMD).
//
// Threads: tiles are handed out dynamically to XLA's intra-op thread pool (the handler's
// ffi::ThreadPool context) plus the calling thread. The backward stays bit-for-bit
// deterministic whatever the thread count or schedule: each (tile, Gaussian) pair writes its
// partial gradients to its own slot, and a second pass sums the slots of each Gaussian in
// tile order.
//
// The number of tile intersections is data dependent; the CPU allocates it freely inside
// the handler, in scratch buffers kept between calls. The forward pass returns the depth
// order of the Gaussians as a residual so that the backward and JVP passes rebuild the
// tile lists in O(intersections) without sorting.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <functional>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <mutex>
#include <numeric>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#if defined(__AVX__)
#include <immintrin.h>
#endif

#include "xla/ffi/api/ffi.h"
#include "rasterize_signature.h"
#include "thread_pool.h"

namespace ffi = xla::ffi;

namespace udgs {

constexpr int kTile = 16;
constexpr int kTilePixels = kTile * kTile;

// Bumped whenever the FFI signature changes; checked from Python to catch stale builds.
extern "C" int udgs_rasterizer_abi_version() { return 4; }

// Threads: udgs::Pool (thread_pool.h), XLA's intra-op pool plus the calling thread.

// ---------------------------------------------------------------------------------------
// Scratch memory kept between calls: the buffers of the sort, the tile lists, the splats
// and the per-intersection gradients are several MB for a 640x480 frame, and fresh ones
// cost page faults and zeroing on every call. A call takes a Scratch from a free list (so
// concurrent calls each get their own) and gives it back at the end; buffers only grow.

template <typename X>
X* Grow(std::vector<X>& v, size_t count) {
  if (v.size() < count) v.resize(count);
  return v.data();
}

struct Scratch {
  std::vector<uint64_t> keys, keys2;
  std::vector<int32_t> idx, idx2;
  std::vector<int64_t> offsets, fill, gstart;
  std::vector<int64_t> counts;        // the sort's histograms, [piece][bucket]
  std::vector<int32_t> ids;
  std::vector<int64_t> gslot;
  std::vector<unsigned char> splats;  // Splat<T>[n], T float or double
  std::vector<unsigned char> slots;   // backward: T[intersections][6 + F]; JVP: T[n][K][6 + F]
  std::vector<std::vector<unsigned char>> tile;  // per worker tile state (generic F, JVP)
  std::vector<unsigned char> flags;   // JVP: per Gaussian, whether its tangents are finite
  std::vector<int32_t> rects;         // tile lists: the clamped rectangles in depth order
};

class ScratchLease {
 public:
  ScratchLease() {
    std::lock_guard<std::mutex> lock(mu());
    auto& fl = free_list();
    if (!fl.empty()) {
      s_ = std::move(fl.back());
      fl.pop_back();
    } else {
      s_ = std::make_unique<Scratch>();
    }
  }
  ~ScratchLease() {
    std::lock_guard<std::mutex> lock(mu());
    free_list().push_back(std::move(s_));
  }
  Scratch* operator->() { return s_.get(); }
  Scratch& operator*() { return *s_; }

 private:
  static std::mutex& mu() {
    static std::mutex m;
    return m;
  }
  static std::vector<std::unique_ptr<Scratch>>& free_list() {
    static auto* fl = new std::vector<std::unique_ptr<Scratch>>();  // never destroyed: no exit-order issues
    return *fl;
  }
  std::unique_ptr<Scratch> s_;
};

template <typename X>
X* GrowAs(std::vector<unsigned char>& v, size_t count) {
  static_assert(std::is_trivially_copyable_v<X>);
  return reinterpret_cast<X*>(Grow(v, count * sizeof(X) + alignof(std::max_align_t)));
}

// Per-worker tile state, aligned for the row vectors.
template <typename X>
X* WorkerBuffer(Scratch& s, int worker, size_t count) {
  unsigned char* p = Grow(s.tile[worker], count * sizeof(X) + 64);
  return reinterpret_cast<X*>((reinterpret_cast<uintptr_t>(p) + 63) & ~uintptr_t(63));
}

// ---------------------------------------------------------------------------------------
// Pixel-window vectors
//
// A splat's row inside a tile is a span of at most 16 pixels, usually fewer than 8 for
// the few-pixel splats of a SLAM map, so the passes work on 8-pixel windows: one window
// placed over the span when it fits in 8 pixels, else the two halves of the tile row.

constexpr int kLanes = 8;
typedef float f32x8 __attribute__((vector_size(32)));
typedef int32_t i32x8 __attribute__((vector_size(32)));
typedef double f64x8 __attribute__((vector_size(64)));
typedef int64_t i64x8 __attribute__((vector_size(64)));

template <typename T>
struct Lanes;
template <>
struct Lanes<float> {
  using V = f32x8;    // one value per pixel of a window
  using M = i32x8;    // lane masks (-1 / 0) and small integers of the same width
  using MI = int32_t;
};
template <>
struct Lanes<double> {
  using V = f64x8;
  using M = i64x8;
  using MI = int64_t;
};

template <typename Vec, typename E>
inline Vec Bcast(E e) {
  using X = std::remove_reference_t<decltype(Vec{}[0])>;
  const X x = static_cast<X>(e);
  return Vec{x, x, x, x, x, x, x, x};  // kLanes
}

template <typename Vec>
inline Vec LaneIndex() {
  return Vec{0, 1, 2, 3, 4, 5, 6, 7};
}

// Unaligned window loads and stores of the tile state (memcpy compiles to one move).
template <typename Vec, typename E>
inline Vec Load(const E* p) {
  Vec v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}

template <typename Vec, typename E>
inline void Store(E* p, const Vec& v) {
  std::memcpy(p, &v, sizeof(v));
}

// Sum of the lanes in a fixed pairwise order, ((v0 + v4) + (v2 + v6)) + ((v1 + v5) + (v3 + v7)),
// the same on every build: by shuffles where the compiler has them (GCC >= 12, Clang),
// else lane by lane.
template <typename Vec>
inline auto HSum(Vec v) {
#if defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12)
  v += __builtin_shufflevector(v, v, 4, 5, 6, 7, 0, 1, 2, 3);
  v += __builtin_shufflevector(v, v, 2, 3, 0, 1, 6, 7, 4, 5);
  v += __builtin_shufflevector(v, v, 1, 0, 3, 2, 5, 4, 7, 6);
  return v[0];
#else
  using E = std::remove_reference_t<decltype(v[0])>;
  E b[kLanes];
  std::memcpy(b, &v, sizeof(b));
  for (int w = kLanes / 2; w > 0; w /= 2)
    for (int i = 0; i < w; ++i) b[i] += b[i + w];
  return b[0];
#endif
}

// The sums of 8 vectors, each in HSum's order (so bit for bit HSum's), by a transposing
// tree of shuffles.
template <typename Vec, typename E>
inline void HSum8(const Vec* v, E* out) {
#if defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12)
  Vec b[4], c[2];
  for (int i = 0; i < 4; ++i)  // [v_2i[0..3] + v_2i[4..7], v_2i+1[0..3] + v_2i+1[4..7]]
    b[i] = __builtin_shufflevector(v[2 * i], v[2 * i + 1], 0, 1, 2, 3, 8, 9, 10, 11) +
           __builtin_shufflevector(v[2 * i], v[2 * i + 1], 4, 5, 6, 7, 12, 13, 14, 15);
  for (int i = 0; i < 2; ++i)  // + the pairs 2 apart
    c[i] = __builtin_shufflevector(b[2 * i], b[2 * i + 1], 0, 1, 8, 9, 4, 5, 12, 13) +
           __builtin_shufflevector(b[2 * i], b[2 * i + 1], 2, 3, 10, 11, 6, 7, 14, 15);
  const Vec d = __builtin_shufflevector(c[0], c[1], 0, 8, 2, 10, 4, 12, 6, 14) +
                __builtin_shufflevector(c[0], c[1], 1, 9, 3, 11, 5, 13, 7, 15);
  constexpr int kLane[8] = {0, 4, 2, 6, 1, 5, 3, 7};  // d's lane of each input
  for (int i = 0; i < 8; ++i) out[i] = d[kLane[i]];
#else
  for (int i = 0; i < 8; ++i) out[i] = HSum(v[i]);
#endif
}

// Copies 16 floats (64 bytes) from src to a 64-byte aligned dst past the caches where the
// CPU has streaming stores: the outputs are written once, several MB of them, and a
// normal store first reads each line. The writer fences (StreamFence) before it is done.
template <typename E>
inline void StreamLine(E* dst, const E* src) {
#if defined(__AVX__)
  if constexpr (sizeof(E) == 4) {  // float or int32, as bits
    float* d = reinterpret_cast<float*>(dst);
    const float* s = reinterpret_cast<const float*>(src);
    _mm256_stream_ps(d, _mm256_load_ps(s));
    _mm256_stream_ps(d + 8, _mm256_load_ps(s + 8));
    return;
  }
#endif
  std::memcpy(dst, src, 64);
}

inline void StreamFence() {
#if defined(__AVX__)
  _mm_sfence();
#endif
}

template <typename Vec>
inline bool AnyLane(Vec m) {
#if defined(__AVX__)
  if constexpr (sizeof(Vec) == 32) {
    const __m256i v = reinterpret_cast<__m256i>(m);
    return !_mm256_testz_si256(v, v);  // one vptest
  }
#endif
  using E = std::remove_reference_t<decltype(m[0])>;
  E b[kLanes];
  std::memcpy(b, &m, sizeof(b));
  E acc = 0;
  for (int i = 0; i < kLanes; ++i) acc |= b[i];
  return acc != 0;
}

// Lane-wise select by mask bits: (m & v), v where m is -1, +0 where m is 0 (a NaN or inf
// in v does not survive a zero lane, unlike a multiplication by 0).
template <typename V, typename M>
inline V And(M m, V v) {
  return (V)(m & (M)v);  // generic vector casts reinterpret the bits
}

// 2^y for y <= 0 (0 where y > 0, which the callers skip like a faint splat). float:
// 2^n * p(f) with n = round(y), |f| <= 1/2 and p a degree-5 polynomial fitted to 2^f for
// the least maximum relative error with p(0) = 1 exactly, branch-free on whole vectors;
// libm's exp2f does not vectorise. Evaluated by Estrin's scheme it is off by at most 2.0e-7
// relative in float over [-125, 0] (steps of 1e-6; by Horner's 1.6e-7, the degree-6 Taylor
// polynomial before it 2.4e-7), and the passes are about 4 % faster for the shorter chain.
// double keeps std::exp2 per lane, which the float64 gradient checks hold to 1e-12.
inline f32x8 Exp2NonPositive(f32x8 y) {
  const i32x8 pos = y > 0.0f;
  y = y < -125.0f ? Bcast<f32x8>(-125.0f) : y;
#if defined(__AVX__)
  // One rounding instruction where the addition trick below takes two dependent steps.
  const f32x8 n = reinterpret_cast<f32x8>(_mm256_round_ps(reinterpret_cast<__m256>(y), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC));
  const f32x8 f = y - n;
  const i32x8 zbits = reinterpret_cast<i32x8>(_mm256_cvtps_epi32(reinterpret_cast<__m256>(n)));  // n
#else
  const f32x8 z = y + 12582912.0f;  // 1.5 2^23: round to nearest, n in the low mantissa bits
  const f32x8 f = y - (z - 12582912.0f);
  const i32x8 zbits = (i32x8)z;  // 0x4B400000 + n
#endif
  // Estrin's scheme, not Horner's: the passes wait on this value (alpha, then T), and
  // three multiply-adds in a row instead of five make that wait shorter.
  const f32x8 f2 = f * f;
  const f32x8 p01 = f * 6.9314688444137573e-1f + 1.0f;
  const f32x8 p23 = f * 5.5508900433778763e-2f + 2.4022237956523895e-1f;
  const f32x8 p45 = f * 1.3219461543485522e-3f + 9.6716992557048798e-3f;
  const f32x8 p = (p45 * f2 + p23) * f2 + p01;
  // zbits is n, or 0x4B400000 + n whose constant part drops out when shifted by 23.
  const i32x8 bits = (zbits + 127) << 23;
  return And(~pos, p * (f32x8)bits);
}

inline f64x8 Exp2NonPositive(f64x8 y) {
  for (int i = 0; i < kLanes; ++i) y[i] = y[i] > 0.0 ? 0.0 : std::exp2(y[i]);
  return y;
}

constexpr double kLog2e = 1.44269504088896340736;
constexpr double kMinAlpha = 1.0 / 255.0;
constexpr double kMaxAlpha = 0.99;
constexpr double kMinTransmittance = 1e-4;

// ---------------------------------------------------------------------------------------
// Depth order and tile lists

struct Rect {
  int x0, y0, x1, y1;  // tile indices, half-open
  bool empty() const { return x0 >= x1 || y0 >= y1; }
  int64_t area() const { return empty() ? 0 : int64_t(x1 - x0) * (y1 - y0); }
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

// The pieces a serial pass over `count` items is cut into for the pool: at least `grain`
// items each, at most one per thread. The results below never depend on it.
inline int64_t Pieces(int64_t count, const Pool& pool, int64_t grain = 8192) {
  return std::max<int64_t>(1, std::min<int64_t>(pool.threads(), count / grain));
}

// [begin, end) of piece c of `pieces` over `count` items.
inline std::pair<int64_t, int64_t> PieceRange(int64_t count, int64_t pieces, int64_t c) {
  return {count * c / pieces, count * (c + 1) / pieces};
}

// Indices of the Gaussians that touch at least one tile, sorted front to back by depth
// (ties by index, so that the order is deterministic and matches the reference).
// LSD radix sort on (key, index) pairs: a comparison sort of 200k floats alone costs more
// than the blending of a small image. Stable, and cut into pieces for the pool (one
// histogram per piece, pieces scattered in order), so that the order is the same for any
// number of threads.
template <typename T>
int64_t DepthOrder(int64_t n, const T* depths, const int32_t* rects, int tiles_x, int tiles_y, int32_t* order,
                   Scratch* scratch = nullptr, const Pool& pool = Pool()) {
  std::unique_ptr<Scratch> own;
  if (!scratch) scratch = (own = std::make_unique<Scratch>()).get();
  uint64_t* keys = Grow(scratch->keys, n);
  uint64_t* keys2 = Grow(scratch->keys2, n);
  int32_t* idx = Grow(scratch->idx, n);
  int32_t* idx2 = Grow(scratch->idx2, n);
  constexpr int kBits = 11;
  constexpr int kBuckets = 1 << kBits;
  constexpr int kPasses = (sizeof(T) * 8 + kBits - 1) / kBits;
  // The Gaussians with a tile and a finite depth, in index order: counted per piece, then
  // written at each piece's offset.
  const int64_t pn = Pieces(n, pool);
  auto keep = [&](int64_t g) {
    return !ClampedRect(rects, g, tiles_x, tiles_y).empty() && std::isfinite(depths[g]);
  };
  std::vector<int64_t> kept(pn + 1, 0);
  pool.For(pn, [&](int, int64_t c) {
    const auto [b, e] = PieceRange(n, pn, c);
    int64_t k = 0;
    for (int64_t g = b; g < e; ++g) k += keep(g);
    kept[c + 1] = k;
  });
  for (int64_t c = 0; c < pn; ++c) kept[c + 1] += kept[c];
  const int64_t m = kept[pn];
  pool.For(pn, [&](int, int64_t c) {
    const auto [b, e] = PieceRange(n, pn, c);
    int64_t k = kept[c];
    for (int64_t g = b; g < e; ++g)
      if (keep(g)) {
        keys[k] = SortableKey(depths[g]);
        idx[k++] = static_cast<int32_t>(g);
      }
  });
  const int64_t pm = Pieces(m, pool);
  int64_t* hist = Grow(scratch->counts, static_cast<size_t>(pm * kBuckets));  // [piece][bucket]
  for (int pass = 0; pass < kPasses; ++pass) {
    const int shift = pass * kBits;
    pool.For(pm, [&](int, int64_t c) {
      int64_t* h = hist + c * kBuckets;
      std::fill(h, h + kBuckets, 0);
      const auto [b, e] = PieceRange(m, pm, c);
      for (int64_t i = b; i < e; ++i) ++h[(keys[i] >> shift) & (kBuckets - 1)];
    });
    // Skip passes where every key falls into one bucket (common for the high bits).
    bool one_bucket = false;
    for (int bk = 0; bk < kBuckets && !one_bucket; ++bk) {
      int64_t total = 0;
      for (int64_t c = 0; c < pm; ++c) total += hist[c * kBuckets + bk];
      one_bucket = total == m;
    }
    if (one_bucket) continue;
    // Where each piece's keys of each bucket go: buckets in order, pieces in order within.
    int64_t sum = 0;
    for (int bk = 0; bk < kBuckets; ++bk)
      for (int64_t c = 0; c < pm; ++c) {
        const int64_t h = hist[c * kBuckets + bk];
        hist[c * kBuckets + bk] = sum;
        sum += h;
      }
    pool.For(pm, [&](int, int64_t c) {
      int64_t* h = hist + c * kBuckets;
      const auto [b, e] = PieceRange(m, pm, c);
      for (int64_t i = b; i < e; ++i) {
        const int64_t dst = h[(keys[i] >> shift) & (kBuckets - 1)]++;
        keys2[dst] = keys[i];
        idx2[dst] = idx[i];
      }
    });
    std::swap(keys, keys2);
    std::swap(idx, idx2);
  }
  std::copy(idx, idx + m, order);
  std::fill(order + m, order + n, -1);
  return m;
}

// Per-tile lists of Gaussian indices, each front to back (filled in depth order).
// With `per_gaussian` (the backward), also where each Gaussian sits in them: its k-th
// (in depth order) intersections, tiles in row-major order of its rectangle, are list
// entries gslot[gstart[k] ...].
struct TileLists {
  const int64_t* offsets = nullptr;  // [tiles + 1]
  const int32_t* ids = nullptr;      // [offsets[tiles]]
  const int64_t* gstart = nullptr;   // [m + 1]
  const int64_t* gslot = nullptr;    // [offsets[tiles]]
  int64_t m = 0;                     // Gaussians in the order
  int64_t size() const { return m ? gstart ? gstart[m] : -1 : 0; }
};

// Built in pieces of the depth order (each piece counts its entries per tile, then writes
// them after the earlier pieces' entries of that tile), which gives the serial lists.
TileLists BuildTileLists(const int32_t* order, int64_t n, const int32_t* rects, int tiles_x, int tiles_y,
                         Scratch& s, bool per_gaussian, const Pool& pool = Pool()) {
  TileLists lists;
  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  int64_t m = 0;
  while (m < n && order[m] >= 0) ++m;
  const int64_t pm = Pieces(m, pool);
  // Per piece and tile: the count, then where the piece's entries of that tile start.
  int64_t* fill = Grow(s.fill, static_cast<size_t>(pm * tiles));
  int64_t* offsets = Grow(s.offsets, tiles + 1);
  std::vector<int64_t> area(pm + 1, 0);  // intersections per piece, then their prefix
  // The rectangles in depth order, for the second pass: the reads by order are random.
  Rect* sorted = reinterpret_cast<Rect*>(Grow(s.rects, 4 * m));
  static_assert(sizeof(Rect) == 4 * sizeof(int32_t));
  pool.For(pm, [&](int, int64_t c) {
    int64_t* cnt = fill + c * tiles;
    std::fill(cnt, cnt + tiles, 0);
    const auto [b, e] = PieceRange(m, pm, c);
    constexpr int64_t kAhead = 16;
    int64_t a = 0;
    for (int64_t k = b; k < e; ++k) {
      if (k + kAhead < e) __builtin_prefetch(rects + 4 * static_cast<int64_t>(order[k + kAhead]));
      const Rect r = sorted[k] = ClampedRect(rects, order[k], tiles_x, tiles_y);
      a += r.area();
      for (int ty = r.y0; ty < r.y1; ++ty)
        for (int tx = r.x0; tx < r.x1; ++tx) ++cnt[static_cast<int64_t>(ty) * tiles_x + tx];
    }
    area[c + 1] = a;
  });
  int64_t total = 0;
  for (int64_t t = 0; t < tiles; ++t) {
    offsets[t] = total;
    for (int64_t c = 0; c < pm; ++c) {
      const int64_t k = fill[c * tiles + t];
      fill[c * tiles + t] = total;
      total += k;
    }
  }
  offsets[tiles] = total;
  for (int64_t c = 0; c < pm; ++c) area[c + 1] += area[c];
  int32_t* ids = Grow(s.ids, total);
  int64_t* gstart = per_gaussian ? Grow(s.gstart, m + 1) : nullptr;
  int64_t* gslot = per_gaussian ? Grow(s.gslot, total) : nullptr;
  pool.For(pm, [&](int, int64_t c) {
    int64_t* at = fill + c * tiles;
    const auto [b, e] = PieceRange(m, pm, c);
    int64_t j = area[c];
    for (int64_t k = b; k < e; ++k) {
      const int32_t g = order[k];
      const Rect r = sorted[k];
      if (gstart) gstart[k] = j;
      for (int ty = r.y0; ty < r.y1; ++ty)
        for (int tx = r.x0; tx < r.x1; ++tx) {
          const int64_t e2 = at[static_cast<int64_t>(ty) * tiles_x + tx]++;
          ids[e2] = g;
          if (gslot) gslot[j++] = e2;
        }
    }
  });
  if (gstart) gstart[m] = area[pm];
  lists.offsets = offsets;
  lists.ids = ids;
  lists.gstart = gstart;
  lists.gslot = gslot;
  lists.m = m;
  return lists;
}

// A projected Gaussian as the blending loop needs it.
template <typename T>
struct Splat {
  T mx, my, a, b, c, o;
  T inv_a;
  T k2;                    // alpha >= 1/255 needs d^T conic d <= k2 = 2 log(255 o)
  T qa, qb, qc;            // log2 e power = (qa dx + qb dy) dx + qc dy^2
  int px0, py0, px1, py1;  // inclusive pixel box where alpha >= 1/255 is possible
  bool live;
  bool finite;             // a, b, c, o finite (then alpha is finite on every pixel)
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
  s.qa = T(-0.5 * kLog2e) * s.a;
  s.qb = T(-kLog2e) * s.b;
  s.qc = T(-0.5 * kLog2e) * s.c;
  s.live = false;
  s.finite = std::isfinite(s.a) && std::isfinite(s.b) && std::isfinite(s.c) && std::isfinite(s.o);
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
inline bool AllFinite(const T* v, int64_t count) {
  // By the bits, so that it vectorises: finite iff |v| < inf as integers.
  using U = std::conditional_t<sizeof(T) == 4, uint32_t, uint64_t>;
  constexpr U kAbs = ~U(0) >> 1;
  const T inf = std::numeric_limits<T>::infinity();
  U inf_bits, m = 0;
  std::memcpy(&inf_bits, &inf, sizeof(U));
  for (int64_t i = 0; i < count; ++i) {
    U u;
    std::memcpy(&u, v + i, sizeof(U));
    m = std::max<U>(m, u & kAbs);
  }
  return m < inf_bits;
}

#define UDGS_PREPARE_SPLATS_BY_RECTS 1  // this signature, for ffi/bench/harness.cc
// The splats of (at least) the Gaussians in the tile lists: all those that touch a tile,
// in index order (sequential reads and writes; the depth order is random in memory).
// With `feats`, .finite also says that the Gaussian's features are finite.
template <typename T>
Splat<T>* PrepareSplats(int64_t n, const T* means2d, const T* conics, const T* opac, const int32_t* rects, int W,
                        int H, Scratch& scratch, const Pool& pool, const T* feats = nullptr, int64_t F = 0) {
  static_assert(sizeof(Splat<float>) == 64);  // one cache line (aligned below)
  unsigned char* raw = Grow(scratch.splats, n * sizeof(Splat<T>) + 64);
  Splat<T>* splats = reinterpret_cast<Splat<T>*>((reinterpret_cast<uintptr_t>(raw) + 63) & ~uintptr_t(63));
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  const int64_t chunk = 8192;
  pool.For((n + chunk - 1) / chunk, [&](int, int64_t c) {
    for (int64_t g = c * chunk; g < std::min(n, (c + 1) * chunk); ++g) {
      if (ClampedRect(rects, g, tiles_x, tiles_y).empty()) continue;
      splats[g] = PrepareSplat(means2d, conics, opac, g, W, H);
      if (feats) splats[g].finite = splats[g].finite && AllFinite(feats + g * F, F);
    }
  });
  return splats;
}

// The 8-pixel windows of a splat (clipped to a tile), shared by the three passes so that
// they evaluate alpha with the same arithmetic and therefore agree on every threshold.
//
// Row py of the splat touches the pixels of the span [lo, hi] of the ellipse
// d^T conic d <= k2 (clipped to the box; 0.01 px of slack covers rounding in the
// evaluation of power), outside which alpha < 1/255. A span that fits in 8 pixels gets
// one window placed over it, clamped inside the tile's 16 pixels of state, a wider one the
// two halves of the tile row. The spans of all rows come from one vector pass.
//
// For a splat with finite a, b, c, o (all of them in practice) the passes do not mask the
// lanes of a window outside the span: alpha < 1/255 there (that is what the span is), so
// the alpha test already skips them, which gives the image of evaluating all 256 pixels
// of the tile. Pixels of a tile outside the image are never blended (their tile state
// says so). Otherwise (`exact`) they also mask by the span, as evaluating only the span.
template <typename T>
struct WindowList {
  static constexpr int kMax = 2 * kTile;
  // Window i exists where bit i is set: i < 16 the first window of row py0 + i, i >= 16
  // the second (right) half of row py0 + i - 16 where the span needs both halves.
  uint32_t bits = 0;
  alignas(64) int32_t p[kMax];             // first pixel in the tile state (row * 16 + column)
  alignas(64) int32_t lo[kMax], hi[kMax];  // the span, relative to the window's first pixel
  alignas(64) T dx0[kMax];                 // wx - mx
  alignas(64) T dy[kTile], dyy[kTile];     // per row: dy, dy^2
  alignas(64) T qy[kTile], qyy[kTile];     // log2 e power = (qa dx + qy) dx + qyy
};

// Bit i set where lane i of the mask is set.
template <typename M>
inline uint32_t MaskBits(const M& m) {
#if defined(__AVX__)
  if constexpr (sizeof(M) == 32) return static_cast<uint32_t>(_mm256_movemask_ps(reinterpret_cast<__m256>(m)));
#endif
  uint32_t bits = 0;
  for (int i = 0; i < kLanes; ++i) bits |= static_cast<uint32_t>(m[i] != 0) << i;
  return bits;
}

template <typename T>
inline uint32_t BuildWindows(const Splat<T>& s, int x0, int y0, WindowList<T>& wl) {
  using M = typename Lanes<T>::M;
  using MI = typename Lanes<T>::MI;
  alignas(64) MI first[kTile], second[kTile];
  const int rows = s.py1 - s.py0 + 1;
  const T bb = s.b * s.b, px0m = T(s.px0) - 1, px1p = T(s.px1) + 1;
  const int xr = x0 + kLanes;  // the right half
  const T dxr = T(xr) - s.mx;
  uint32_t bits = 0;
  // Blocks of 8 rows of a fixed trip count, so that they compile to whole vectors; rows
  // past py1 get no window.
  for (int r0 = 0; r0 < rows; r0 += kLanes) {
    for (int r = r0; r < r0 + kLanes; ++r) {
      const T dy = T(s.py0 + r) - s.my;
      const T disc = bb * dy * dy - s.a * (s.c * dy * dy - s.k2);
      const T root = std::sqrt(disc >= T(0) ? disc : T(0)), centre = -s.b * dy;
      const T xl = s.mx + (centre - root) * s.inv_a - T(0.01), xh = s.mx + (centre + root) * s.inv_a + T(0.01);
      const T cl = std::ceil(xl), fh = std::floor(xh);
      const int32_t l = std::max(s.px0, static_cast<int32_t>(cl < px0m ? px0m : cl));  // std::max / std::min
      const int32_t h = std::min(s.px1, static_cast<int32_t>(px1p < fh ? px1p : fh));
      const bool valid = disc >= T(0) && l <= h && r < rows;
      const bool wide = h - l >= kLanes;
      const int32_t wx = wide ? x0 : std::min(l, x0 + kTile - kLanes);
      const int32_t row = (s.py0 + r - y0) * kTile - x0;
      wl.p[r] = row + wx;
      wl.p[kTile + r] = row + xr;
      wl.lo[r] = l - wx;
      wl.hi[r] = h - wx;
      wl.lo[kTile + r] = l - xr;
      wl.hi[kTile + r] = h - xr;
      wl.dx0[r] = T(wx) - s.mx;
      wl.dx0[kTile + r] = dxr;
      wl.dy[r] = dy;
      wl.dyy[r] = dy * dy;
      wl.qy[r] = s.qb * dy;
      wl.qyy[r] = s.qc * dy * dy;
      first[r] = valid ? MI(-1) : MI(0);
      second[r] = valid && wide ? MI(-1) : MI(0);
    }
    bits |= MaskBits(Load<M>(first + r0)) << r0 | MaskBits(Load<M>(second + r0)) << (kTile + r0);
  }
  wl.bits = bits;
  return bits;
}

// One window of a splat: dx of its pixels (lane i is pixel wx + i) and exp(power)
// (0 where power > 0, which is skipped like a faint splat).
template <typename T>
struct Window {
  using V = typename Lanes<T>::V;
  V dx, gauss;
};

template <typename T>
inline Window<T> EvalWindow(const Splat<T>& s, const WindowList<T>& wl, int i) {
  using V = typename Lanes<T>::V;
  Window<T> w;
  const int r = i % kTile;
  w.dx = LaneIndex<V>() + wl.dx0[i];
  const V y = (s.qa * w.dx + wl.qy[r]) * w.dx + wl.qyy[r];
  w.gauss = Exp2NonPositive(y);
  return w;
}

// The span mask of window i (the `exact` evaluation).
template <typename T>
inline typename Lanes<T>::M SpanMask(const WindowList<T>& wl, int i) {
  using M = typename Lanes<T>::M;
  using MI = typename Lanes<T>::MI;
  const M xi = LaneIndex<M>();
  return (xi >= MI(wl.lo[i])) & (xi <= MI(wl.hi[i]));
}

template <typename T>
inline typename Lanes<T>::V Min(typename Lanes<T>::V v, T t) {
  return t < v ? Bcast<typename Lanes<T>::V>(t) : v;  // std::min(v, t), lane-wise
}

// Per-worker tile state of `count` T values: kF = 4 (colour + depth) fits on the stack
// (`local`), other F use per-worker scratch.
template <typename T, size_t kLocal>
struct TileBuffer {
  alignas(64) T local[kLocal > 0 ? kLocal : 1];
  T* p;
  TileBuffer(Scratch& s, int worker, size_t count) {
    p = count <= kLocal ? local : WorkerBuffer<T>(s, worker, count);
  }
};

// ---------------------------------------------------------------------------------------
// Forward

template <typename T, int kF>
void Forward(int64_t n, int64_t F_, int W, int H, const T* means2d, const T* conics, const T* opac,
             const T* feats, const T* depths, const int32_t* rects, T* out, T* final_t, int32_t* last,
             int32_t* n_touched, int32_t* order, const Pool& pool = Pool()) {
  using V = typename Lanes<T>::V;
  using M = typename Lanes<T>::M;
  using MI = typename Lanes<T>::MI;
  const int64_t F = kF > 0 ? kF : F_;  // compile-time for the common F = 4 (colour + depth)
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  ScratchLease scratch;
  scratch->tile.resize(std::max<size_t>(scratch->tile.size(), pool.threads()));
  DepthOrder<T>(n, depths, rects, tiles_x, tiles_y, order, &*scratch, pool);
  const TileLists lists = BuildTileLists(order, n, rects, tiles_x, tiles_y, *scratch, false, pool);
  const Splat<T>* splats = PrepareSplats(n, means2d, conics, opac, rects, W, H, *scratch, pool, feats, F);
  std::fill(n_touched, n_touched + n, 0);

  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  pool.For(tiles, [&](int worker, int64_t tile) {
    const int tx = static_cast<int>(tile % tiles_x), ty = static_cast<int>(tile / tiles_x);
    const int x0 = tx * kTile, y0 = ty * kTile;
    const int x1 = std::min(x0 + kTile, W) - 1, y1 = std::min(y0 + kTile, H) - 1;
    const int npix = (x1 - x0 + 1) * (y1 - y0 + 1);
    // Tile state, pixel p = row * 16 + column; features [F][p]. trans is T while a pixel is
    // open (T >= 1e-4 then) and 0 once it has stopped or outside the image, so that a
    // stopped pixel takes w = alpha T = 0 from every later splat without a mask of its own;
    // t_stop keeps the T it stopped at (0 elsewhere) and stop_k the list position of the
    // splat it stopped before (the list's length while it has not). The backward and the
    // JVP take pixel p's contributions to be the splats before stop_k[p] with alpha >= 1/255.
    alignas(64) T trans[kTilePixels], t_stop[kTilePixels];
    alignas(64) MI stop_k[kTilePixels];
    TileBuffer<T, (kF > 0 ? kF : 1) * kTilePixels> acc(*scratch, worker, F * kTilePixels);
    for (int p = 0; p < kTilePixels; ++p) trans[p] = (p % kTile <= x1 - x0 && p / kTile <= y1 - y0) ? T(1) : T(0);
    const int64_t begin = lists.offsets[tile], end = lists.offsets[tile + 1];
    std::fill(t_stop, t_stop + kTilePixels, T(0));
    std::fill(stop_k, stop_k + kTilePixels, static_cast<MI>(end - begin));
    std::fill(acc.p, acc.p + F * kTilePixels, T(0));
    int64_t ndone = 0;
    WindowList<T> wl;

    for (int64_t k = begin; k < end && ndone < npix; ++k) {
      const int32_t g = lists.ids[k];
      if (k + 2 < end) {  // the splat after next's data, random in memory
        const int32_t gn = lists.ids[k + 2];
        __builtin_prefetch(splats + gn);
        __builtin_prefetch(feats + gn * F);
      }
      const Splat<T> s = ClipToTile(splats[g], x0, y0, x1, y1);
      if (!s.live) continue;
      const uint32_t windows = BuildWindows(s, x0, y0, wl);
      if (!windows) continue;
      const T* f = feats + g * F;
      M hits = {};  // lane counts (masks are -1), summed once per splat
      T* const accp = acc.p;
      V fv[kF > 0 ? kF : 1];  // the features as vectors (kF = 4; generic F reads f)
      for (int j = 0; j < kF; ++j) fv[j] = Bcast<V>(f[j]);
      // Pixels that stop at this splat (rare): they keep T and the list position.
      auto record_stops = [&](int p, M stop, V t) {
        ndone -= HSum(stop);
        Store(t_stop + p, stop ? t : Load<V>(t_stop + p));
        Store(stop_k + p, stop ? Bcast<M>(static_cast<MI>(k - begin)) : Load<M>(stop_k + p));
      };
      if (s.finite) {
        // alpha is finite on every pixel: a too faint alpha is made 0, which blends nothing
        // (w = 0, T unchanged), and T = 0 does the same for a stopped pixel or one outside
        // the image. Adding f * 0 leaves the other pixels as they were.
        for (uint32_t m = windows; m; m &= m - 1) {
          const int i = __builtin_ctz(m);
          const Window<T> win = EvalWindow(s, wl, i);
          const int p = wl.p[i];
          const V raw = Min<T>(s.o * win.gauss, T(kMaxAlpha));
          const V alpha = And(~(raw < T(kMinAlpha)), raw);
          const V t = Load<V>(trans + p);
          const V w = alpha * t;
          // T's update, one multiply on the chain from one splat to the next at a pixel: the
          // stores below take it as it is and only a stop (rare) rewrites it.
          const V test_t = t * (T(1) - alpha);
          Store(trans + p, test_t);
          const M stop = (test_t < T(kMinTransmittance)) & (t >= T(kMinTransmittance));
          const V wb = And(~stop, w);
          hits += wb > T(0);  // blended: alpha >= 1/255 and T >= 1e-4 make w > 0
          T* const ap = accp + p;
          for (int64_t j = 0; j < F; ++j) {
            T* aj = ap + j * kTilePixels;
            Store(aj, Load<V>(aj) + (kF > 0 ? fv[j] : Bcast<V>(f[j])) * wb);
          }
          if (AnyLane(stop)) {
            record_stops(p, stop, t);
            Store(trans + p, And(~stop, test_t));
          }
        }
      } else {
        // A NaN or inf somewhere: only the pixels of the span that pass the tests are
        // touched (a NaN alpha or T stays open, as the scalar `alpha < 1/255` test let it).
        for (uint32_t m = windows; m; m &= m - 1) {
          const int i = __builtin_ctz(m);
          const Window<T> win = EvalWindow(s, wl, i);
          const int p = wl.p[i];
          const V alpha = Min<T>(s.o * win.gauss, T(kMaxAlpha));
          const V t = Load<V>(trans + p);
          const M open = ~(t <= T(0)) & ~(alpha < T(kMinAlpha)) & SpanMask(wl, i);
          const V w = alpha * t;
          const V test_t = t * (T(1) - alpha);
          const M stop = open & (test_t < T(kMinTransmittance));
          const M blend = open & ~stop;
          hits += blend;
          for (int64_t j = 0; j < F; ++j) {
            T* aj = accp + j * kTilePixels + p;
            const V a = Load<V>(aj);
            Store(aj, blend ? a + f[j] * w : a);
          }
          if (AnyLane(stop)) record_stops(p, stop, t);
          Store(trans + p, blend ? test_t : (stop ? V{} : t));
        }
      }
      const int64_t h = -HSum(hits);
      if (h) __atomic_fetch_add(&n_touched[g], static_cast<int32_t>(h), __ATOMIC_RELAXED);
    }
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const int p = (py - y0) * kTile + (px - x0);
        const int64_t o = static_cast<int64_t>(py) * W + px;
        final_t[o] = trans[p] + t_stop[p];  // one of the two is 0
        last[o] = static_cast<int32_t>(stop_k[p]);
        for (int64_t j = 0; j < F; ++j) out[o * F + j] = acc.p[j * kTilePixels + p];
      }
  });
}

// ---------------------------------------------------------------------------------------
// Backward
//
// Back to front over each tile's list from its largest blend bound, undoing the forward's
// transmittance (T_before = T_after / (1 - alpha)) and carrying, per pixel, the features
// blended behind as one number: A = sum_j dL/dout_j rest_j. The cotangent dL/dout is fixed
// along the list, so rest_j <- alpha f_j + (1 - alpha) rest_j gives A <- A + alpha (g.f - A),
// and the alpha gradient needs only g.f - A = sum_j dL/dout_j (f_j - rest_j): one value per
// pixel of state and one multiply-add per feature, not F planes read and written. Per
// Gaussian and tile the gradient sums are kept as lane vectors, in a form with few live
// values: with dlp = dL/dpower = dL/dalpha * raw (0 where the 0.99 clamp is active),
//   d a = -1/2 sum dx^2 dlp,  d b = -sum dx dy dlp,  d c = -1/2 sum dy^2 dlp,
//   d mx = a sum dx dlp + b sum dy dlp,  d my = c sum dy dlp + b sum dx dlp,
// summed over lanes once per (tile, Gaussian) into that pair's slot. The lanes carry
// u = dlp / o = dL/dalpha G (dL/do = sum u), the factor o is applied to the lane sums.

template <typename T, int kF>
void Backward(int64_t n, int64_t F_, int W, int H, const T* means2d, const T* conics, const T* opac,
              const T* feats, const int32_t* rects, const int32_t* order, const T* final_t,
              const int32_t* last, const T* g_out, const T* g_alpha, T* g_means2d, T* g_conics,
              T* g_opac, T* g_feats, const Pool& pool = Pool()) {
  using V = typename Lanes<T>::V;
  using M = typename Lanes<T>::M;
  using MI = typename Lanes<T>::MI;
  const int64_t F = kF > 0 ? kF : F_;
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  ScratchLease scratch;
  scratch->tile.resize(std::max<size_t>(scratch->tile.size(), pool.threads()));
  const TileLists lists = BuildTileLists(order, n, rects, tiles_x, tiles_y, *scratch, true, pool);
  const Splat<T>* splats = PrepareSplats(n, means2d, conics, opac, rects, W, H, *scratch, pool, feats, F);
  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  const int64_t stride = 6 + F;  // mx, my, a, b, c, o, feats...
  T* slots = GrowAs<T>(scratch->slots, static_cast<size_t>(lists.offsets[tiles] * stride));

  pool.For(tiles, [&](int worker, int64_t tile) {
    const int tx = static_cast<int>(tile % tiles_x), ty = static_cast<int>(tile / tiles_x);
    const int x0 = tx * kTile, y0 = ty * kTile;
    const int x1 = std::min(x0 + kTile, W) - 1, y1 = std::min(y0 + kTile, H) - 1;
    const V zero = {};
    alignas(64) T trans[kTilePixels], ga[kTilePixels];
    alignas(64) MI last_k[kTilePixels];
    // dL/dout [F][p]; the feature gradient accumulators, F vectors, are locals (registers)
    // for kF = 4. rest_dot [p] is A above.
    alignas(64) T rest_dot[kTilePixels];
    TileBuffer<T, (kF > 0 ? kF * kTilePixels : 0)> buf(
        *scratch, worker, static_cast<size_t>(F * kTilePixels + (kF > 0 ? 0 : F * kLanes)));
    T* gpix = buf.p;
    V gf_local[kF > 0 ? kF : 1];
    V* gf = kF > 0 ? gf_local : reinterpret_cast<V*>(gpix + F * kTilePixels);  // 64-byte aligned
    std::fill(trans, trans + kTilePixels, T(0));
    std::fill(ga, ga + kTilePixels, T(0));
    std::fill(last_k, last_k + kTilePixels, MI(0));
    std::fill(rest_dot, rest_dot + kTilePixels, T(0));
    std::fill(gpix, gpix + F * kTilePixels, T(0));
    int32_t max_last = 0;
    bool finite = true;  // of the tile state; see `exact` below
    const int np = x1 - x0 + 1;
    for (int py = y0; py <= y1; ++py) {
      const int p = (py - y0) * kTile;
      const int64_t o = static_cast<int64_t>(py) * W + x0;
      for (int i = 0; i < np; ++i) {
        trans[p + i] = final_t[o + i];
        // dL/dalpha_i through T_final = prod (1 - alpha_j) is g_alpha T_final / (1 - alpha_i):
        // the numerator is constant along the list.
        ga[p + i] = g_alpha[o + i] * final_t[o + i];
        last_k[p + i] = static_cast<MI>(last[o + i]);
        max_last = std::max(max_last, last[o + i]);
        for (int64_t j = 0; j < F; ++j) gpix[j * kTilePixels + p + i] = g_out[(o + i) * F + j];
      }
      finite = finite && AllFinite(trans + p, np) && AllFinite(ga + p, np) && AllFinite(g_out + o * F, np * F);
    }
    const int64_t begin = lists.offsets[tile], count = lists.offsets[tile + 1] - begin;
    T* tslots = slots + begin * stride;
    std::fill(tslots + max_last * stride, tslots + count * stride, T(0));  // behind every pixel's bound
    WindowList<T> wl;
    for (int64_t kk = max_last - 1; kk >= 0; --kk) {
      T* slot = tslots + kk * stride;
      const int32_t g = lists.ids[begin + kk];
      if (kk > 1) {  // the splat after next's data, random in memory
        const int32_t gn = lists.ids[begin + kk - 2];
        __builtin_prefetch(splats + gn);
        __builtin_prefetch(feats + gn * F);
      }
      const Splat<T> s = ClipToTile(splats[g], x0, y0, x1, y1);
      std::fill(slot, slot + stride, T(0));
      if (!s.live) continue;
      const uint32_t windows = BuildWindows(s, x0, y0, wl);
      if (!windows) continue;
      const T* f = feats + g * F;
      V sx = zero, sy = zero, sxx = zero, sxy = zero, syy = zero, sop = zero;
      for (int64_t j = 0; j < F; ++j) gf[j] = zero;
      const M kth = Bcast<M>(static_cast<MI>(kk));
      V fv[kF > 0 ? kF : 1];
      for (int j = 0; j < kF; ++j) fv[j] = Bcast<V>(f[j]);
      auto undo_windows = [&](auto exact_tag) {
        constexpr bool kExact = decltype(exact_tag)::value;
        for (uint32_t m = windows; m; m &= m - 1) {
          const int i = __builtin_ctz(m);
          const Window<T> win = EvalWindow(s, wl, i);
          const int p = wl.p[i];
          const int r = i % kTile;
          const T dy = wl.dy[r];
          const V raw = s.o * win.gauss;
          const V alpha = Min<T>(raw, T(kMaxAlpha));
          M use = (kth < Load<M>(last_k + p)) & ~(alpha < T(kMinAlpha));
          if constexpr (kExact) use &= SpanMask(wl, i);
          const V t_after = Load<V>(trans + p);
          V gdotf = zero;  // sum_j dL/dout_j f_j
          const V a_behind = Load<V>(rest_dot + p);
          V dl_dalpha;
          if constexpr (kExact) {
            const V one_minus = T(1) - alpha;
            const V t_before = t_after / one_minus;
            const V w = alpha * t_before;
            for (int64_t j = 0; j < F; ++j) {
              const V gj = Load<V>(gpix + j * kTilePixels + p);
              gdotf += gj * f[j];
              gf[j] += use ? w * gj : zero;
            }
            const V rg = gdotf - a_behind;  // sum_j dL/dout_j (f_j - rest_j)
            Store(rest_dot + p, use ? a_behind + alpha * rg : a_behind);
            dl_dalpha = Load<V>(ga + p) / one_minus + rg * t_before;
            Store(trans + p, use ? t_before : t_after);
          } else {
            // Everything finite: the pixels not blended see alpha = 0, which leaves
            // their state as it is and adds 0 to the sums.
            const V au = And(use, alpha);
            const V inv = T(1) / (T(1) - au);
            const V t_before = t_after * inv;
            const V w = au * t_before;
            for (int64_t j = 0; j < F; ++j) {
              const V gj = Load<V>(gpix + j * kTilePixels + p);
              gdotf += gj * (kF > 0 ? fv[j] : Bcast<V>(f[j]));
              gf[j] += w * gj;
            }
            const V rg = gdotf - a_behind;
            Store(rest_dot + p, a_behind + au * rg);
            dl_dalpha = Load<V>(ga + p) * inv + rg * t_before;
            Store(trans + p, t_before);
          }
          // u = dL/dalpha G where the clamp is not active: dL/do = sum u, dlp = o u.
          const M pass = use & (raw <= T(kMaxAlpha));
          const V u = And(pass, dl_dalpha * win.gauss);
          sop += u;
          const V xu = win.dx * u;
          sx += xu;
          sxx += win.dx * xu;
          sxy += dy * xu;
          sy += dy * u;
          syy += wl.dyy[r] * u;
        }
      };
      // The state of pixels not blended must stay as it is, also where it is NaN: a splat
      // or cotangent that is not finite, and every splat in front of it, take the exact path.
      finite = finite && s.finite;
      if (finite) undo_windows(std::false_type{});
      else undo_windows(std::true_type{});
      const V sums_in[8] = {sx, sy, sxx, sxy, syy, sop, F > 0 ? gf[0] : zero, F > 1 ? gf[1] : zero};
      T sums[8];
      HSum8(sums_in, sums);
      const T Sx = s.o * sums[0], Sy = s.o * sums[1];  // the sums of dlp dx, dlp dy
      slot[0] = s.a * Sx + s.b * Sy;
      slot[1] = s.c * Sy + s.b * Sx;
      slot[2] = T(-0.5) * (s.o * sums[2]);
      slot[3] = -(s.o * sums[3]);
      slot[4] = T(-0.5) * (s.o * sums[4]);
      slot[5] = sums[5];
      for (int64_t j = 0; j < std::min<int64_t>(F, 2); ++j) slot[6 + j] = sums[6 + j];
      for (int64_t j = 2; j < F; ++j) slot[6 + j] = HSum(gf[j]);
    }
  });

  // Per Gaussian, the sum of its slots in tile order (fixed, whatever ran where).
  std::fill(g_means2d, g_means2d + 2 * n, T(0));
  std::fill(g_conics, g_conics + 3 * n, T(0));
  std::fill(g_opac, g_opac + n, T(0));
  std::fill(g_feats, g_feats + F * n, T(0));
  const int64_t chunk = 2048;
  pool.For((lists.m + chunk - 1) / chunk, [&](int, int64_t c) {
    T acc[64];
    std::vector<T> acc_big;
    T* a = stride <= 64 ? acc : (acc_big.resize(stride), acc_big.data());
    for (int64_t k = c * chunk; k < std::min(lists.m, (c + 1) * chunk); ++k) {
      std::fill(a, a + stride, T(0));
      for (int64_t e = lists.gstart[k]; e < lists.gstart[k + 1]; ++e) {
        const T* sl = slots + lists.gslot[e] * stride;
        for (int64_t j = 0; j < stride; ++j) a[j] += sl[j];
      }
      const int64_t g = order[k];
      g_means2d[2 * g] = a[0];
      g_means2d[2 * g + 1] = a[1];
      g_conics[3 * g] = a[2];
      g_conics[3 * g + 1] = a[3];
      g_conics[3 * g + 2] = a[4];
      g_opac[g] = a[5];
      for (int64_t j = 0; j < F; ++j) g_feats[g * F + j] = a[6 + j];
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
// (the forward's blend bound: where p stopped) and alpha >= 1/255. Pixels not blended
// are left alone through selects, so a NaN of an unused pixel (NaN features) does not leak.

template <typename T, int kF>
void Jvp(int64_t n, int64_t F_, int64_t K, int W, int H, const T* means2d, const T* conics, const T* opac,
         const T* feats, const int32_t* rects, const int32_t* order, const int32_t* last, const T* t_means2d,
         const T* t_conics, const T* t_opac, const T* t_feats, T* d_out, T* d_alpha, const Pool& pool = Pool()) {
  using V = typename Lanes<T>::V;
  using M = typename Lanes<T>::M;
  using MI = typename Lanes<T>::MI;
  const int64_t F = kF > 0 ? kF : F_;
  if (K == 0) return;
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  ScratchLease scratch;
  scratch->tile.resize(std::max<size_t>(scratch->tile.size(), pool.threads()));
  const TileLists lists = BuildTileLists(order, n, rects, tiles_x, tiles_y, *scratch, false, pool);
  const Splat<T>* splats = PrepareSplats(n, means2d, conics, opac, rects, W, H, *scratch, pool);

  // Per Gaussian and tangent, d power as a polynomial in (dx, dy):
  //   d power = A dx^2 + B dy^2 + C dx dy + D dx + E dy,
  // then d opacity and d features: S = 6 + F numbers, contiguous per Gaussian so that the
  // tile loop reads one block.
  const int64_t S = 6 + F;
  T* coef = GrowAs<T>(scratch->slots, static_cast<size_t>(n * K * S));
  unsigned char* coef_finite = Grow(scratch->flags, n);  // and the features
  const int64_t chunk = 4096;
  pool.For((n + chunk - 1) / chunk, [&](int, int64_t c) {
    for (int64_t g = c * chunk; g < std::min(n, (c + 1) * chunk); ++g) {  // index order, see PrepareSplats
      if (ClampedRect(rects, g, tiles_x, tiles_y).empty()) continue;
      const T a = conics[3 * g], b = conics[3 * g + 1], cc = conics[3 * g + 2];
      for (int64_t k = 0; k < K; ++k) {
        const int64_t kg = k * n + g;
        const T dmx = t_means2d[2 * kg], dmy = t_means2d[2 * kg + 1];
        T* q = coef + (static_cast<int64_t>(g) * K + k) * S;
        q[0] = T(-0.5) * t_conics[3 * kg];
        q[1] = T(-0.5) * t_conics[3 * kg + 2];
        q[2] = -t_conics[3 * kg + 1];
        q[3] = a * dmx + b * dmy;
        q[4] = b * dmx + cc * dmy;
        q[5] = t_opac[kg];
        for (int64_t j = 0; j < F; ++j) q[6 + j] = t_feats[kg * F + j];
      }
      coef_finite[g] = AllFinite(coef + static_cast<int64_t>(g) * K * S, K * S) && AllFinite(feats + g * F, F);
    }
  });

  const int64_t tiles = static_cast<int64_t>(tiles_x) * tiles_y;
  const int64_t HW = static_cast<int64_t>(H) * W;
  pool.For(tiles, [&](int worker, int64_t tile) {
    // Tile state, tangent-major: dT[k][p] and dacc[k][j][p].
    T* dT = WorkerBuffer<T>(*scratch, worker, static_cast<size_t>(K * (F + 1) * kTilePixels));
    T* dacc = dT + K * kTilePixels;
    std::fill(dT, dT + K * (F + 1) * kTilePixels, T(0));
    const int tx = static_cast<int>(tile % tiles_x), ty = static_cast<int>(tile / tiles_x);
    const int x0 = tx * kTile, y0 = ty * kTile;
    const int x1 = std::min(x0 + kTile, W) - 1, y1 = std::min(y0 + kTile, H) - 1;
    alignas(64) T trans[kTilePixels];
    alignas(64) MI last_k[kTilePixels];
    std::fill(trans, trans + kTilePixels, T(1));
    std::fill(last_k, last_k + kTilePixels, MI(0));
    int32_t max_last = 0;
    for (int py = y0; py <= y1; ++py)
      for (int px = x0; px <= x1; ++px) {
        const int32_t l = last[static_cast<int64_t>(py) * W + px];
        last_k[(py - y0) * kTile + (px - x0)] = static_cast<MI>(l);
        max_last = std::max(max_last, l);
      }
    const int64_t begin = lists.offsets[tile];
    // Per window of the current splat, what the K tangents share: the monomials of
    // d power weighted by rm = o G (0 where the clamp is active or the pixel not blended),
    // gm = G likewise, and alpha, T, alpha T, 1 - alpha of the blended pixels (0, 0, 0, 1
    // elsewhere).
    struct Shared {
      V rxx, ryy, rxy, rx, ry, gm, tb, al, om, w;
      M use;
    };
    alignas(64) Shared sh[WindowList<T>::kMax];
    int32_t shp[WindowList<T>::kMax];
    WindowList<T> wl;
    bool finite = true;  // of the tile state; see the backward
    for (int32_t kk = 0; kk < max_last; ++kk) {
      const int32_t g = lists.ids[begin + kk];
      if (kk + 2 < max_last) {  // the splat after next's data, random in memory (K S numbers)
        const int32_t gn = lists.ids[begin + kk + 2];
        __builtin_prefetch(splats + gn);
        __builtin_prefetch(feats + gn * F);
        const char* cn = reinterpret_cast<const char*>(coef + static_cast<int64_t>(gn) * K * S);
        for (int64_t b = 0; b < K * S * int64_t(sizeof(T)); b += 64) __builtin_prefetch(cn + b);
      }
      const Splat<T> s = ClipToTile(splats[g], x0, y0, x1, y1);
      if (!s.live) continue;
      const uint32_t windows = BuildWindows(s, x0, y0, wl);
      if (!windows) continue;
      const T* f = feats + g * F;
      const T* cg = coef + static_cast<int64_t>(g) * K * S;
      const M kth = Bcast<M>(static_cast<MI>(kk));
      V fv[kF > 0 ? kF : 1];
      for (int j = 0; j < kF; ++j) fv[j] = Bcast<V>(f[j]);
      finite = finite && s.finite && coef_finite[g];
      int nb = 0;
      for (uint32_t m = windows; m; m &= m - 1) {
        const int i = __builtin_ctz(m);
        const Window<T> win = EvalWindow(s, wl, i);
        const int p = wl.p[i];
        // The forward's alpha here (same arithmetic, so the same thresholds), and which
        // pixels it was blended into.
        const V raw = s.o * win.gauss;
        const V alpha = Min<T>(raw, T(kMaxAlpha));
        M use = (kth < Load<M>(last_k + p)) & ~(alpha < T(kMinAlpha));
        if (!finite) use &= SpanMask(wl, i);
        if (!AnyLane(use)) continue;
        const M pass = use & (raw <= T(kMaxAlpha));  // the clamp's derivative, as in the backward
        const V rm = And(pass, raw), dx = win.dx, dy = Bcast<V>(wl.dy[i % kTile]);
        const V t = Load<V>(trans + p);
        Shared& b = sh[nb];
        b.gm = And(pass, win.gauss);
        b.rx = rm * dx;
        b.ry = rm * dy;
        b.rxx = b.rx * dx;
        b.rxy = b.rx * dy;
        b.ryy = b.ry * dy;
        b.al = And(use, alpha);
        b.tb = And(use, t);
        b.om = T(1) - b.al;
        b.w = b.al * b.tb;
        b.use = use;
        shp[nb++] = p;
        Store(trans + p, use ? b.tb * b.om : t);
      }
      auto push_tangents = [&](auto exact_tag) {
        constexpr bool kExact = decltype(exact_tag)::value;
        for (int64_t k = 0; k < K; ++k) {
          const T* q = cg + k * S;
          const T qxx = q[0], qyy = q[1], qxy = q[2], qx = q[3], qy = q[4], dop = q[5];
          V qf[kF > 0 ? kF : 1];  // d features as vectors (kF = 4)
          for (int j = 0; j < kF; ++j) qf[j] = Bcast<V>(q[6 + j]);
          T* const dTk = dT + k * kTilePixels;
          T* const dak = dacc + k * F * kTilePixels;
          for (int i = 0; i < nb; ++i) {
            const Shared& b = sh[i];
            const int p = shp[i];
            const V dal = dop * b.gm + qxx * b.rxx + qyy * b.ryy + qxy * b.rxy + qx * b.rx + qy * b.ry;
            const V dtb = Load<V>(dTk + p);
            const V dw = dal * b.tb + b.al * dtb;  // d (alpha T)
            T* const dp = dak + p;
            for (int64_t j = 0; j < F; ++j) {
              T* dj = dp + j * kTilePixels;
              const V d = Load<V>(dj);
              const V nd = (d + (kF > 0 ? qf[j] : Bcast<V>(q[6 + j])) * b.w) + (kF > 0 ? fv[j] : Bcast<V>(f[j])) * dw;
              Store(dj, kExact ? (b.use ? nd : d) : nd);
            }
            const V ndt = dtb * b.om - b.tb * dal;
            Store(dTk + p, kExact ? (b.use ? ndt : dtb) : ndt);
          }
        }
      };
      // Finite tangents, features and state: the pixels not blended get dal = dw = w = 0,
      // which leaves their tangents as they are.
      if (finite) push_tangents(std::false_type{});
      else push_tangents(std::true_type{});
    }
    // Whole tile rows of float outputs, 64-byte aligned (W a multiple of 16), by streaming
    // stores (K (F + 1) MB-sized planes, written once); the rest pixel by pixel.
    const bool stream = std::is_same_v<T, float> && kF == 4 && x1 - x0 + 1 == kTile &&
                        (reinterpret_cast<uintptr_t>(d_out) % 64) == 0 && (reinterpret_cast<uintptr_t>(d_alpha) % 64) == 0 &&
                        W % kTile == 0 && HW % kTile == 0;
    for (int64_t k = 0; k < K; ++k)
      for (int py = y0; py <= y1; ++py) {
        if (stream) {
          const int p = (py - y0) * kTile;
          const int64_t o = k * HW + static_cast<int64_t>(py) * W + x0;
          alignas(64) T row[kTile * (kF > 0 ? kF : 1)], da[kTile];
          for (int i = 0; i < kTile; ++i) {
            da[i] = -dT[k * kTilePixels + p + i];
            for (int j = 0; j < kF; ++j) row[i * kF + j] = dacc[(k * F + j) * kTilePixels + p + i];
          }
          StreamLine(d_alpha + o, da);
          for (int c = 0; c < kF; ++c) StreamLine(d_out + o * F + c * kTile, row + c * kTile);
          continue;
        }
        for (int px = x0; px <= x1; ++px) {
          const int p = (py - y0) * kTile + (px - x0);
          const int64_t o = k * HW + static_cast<int64_t>(py) * W + px;
          d_alpha[o] = -dT[k * kTilePixels + p];
          for (int64_t j = 0; j < F; ++j) d_out[o * F + j] = dacc[(k * F + j) * kTilePixels + p];
        }
      }
    if (stream) StreamFence();
  });
}

// ---------------------------------------------------------------------------------------
// FFI handlers (XLA's intra-op thread pool comes as the first context argument)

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

ffi::Error ForwardImpl(ffi::ThreadPool xla_pool, ffi::AnyBuffer means2d, ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats,
                       ffi::AnyBuffer depths, ffi::Buffer<ffi::S32> rects, int64_t width, int64_t height,
                       ffi::Result<ffi::AnyBuffer> out, ffi::Result<ffi::AnyBuffer> final_t,
                       ffi::Result<ffi::Buffer<ffi::S32>> last, ffi::Result<ffi::Buffer<ffi::S32>> n_touched,
                       ffi::Result<ffi::Buffer<ffi::S32>> order) {
  const Pool pool(&xla_pool);
  int64_t n, F;
  if (auto e = CheckShapes(means2d, conics, opac, feats, depths, rects, &n, &F); !e.success()) return e;
  if (width <= 0 || height <= 0) return ffi::Error::InvalidArgument("image size must be positive");
  const int W = static_cast<int>(width), H = static_cast<int>(height);
  if (means2d.element_type() == ffi::F32) {
    ForwardDispatch<float>(n, F, W, H, means2d.typed_data<float>(), conics.typed_data<float>(), opac.typed_data<float>(),
                   feats.typed_data<float>(), depths.typed_data<float>(), rects.typed_data(),
                   out->typed_data<float>(), final_t->typed_data<float>(), last->typed_data(),
                   n_touched->typed_data(), order->typed_data(), pool);
  } else {
    ForwardDispatch<double>(n, F, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                    opac.typed_data<double>(), feats.typed_data<double>(), depths.typed_data<double>(),
                    rects.typed_data(), out->typed_data<double>(), final_t->typed_data<double>(),
                    last->typed_data(), n_touched->typed_data(), order->typed_data(), pool);
  }
  return ffi::Error::Success();
}

ffi::Error BackwardImpl(ffi::ThreadPool xla_pool, ffi::AnyBuffer means2d, ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats,
                        ffi::AnyBuffer depths, ffi::Buffer<ffi::S32> rects, ffi::Buffer<ffi::S32> order,
                        ffi::AnyBuffer final_t, ffi::Buffer<ffi::S32> last, ffi::AnyBuffer g_out,
                        ffi::AnyBuffer g_alpha, int64_t width, int64_t height,
                        ffi::Result<ffi::AnyBuffer> g_means2d, ffi::Result<ffi::AnyBuffer> g_conics,
                        ffi::Result<ffi::AnyBuffer> g_opac, ffi::Result<ffi::AnyBuffer> g_feats) {
  const Pool pool(&xla_pool);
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
                    g_opac->typed_data<float>(), g_feats->typed_data<float>(), pool);
  } else {
    BackwardDispatch<double>(n, F, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                     opac.typed_data<double>(), feats.typed_data<double>(), rects.typed_data(),
                     order.typed_data(), final_t.typed_data<double>(), last.typed_data(),
                     g_out.typed_data<double>(), g_alpha.typed_data<double>(), g_means2d->typed_data<double>(),
                     g_conics->typed_data<double>(), g_opac->typed_data<double>(), g_feats->typed_data<double>(), pool);
  }
  return ffi::Error::Success();
}

ffi::Error JvpImpl(ffi::ThreadPool xla_pool, ffi::AnyBuffer means2d, ffi::AnyBuffer conics, ffi::AnyBuffer opac, ffi::AnyBuffer feats,
                   ffi::Buffer<ffi::S32> rects, ffi::Buffer<ffi::S32> order, ffi::Buffer<ffi::S32> last,
                   ffi::AnyBuffer t_means2d, ffi::AnyBuffer t_conics, ffi::AnyBuffer t_opac, ffi::AnyBuffer t_feats,
                   int64_t width, int64_t height, ffi::Result<ffi::AnyBuffer> d_out,
                   ffi::Result<ffi::AnyBuffer> d_alpha) {
  const Pool pool(&xla_pool);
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
                       t_feats.typed_data<float>(), d_out->typed_data<float>(), d_alpha->typed_data<float>(), pool);
  } else {
    JvpDispatch<double>(n, F, K, W, H, means2d.typed_data<double>(), conics.typed_data<double>(),
                        opac.typed_data<double>(), feats.typed_data<double>(), rects.typed_data(), order.typed_data(),
                        last.typed_data(), t_means2d.typed_data<double>(), t_conics.typed_data<double>(),
                        t_opac.typed_data<double>(), t_feats.typed_data<double>(), d_out->typed_data<double>(),
                        d_alpha->typed_data<double>(), pool);
  }
  return ffi::Error::Success();
}

}  // namespace udgs

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeForwardCpu, udgs::ForwardImpl,
                              UDGS_RASTERIZE_FORWARD_SIGNATURE(ffi::Ffi::Bind().Ctx<ffi::ThreadPool>()));

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeBackwardCpu, udgs::BackwardImpl,
                              UDGS_RASTERIZE_BACKWARD_SIGNATURE(ffi::Ffi::Bind().Ctx<ffi::ThreadPool>()));

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsRasterizeJvpCpu, udgs::JvpImpl, UDGS_RASTERIZE_JVP_SIGNATURE(ffi::Ffi::Bind().Ctx<ffi::ThreadPool>()));
