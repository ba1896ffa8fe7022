// Interleaving of per-Gaussian components for udgs_jax/splatting/components.py, CPU.
//
// udgs_stack_components(x_0, ..., x_{k-1} [...]) -> out [..., k], out[..., j] = x_j: what
// jnp.stack(xs, -1) computes. It exists because XLA's CPU backend fuses the whole
// elementwise chain behind the components into the stack's loop, which then runs that
// chain once per output element and without vectorising it: the projection's conics took
// 12-13 ms for 65536 Gaussians that way, 1.8 ms as three separate arrays
// (experiments/results/speed.md, "Custom calls where XLA's CPU fusion went wrong"). As a custom call the stack
// is a fusion boundary; the components are computed once, in one vectorised loop.
//
// Its own Python module (_stack_cpu): the rasterizer's FFI version does not change with it.
#include <Python.h>

#include <cstdint>
#include <cstring>

#include "xla/ffi/api/ffi.h"
#include "ffi_targets.h"

namespace ffi = xla::ffi;

namespace {

template <typename T>
void Interleave(const ffi::RemainingArgs& args, size_t k, size_t n, T* out) {
  for (size_t j = 0; j < k; ++j) {
    const T* x = args.get<ffi::AnyBuffer>(j).value().typed_data<T>();
    for (size_t i = 0; i < n; ++i) out[i * k + j] = x[i];
  }
}

ffi::Error StackImpl(ffi::RemainingArgs args, ffi::Result<ffi::AnyBuffer> out) {
  const size_t k = args.size();
  if (k == 0) return ffi::Error::InvalidArgument("udgs_stack_components needs at least one operand");
  auto first = args.get<ffi::AnyBuffer>(0);
  if (first.has_error()) return first.error();
  const size_t n = first.value().element_count();
  const auto type = first.value().element_type();
  for (size_t j = 1; j < k; ++j) {
    auto x = args.get<ffi::AnyBuffer>(j);
    if (x.has_error()) return x.error();
    if (x.value().element_count() != n || x.value().element_type() != type)
      return ffi::Error::InvalidArgument("udgs_stack_components: operands of one shape and dtype");
  }
  if (out->element_count() != n * k || out->element_type() != type)
    return ffi::Error::InvalidArgument("udgs_stack_components: out [..., k] of the operands' dtype");
  switch (ffi::ByteWidth(type)) {
    case 4:
      Interleave(args, k, n, reinterpret_cast<uint32_t*>(out->untyped_data()));
      break;
    case 8:
      Interleave(args, k, n, reinterpret_cast<uint64_t*>(out->untyped_data()));
      break;
    default:
      return ffi::Error::InvalidArgument("udgs_stack_components supports 4- and 8-byte dtypes");
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(UdgsStackComponentsCpu, StackImpl,
                              ffi::Ffi::Bind().RemainingArgs().Ret<ffi::AnyBuffer>());

namespace {

PyObject* Registrations(PyObject*, PyObject*) {
  static const udgs::FfiTarget targets[] = {
      {"udgs_stack_components", reinterpret_cast<void*>(&UdgsStackComponentsCpu)},
  };
  return udgs::TargetDict(targets);
}

PyMethodDef kMethods[] = {
    {"registrations", Registrations, METH_NOARGS, "FFI target name -> PyCapsule (CPU handlers)."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_stack_cpu", "udgs-jax component stack (XLA FFI).", -1, kMethods};

}  // namespace

PyMODINIT_FUNC PyInit__stack_cpu() { return PyModule_Create(&kModule); }
