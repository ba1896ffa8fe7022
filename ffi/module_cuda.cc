// Python extension `_rasterizer_cuda`: hands the CUDA FFI handlers to JAX as PyCapsules.
//
// udgs_jax/splatting/rasterize.py imports it when it was built (nvcc found at install time)
// and registers each capsule with jax.ffi.register_ffi_target(..., platform="CUDA") under
// the same target names as the CPU handlers. Importing it and calling registrations() makes
// no CUDA call, so this works on machines without a GPU or driver (registering a CUDA target
// on a CPU-only jaxlib is accepted and simply never used).
#include <Python.h>

#include "xla/ffi/api/c_api.h"
#include "ffi_targets.h"

extern "C" XLA_FFI_Error* UdgsRasterizeForwardCuda(XLA_FFI_CallFrame* frame);
extern "C" XLA_FFI_Error* UdgsRasterizeBackwardCuda(XLA_FFI_CallFrame* frame);
extern "C" XLA_FFI_Error* UdgsRasterizeJvpCuda(XLA_FFI_CallFrame* frame);
extern "C" int udgs_rasterizer_cuda_abi_version();

namespace {

PyObject* Registrations(PyObject*, PyObject*) {
  static const udgs::FfiTarget targets[] = {
      {"udgs_rasterize_fwd", reinterpret_cast<void*>(&UdgsRasterizeForwardCuda)},
      {"udgs_rasterize_bwd", reinterpret_cast<void*>(&UdgsRasterizeBackwardCuda)},
      {"udgs_rasterize_jvp", reinterpret_cast<void*>(&UdgsRasterizeJvpCuda)},
  };
  return udgs::TargetDict(targets);
}

PyObject* AbiVersion(PyObject*, PyObject*) { return PyLong_FromLong(udgs_rasterizer_cuda_abi_version()); }

PyMethodDef kMethods[] = {
    {"registrations", Registrations, METH_NOARGS, "FFI target name -> PyCapsule (CUDA handlers)."},
    {"abi_version", AbiVersion, METH_NOARGS, "Version of the FFI signature this build implements."},
    {nullptr, nullptr, 0, nullptr},
};

PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_rasterizer_cuda", "udgs-jax CUDA tile rasterizer (XLA FFI).", -1,
                       kMethods};

}  // namespace

PyMODINIT_FUNC PyInit__rasterizer_cuda() { return PyModule_Create(&kModule); }
