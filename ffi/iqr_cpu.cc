// Order statistics by selection for the IQR depth filter (udgs_jax/depth/iqr.py), CPU.
//
// udgs_order_stats(x [..., L], ranks [..., R] int32) -> values [..., R]: per row of x, the
// ranks[r]-th smallest (0-based) of the row's non-NaN values, NaN where the row has none.
// The filter computes the quartile positions and the linear interpolation between the two
// neighbouring order statistics in JAX, with jnp.nanquantile's arithmetic; only the
// selection moves here: std::nth_element is O(L) where XLA's CPU sort of a 320x240 frame
// takes tens of milliseconds. The values returned are elements of x, so the result is
// exactly what sorting gives.
//
// Its own Python module (_iqr_cpu), registered by iqr.py: the rasterizer's FFI version does
// not change with it.
#include <Python.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <vector>

#include "xla/ffi/api/ffi.h"
#include "ffi_targets.h"

namespace ffi = xla::ffi;

namespace {

template <typename T>
void OrderStats(const T* x, const int32_t* ranks, T* out, int64_t rows, int64_t L, int64_t R) {
  std::vector<T> buf(L);
  std::vector<int64_t> by_rank(R);
  for (int64_t row = 0; row < rows; ++row) {
    const T* xr = x + row * L;
    const int32_t* rr = ranks + row * R;
    T* orow = out + row * R;
    int64_t n = 0;
    for (int64_t i = 0; i < L; ++i)
      if (!std::isnan(xr[i])) buf[n++] = xr[i];
    // Ranks in increasing order: after selecting rank r, everything at or after position r
    // is >= it, so the next (larger) rank is selected in [r, n) only.
    std::iota(by_rank.begin(), by_rank.end(), 0);
    std::sort(by_rank.begin(), by_rank.end(), [rr](int64_t a, int64_t b) { return rr[a] < rr[b]; });
    int64_t start = 0;
    for (int64_t j : by_rank) {
      const int64_t r = rr[j];
      if (r < 0 || r >= n) {
        orow[j] = std::numeric_limits<T>::quiet_NaN();
        continue;
      }
      if (r >= start) {
        std::nth_element(buf.begin() + start, buf.begin() + r, buf.begin() + n);
        start = r;
      }
      orow[j] = buf[r];
    }
  }
}

ffi::Error OrderStatsImpl(ffi::AnyBuffer x, ffi::Buffer<ffi::S32> ranks, ffi::Result<ffi::AnyBuffer> out) {
  auto xd = x.dimensions();
  auto rd = ranks.dimensions();
  if (xd.size() < 1 || rd.size() != xd.size()) return ffi::Error::InvalidArgument("x [..., L] and ranks [..., R]");
  for (size_t i = 0; i + 1 < xd.size(); ++i)
    if (xd[i] != rd[i]) return ffi::Error::InvalidArgument("x and ranks must share their leading dimensions");
  const int64_t L = xd.back(), R = rd.back();
  const int64_t rows = L > 0 ? static_cast<int64_t>(x.element_count()) / L
                             : (R > 0 ? static_cast<int64_t>(ranks.element_count()) / R : 0);
  if (out->element_count() != static_cast<size_t>(rows * R)) return ffi::Error::InvalidArgument("out [..., R]");
  if (x.element_type() == ffi::F32) {
    OrderStats(x.typed_data<float>(), ranks.typed_data(), out->typed_data<float>(), rows, L, R);
  } else if (x.element_type() == ffi::F64) {
    OrderStats(x.typed_data<double>(), ranks.typed_data(), out->typed_data<double>(), rows, L, R);
  } else {
    return ffi::Error::InvalidArgument("udgs_order_stats supports float32 and float64");
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsOrderStatsCpu, OrderStatsImpl,
                              ffi::Ffi::Bind().Arg<ffi::AnyBuffer>().Arg<ffi::Buffer<ffi::S32>>().Ret<ffi::AnyBuffer>());

namespace {

PyObject* Registrations(PyObject*, PyObject*) {
  static const udgs::FfiTarget targets[] = {
      {"udgs_order_stats", reinterpret_cast<void*>(&UdgsOrderStatsCpu)},
  };
  return udgs::TargetDict(targets);
}

PyMethodDef kMethods[] = {
    {"registrations", Registrations, METH_NOARGS, "FFI target name -> PyCapsule (CPU handlers)."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_iqr_cpu", "udgs-jax order statistics for the IQR filter (XLA FFI).",
                       -1, kMethods};

}  // namespace

PyMODINIT_FUNC PyInit__iqr_cpu() { return PyModule_Create(&kModule); }
