cmake_minimum_required(VERSION 3.18)
project(udgs_jax_ffi LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)

# Each extension keeps its C++ symbols to itself (only PyInit_* is exported): the modules
# share headers (thread_pool.h, ffi_targets.h), and a kernel of another revision loaded
# beside these (experiments.bench_render --baseline) must not bind to their inline
# functions and statics, whose layouts may differ (it did: a shared scratch free list).
set(CMAKE_CXX_VISIBILITY_PRESET hidden)
set(CMAKE_CUDA_VISIBILITY_PRESET hidden)
set(CMAKE_VISIBILITY_INLINES_HIDDEN ON)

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
# The generic vectors of the kernel pass by value in inlined helpers only; GCC's notes on
# the vector ABI across GCC versions do not apply.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(_rasterizer_cpu PRIVATE -Wno-psabi)
endif()

# Order statistics by selection for the IQR depth filter (udgs_jax/depth/iqr.py).
python_add_library(_iqr_cpu MODULE WITH_SOABI ffi/iqr_cpu.cc)
target_include_directories(_iqr_cpu PRIVATE "${XLA_FFI_INCLUDE_DIR}")
target_compile_options(_iqr_cpu PRIVATE -O2 -Wall)
set_target_properties(_iqr_cpu PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/udgs_jax/depth")
install(TARGETS _iqr_cpu LIBRARY DESTINATION udgs_jax/depth)

# The stack of per-Gaussian components, a fusion boundary for XLA (udgs_jax/splatting/components.py).
python_add_library(_stack_cpu MODULE WITH_SOABI ffi/stack_cpu.cc)
target_include_directories(_stack_cpu PRIVATE "${XLA_FFI_INCLUDE_DIR}")
target_compile_options(_stack_cpu PRIVATE -O2 -Wall)
set_target_properties(_stack_cpu PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/udgs_jax/splatting")
install(TARGETS _stack_cpu LIBRARY DESTINATION udgs_jax/splatting)

# Separable window sums for the SSIM of the mapping loss (udgs_jax/slam/blur.py).
python_add_library(_blur_cpu MODULE WITH_SOABI ffi/blur_cpu.cc)
target_include_directories(_blur_cpu PRIVATE "${XLA_FFI_INCLUDE_DIR}")
target_compile_options(_blur_cpu PRIVATE -O3 -fno-math-errno -fno-trapping-math -Wall)
if(UDGS_NATIVE)
  target_compile_options(_blur_cpu PRIVATE -march=native)
endif()
set_target_properties(_blur_cpu PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/udgs_jax/slam")
install(TARGETS _blur_cpu LIBRARY DESTINATION udgs_jax/slam)

# ---------------------------------------------------------------------------------------
# CUDA rasterizer (ffi/rasterize_cuda.cu): built when nvcc is found, registered by
# udgs_jax/splatting/rasterize.py for the "CUDA" platform under the same FFI target names.
#   -Ccmake.define.UDGS_CUDA=OFF   never build it
#   -Ccmake.define.UDGS_CUDA=ON    fail if nvcc is missing
#   -Ccmake.define.CMAKE_CUDA_ARCHITECTURES=90   (or CUDAARCHS=90) other GPU architectures
set(UDGS_CUDA AUTO CACHE STRING "Build the CUDA rasterizer: AUTO (if nvcc is found), ON or OFF")
set_property(CACHE UDGS_CUDA PROPERTY STRINGS AUTO ON OFF)
if(UDGS_CUDA)  # AUTO and ON are true, OFF is false
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    # Ampere (A100) and Hopper (H100/H200; "90" also embeds PTX for newer GPUs).
    if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES AND NOT DEFINED ENV{CUDAARCHS})
      set(CMAKE_CUDA_ARCHITECTURES "80-real;90")
    endif()
    enable_language(CUDA)
    set(CMAKE_CUDA_STANDARD 17)
    set(CMAKE_CUDA_STANDARD_REQUIRED ON)
    find_package(CUDAToolkit REQUIRED)
    message(STATUS "CUDA rasterizer: nvcc ${CMAKE_CUDA_COMPILER_VERSION}, architectures ${CMAKE_CUDA_ARCHITECTURES}")
    python_add_library(_rasterizer_cuda MODULE WITH_SOABI ffi/module_cuda.cc ffi/rasterize_cuda.cu)
    # -isystem: the FFI headers trip nvcc front-end warnings that are not ours.
    target_include_directories(_rasterizer_cuda SYSTEM PRIVATE "${XLA_FFI_INCLUDE_DIR}")
    # No --use_fast_math: the blending thresholds must fall where the CPU kernel puts them.
    target_compile_options(_rasterizer_cuda PRIVATE "$<$<COMPILE_LANGUAGE:CUDA>:-O3>" "$<$<COMPILE_LANGUAGE:CXX>:-O2;-Wall>")
    # jaxlib's CUDA plugin ships its own runtime; a static cudart keeps this module
    # independent of which libcudart (if any) is on the loader path.
    set_target_properties(_rasterizer_cuda PROPERTIES
      CUDA_RUNTIME_LIBRARY Static
      CUDA_SEPARABLE_COMPILATION OFF
      CXX_VISIBILITY_PRESET hidden
      CUDA_VISIBILITY_PRESET hidden
      VISIBILITY_INLINES_HIDDEN ON
      LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/udgs_jax/splatting")
    target_link_libraries(_rasterizer_cuda PRIVATE CUDA::cudart_static)
    install(TARGETS _rasterizer_cuda LIBRARY DESTINATION udgs_jax/splatting)
  elseif(UDGS_CUDA STREQUAL "ON")
    message(FATAL_ERROR "UDGS_CUDA=ON but no CUDA compiler (nvcc) was found: put nvcc on PATH or set CUDACXX.")
  else()
    message(STATUS "nvcc not found: the CUDA rasterizer is not built (udgs_jax.render then runs on the CPU only; "
                   "install the CUDA toolkit and reinstall with `pip install -e .` to get it)")
  endif()
else()
  message(STATUS "UDGS_CUDA=OFF: the CUDA rasterizer is not built")
endif()
