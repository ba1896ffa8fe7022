// The FFI signatures of the rasterizer, shared by the CPU and CUDA handlers: both are
// registered under the same target names, so their argument, attribute and result lists
// must be identical. A platform prepends its context (stream, scratch) to `binding`.
//
// (*) The blend bound of pixel p is a list position b[p] of its tile such that the splats
// blended into p are exactly those before b[p] with alpha >= 1/255: the CPU kernel gives the
// position where the pixel stopped (its list's length if it never did), the CUDA kernel
// the last contributor + 1. The backward and JVP of the same kernel read it that way.
#pragma once

#include "xla/ffi/api/ffi.h"

#define UDGS_RASTERIZE_FORWARD_SIGNATURE(binding)                                   \
  binding.Arg<xla::ffi::AnyBuffer>()         /* means2d [N, 2] */                  \
      .Arg<xla::ffi::AnyBuffer>()            /* conics [N, 3] */                   \
      .Arg<xla::ffi::AnyBuffer>()            /* opacities [N] */                   \
      .Arg<xla::ffi::AnyBuffer>()            /* features [N, F] */                 \
      .Arg<xla::ffi::AnyBuffer>()            /* depths [N] (sort key) */           \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* tile rects [N, 4] */              \
      .Attr<int64_t>("width")                                                       \
      .Attr<int64_t>("height")                                                      \
      .Ret<xla::ffi::AnyBuffer>()            /* out [H, W, F] */                   \
      .Ret<xla::ffi::AnyBuffer>()            /* final transmittance [H, W] */      \
      .Ret<xla::ffi::Buffer<xla::ffi::S32>>() /* blend bound [H, W] (*) */         \
      .Ret<xla::ffi::Buffer<xla::ffi::S32>>() /* pixels touched [N] */             \
      .Ret<xla::ffi::Buffer<xla::ffi::S32>>() /* depth order [N] (-1 padded) */

#define UDGS_RASTERIZE_BACKWARD_SIGNATURE(binding)                                  \
  binding.Arg<xla::ffi::AnyBuffer>()         /* means2d */                         \
      .Arg<xla::ffi::AnyBuffer>()            /* conics */                          \
      .Arg<xla::ffi::AnyBuffer>()            /* opacities */                       \
      .Arg<xla::ffi::AnyBuffer>()            /* features */                        \
      .Arg<xla::ffi::AnyBuffer>()            /* depths */                          \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* rects */                          \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* order (forward residual) */       \
      .Arg<xla::ffi::AnyBuffer>()            /* final transmittance */             \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* blend bound (forward residual) */ \
      .Arg<xla::ffi::AnyBuffer>()            /* d loss / d out [H, W, F] */        \
      .Arg<xla::ffi::AnyBuffer>()            /* d loss / d alpha [H, W] */         \
      .Attr<int64_t>("width")                                                       \
      .Attr<int64_t>("height")                                                      \
      .Ret<xla::ffi::AnyBuffer>()            /* d means2d */                       \
      .Ret<xla::ffi::AnyBuffer>()            /* d conics */                        \
      .Ret<xla::ffi::AnyBuffer>()            /* d opacities */                     \
      .Ret<xla::ffi::AnyBuffer>()            /* d features */

// Forward mode: K stacked tangents of the four differentiable inputs in, K tangent images
// out, from the primal inputs and the forward's residuals (order, last).
#define UDGS_RASTERIZE_JVP_SIGNATURE(binding)                                       \
  binding.Arg<xla::ffi::AnyBuffer>()         /* means2d [N, 2] */                  \
      .Arg<xla::ffi::AnyBuffer>()            /* conics [N, 3] */                   \
      .Arg<xla::ffi::AnyBuffer>()            /* opacities [N] */                   \
      .Arg<xla::ffi::AnyBuffer>()            /* features [N, F] */                 \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* rects [N, 4] */                   \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* order (forward residual) [N] */   \
      .Arg<xla::ffi::Buffer<xla::ffi::S32>>() /* blend bound [H, W] */             \
      .Arg<xla::ffi::AnyBuffer>()            /* d means2d [K, N, 2] */             \
      .Arg<xla::ffi::AnyBuffer>()            /* d conics [K, N, 3] */              \
      .Arg<xla::ffi::AnyBuffer>()            /* d opacities [K, N] */              \
      .Arg<xla::ffi::AnyBuffer>()            /* d features [K, N, F] */            \
      .Attr<int64_t>("width")                                                       \
      .Attr<int64_t>("height")                                                      \
      .Ret<xla::ffi::AnyBuffer>()            /* d out [K, H, W, F] */              \
      .Ret<xla::ffi::AnyBuffer>()            /* d alpha [K, H, W] */
