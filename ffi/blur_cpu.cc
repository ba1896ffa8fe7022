// Separable 'valid' window sums for the SSIM of the mapping loss (udgs_jax/slam/blur.py), CPU.
//
// udgs_window_sum(x [..., H, W, C]; taps g [k], adjoint=false) -> y [..., H-k+1, W-k+1, C]
//   y[i, j, c] = sum_a sum_b g[a] g[b] x[i + a, j + b, c]
// and with adjoint=true its transpose, [..., H', W', C] -> [..., H'+k-1, W'+k-1, C]
//   x[h, w, c] = sum_{i, j} g[h - i] g[w - j] y[i, j, c]   (g zero outside [0, k)).
//
// Both are two passes of k multiply-adds per element along rows then columns. Every inner
// loop runs over a contiguous (column, channel) row, which the compiler vectorises; the
// rows of each pass are handed out to XLA's intra-op thread pool (thread_pool.h). The
// pure-JAX version (two banded matrix products, blur.py) does about H/k times more
// arithmetic: D-SSIM's forward and backward took 15.5-16.5 ms per 320x240 view with it,
// 8.6 ms with this kernel single-threaded (experiments/results/speed.md). The tests hold
// this kernel to it.
//
// Its own Python module (_blur_cpu): the rasterizer's FFI version does not change with it.
#include <Python.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

#include "xla/ffi/api/ffi.h"
#include "ffi_targets.h"
#include "thread_pool.h"

namespace ffi = xla::ffi;

namespace {

// One image: x [H, W, C] -> y [H-k+1, W-k+1, C]; rows in parallel on the pool.
template <typename T>
void Valid(const T* x, T* y, const std::vector<T>& g, int64_t H, int64_t W, int64_t C, std::vector<T>& tmp,
           const udgs::Pool& pool) {
  const int64_t k = static_cast<int64_t>(g.size()), Ho = H - k + 1, Wo = W - k + 1, row = W * C, orow = Wo * C;
  tmp.resize(static_cast<size_t>(Ho * row));
  pool.For(Ho, [&](int, int64_t i) {  // along the rows: t[i] = sum_a g[a] x[i + a]
    T* t = tmp.data() + i * row;
    for (int64_t q = 0; q < row; ++q) t[q] = T(0);
    for (int64_t a = 0; a < k; ++a) {
      const T ga = g[a];
      const T* xr = x + (i + a) * row;
      for (int64_t q = 0; q < row; ++q) t[q] += ga * xr[q];
    }
  });
  pool.For(Ho, [&](int, int64_t i) {  // along the columns: y[i, q] = sum_b g[b] t[i, q + b C]
    const T* t = tmp.data() + i * row;
    T* yr = y + i * orow;
    for (int64_t q = 0; q < orow; ++q) yr[q] = T(0);
    for (int64_t b = 0; b < k; ++b) {
      const T gb = g[b];
      const T* tb = t + b * C;
      for (int64_t q = 0; q < orow; ++q) yr[q] += gb * tb[q];
    }
  });
}

// The transpose: y [Ho, Wo, C] -> x [Ho+k-1, Wo+k-1, C]. Both passes gather (each output
// row written by one item), so the rows run in parallel without conflicts.
template <typename T>
void Adjoint(const T* y, T* x, const std::vector<T>& g, int64_t Ho, int64_t Wo, int64_t C, std::vector<T>& tmp,
             const udgs::Pool& pool) {
  const int64_t k = static_cast<int64_t>(g.size()), H = Ho + k - 1, W = Wo + k - 1, row = W * C, orow = Wo * C;
  tmp.resize(static_cast<size_t>(Ho * row));
  pool.For(Ho, [&](int, int64_t i) {  // columns: s[i, q + b C] += g[b] y[i, q]
    T* s = tmp.data() + i * row;
    const T* yr = y + i * orow;
    for (int64_t q = 0; q < row; ++q) s[q] = T(0);
    for (int64_t b = 0; b < k; ++b) {
      const T gb = g[b];
      T* sb = s + b * C;
      for (int64_t q = 0; q < orow; ++q) sb[q] += gb * yr[q];
    }
  });
  pool.For(H, [&](int, int64_t h) {  // rows: x[h] = sum_a g[a] s[h - a], 0 <= h - a < Ho
    T* xr = x + h * row;
    for (int64_t q = 0; q < row; ++q) xr[q] = T(0);
    for (int64_t a = std::max<int64_t>(0, h - Ho + 1); a <= std::min<int64_t>(k - 1, h); ++a) {
      const T ga = g[a];
      const T* s = tmp.data() + (h - a) * row;
      for (int64_t q = 0; q < row; ++q) xr[q] += ga * s[q];
    }
  });
}

template <typename T>
ffi::Error Run(const udgs::Pool& pool, ffi::AnyBuffer in, ffi::Span<const double> taps, bool adjoint,
               ffi::Result<ffi::AnyBuffer> out) {
  auto d = in.dimensions();
  const int64_t k = static_cast<int64_t>(taps.size());
  if (d.size() < 3 || k < 1) return ffi::Error::InvalidArgument("udgs_window_sum: x [..., H, W, C] and k >= 1 taps");
  const int64_t H = d[d.size() - 3], W = d[d.size() - 2], C = d[d.size() - 1];
  int64_t batch = 1;
  for (size_t i = 0; i + 3 < d.size(); ++i) batch *= d[i];
  const int64_t Ho = adjoint ? H + k - 1 : H - k + 1, Wo = adjoint ? W + k - 1 : W - k + 1;
  if (Ho < 0 || Wo < 0) return ffi::Error::InvalidArgument("udgs_window_sum: image smaller than the window");
  if (out->element_count() != static_cast<size_t>(batch * Ho * Wo * C) || out->element_type() != in.element_type())
    return ffi::Error::InvalidArgument("udgs_window_sum: out has the wrong size or dtype");
  std::vector<T> g(taps.begin(), taps.end()), tmp;
  const T* x = in.typed_data<T>();
  T* y = out->typed_data<T>();
  for (int64_t n = 0; n < batch; ++n) {
    if (H * W * C == 0 || Ho * Wo * C == 0) {
      std::memset(y + n * Ho * Wo * C, 0, sizeof(T) * static_cast<size_t>(Ho * Wo * C));
    } else if (adjoint) {
      Adjoint(x + n * H * W * C, y + n * Ho * Wo * C, g, H, W, C, tmp, pool);
    } else {
      Valid(x + n * H * W * C, y + n * Ho * Wo * C, g, H, W, C, tmp, pool);
    }
  }
  return ffi::Error::Success();
}

ffi::Error WindowSumImpl(ffi::ThreadPool xla_pool, ffi::AnyBuffer x, ffi::Result<ffi::AnyBuffer> out,
                         ffi::Span<const double> taps, bool adjoint) {
  const udgs::Pool pool(&xla_pool);
  if (x.element_type() == ffi::F32) return Run<float>(pool, x, taps, adjoint, out);
  if (x.element_type() == ffi::F64) return Run<double>(pool, x, taps, adjoint, out);
  return ffi::Error::InvalidArgument("udgs_window_sum supports float32 and float64");
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsWindowSumCpu, WindowSumImpl,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::ThreadPool>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attr<ffi::Span<const double>>("taps")
                                  .Attr<bool>("adjoint"));

namespace {

PyObject* Registrations(PyObject*, PyObject*) {
  static const udgs::FfiTarget targets[] = {
      {"udgs_window_sum", reinterpret_cast<void*>(&UdgsWindowSumCpu)},
  };
  return udgs::TargetDict(targets);
}

PyMethodDef kMethods[] = {
    {"registrations", Registrations, METH_NOARGS, "FFI target name -> PyCapsule (CPU handlers)."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_blur_cpu", "udgs-jax separable window sums for SSIM (XLA FFI).", -1,
                       kMethods};

}  // namespace

PyMODINIT_FUNC PyInit__blur_cpu() { return PyModule_Create(&kModule); }
