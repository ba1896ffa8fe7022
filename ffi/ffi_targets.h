// The dict (FFI target name -> PyCapsule of its handler) that each extension module in ffi/
// returns from registrations(), for jax.ffi.register_ffi_target on the Python side.
#pragma once

#include <Python.h>

#include <cstddef>

namespace udgs {

struct FfiTarget {
  const char* name;
  void* handler;
};

template <size_t N>
inline PyObject* TargetDict(const FfiTarget (&targets)[N]) {
  PyObject* d = PyDict_New();
  if (!d) return nullptr;
  for (const auto& t : targets) {
    PyObject* cap = PyCapsule_New(t.handler, nullptr, nullptr);
    if (!cap || PyDict_SetItemString(d, t.name, cap) < 0) {
      Py_XDECREF(cap);
      Py_DECREF(d);
      return nullptr;
    }
    Py_DECREF(cap);
  }
  return d;
}

}  // namespace udgs
