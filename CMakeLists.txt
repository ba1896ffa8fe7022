cmake_minimum_required(VERSION 3.18)
project(udgs_jax_ffi LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)

# The XLA FFI headers ship with jaxlib (jax.ffi.include_dir()).
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import os, jaxlib; print(os.path.join(os.path.dirname(jaxlib.__file__), 'include'))"
  OUTPUT_VARIABLE XLA_FFI_INCLUDE_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _jax_rc)
if(NOT _jax_rc EQUAL 0 OR NOT EXISTS "${XLA_FFI_INCLUDE_DIR}/xla/ffi/api/ffi.h")
  message(FATAL_ERROR "Could not find the XLA FFI headers: is jaxlib installed for ${Python_EXECUTABLE}?")
endif()
message(STATUS "XLA FFI headers: ${XLA_FFI_INCLUDE_DIR}")

# Built on the machine that runs it (pip install), so tune for its SIMD by default.
option(UDGS_NATIVE "Compile the CPU kernel with -march=native" ON)

python_add_library(_rasterizer_cpu MODULE WITH_SOABI ffi/module.cc ffi/rasterize_cpu.cc)
target_include_directories(_rasterizer_cpu PRIVATE "${XLA_FFI_INCLUDE_DIR}")
target_compile_options(_rasterizer_cpu PRIVATE -O3 -fno-math-errno -fno-trapping-math -Wall)
if(UDGS_NATIVE)
  target_compile_options(_rasterizer_cpu PRIVATE -march=native)
endif()
find_package(Threads REQUIRED)
target_link_libraries(_rasterizer_cpu PRIVATE Threads::Threads)
# Editable (in-place) installs load the module straight from the source tree.
set_target_properties(_rasterizer_cpu PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/udgs_jax/splatting")
install(TARGETS _rasterizer_cpu LIBRARY DESTINATION udgs_jax/splatting)
