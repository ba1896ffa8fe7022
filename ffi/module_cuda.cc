// Python extension `_rasterizer_cuda`: hands the CUDA FFI handlers to JAX as PyCapsules.
//
// udgs_jax/splatting/rasterize.py imports it when it was built (nvcc found at install time)
// and registers each capsule with jax.ffi.register_ffi_target(..., platform="CUDA") under
// the same target names as the CPU handlers. Importing it and calling registrations() makes
// no CUDA call, so this works on machines without a GPU or driver (registering a CUDA target
// on a CPU-only jaxlib is accepted and simply never used).
#include <Python.h>

#include "xla/ffi/api/c_api.h"

extern "C" XLA_FFI_Error* UdgsRasterizeForwardCuda(XLA_FFI_CallFrame* frame);
extern "C" XLA_FFI_Error* UdgsRasterizeBackwardCuda(XLA_FFI_CallFrame* frame);
extern "C" XLA_FFI_Error* UdgsRasterizeJvpCuda(XLA_FFI_CallFrame* frame);
extern "C" int udgs_rasterizer_cuda_abi_version();

namespace {

PyObject* Capsule(void* fn) { return PyCapsule_New(fn, nullptr, nullptr); }

PyObject* Registrations(PyObject*, PyObject*) {
  PyObject* d = PyDict_New();
  if (!d) return nullptr;
  const struct {
    const char* name;
    void* fn;
  } targets[] = {
      {"udgs_rasterize_fwd", reinterpret_cast<void*>(&UdgsRasterizeForwardCuda)},
      {"udgs_rasterize_bwd", reinterpret_cast<void*>(&UdgsRasterizeBackwardCuda)},
      {"udgs_rasterize_jvp", reinterpret_cast<void*>(&UdgsRasterizeJvpCuda)},
  };
  for (const auto& t : targets) {
    PyObject* cap = Capsule(t.fn);
    if (!cap || PyDict_SetItemString(d, t.name, cap) < 0) {
      Py_XDECREF(cap);
      Py_DECREF(d);
      return nullptr;
    }
    Py_DECREF(cap);
  }
  return d;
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
