// Python extension that hands the FFI handlers to JAX as PyCapsules.
//
// udgs_jax/splatting/rasterize.py imports this module once and registers each capsule with
// jax.ffi.register_ffi_target; nothing else in the package touches the compiled code.
#include <Python.h>

#include "xla/ffi/api/c_api.h"
#include "ffi_targets.h"

extern "C" XLA_FFI_Error* UdgsRasterizeForwardCpu(XLA_FFI_CallFrame* frame);
extern "C" XLA_FFI_Error* UdgsRasterizeBackwardCpu(XLA_FFI_CallFrame* frame);
extern "C" XLA_FFI_Error* UdgsRasterizeJvpCpu(XLA_FFI_CallFrame* frame);
extern "C" int udgs_rasterizer_abi_version();

namespace {

PyObject* Registrations(PyObject*, PyObject*) {
  static const udgs::FfiTarget targets[] = {
      {"udgs_rasterize_fwd", reinterpret_cast<void*>(&UdgsRasterizeForwardCpu)},
      {"udgs_rasterize_bwd", reinterpret_cast<void*>(&UdgsRasterizeBackwardCpu)},
      {"udgs_rasterize_jvp", reinterpret_cast<void*>(&UdgsRasterizeJvpCpu)},
  };
  return udgs::TargetDict(targets);
}

PyObject* AbiVersion(PyObject*, PyObject*) { return PyLong_FromLong(udgs_rasterizer_abi_version()); }

PyMethodDef kMethods[] = {
    {"registrations", Registrations, METH_NOARGS, "FFI target name -> PyCapsule (CPU handlers)."},
    {"abi_version", AbiVersion, METH_NOARGS, "Version of the FFI signature this build implements."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_rasterizer_cpu", "udgs-jax CPU tile rasterizer (XLA FFI).", -1,
                       kMethods};

}  // namespace

PyMODINIT_FUNC PyInit__rasterizer_cpu() { return PyModule_Create(&kModule); }
