"""The tile stage of the renderer (the paper's Eqs. 3 and 5) through the XLA FFI.

This is the one place that loads the compiled kernels and registers them with JAX. The
forward and backward targets are registered under one name per platform (``cpu`` from
``ffi/rasterize_cpu.cc``, ``CUDA`` from ``ffi/rasterize_cuda.cu`` when it was built), so
XLA picks the kernel of whatever device the computation runs on; ``render`` never
branches on the platform itself.

``rasterize`` is a ``jax.custom_vjp``: its backward pass is the hand-written kernel.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

FWD_TARGET = "udgs_rasterize_fwd"
BWD_TARGET = "udgs_rasterize_bwd"
ABI_VERSION = 3  # must match udgs_rasterizer_abi_version() in ffi/rasterize_cpu.cc

_REBUILD = "Rebuild it with `pip install -e .` (or `pip install -e '.[test]'`) from the repository root."


class RasterizerBuildError(ImportError):
    """The compiled rasterizer is missing or does not match this Python code."""


def _register(module, what: str, platform: str) -> None:
    """Check a compiled kernel module's FFI version and register its targets."""
    if module.abi_version() != ABI_VERSION:
        raise RasterizerBuildError(
            f"The compiled {what} rasterizer implements FFI version {module.abi_version()}, "
            f"the Python side expects {ABI_VERSION}: the build is stale. {_REBUILD}"
        )
    for name, capsule in module.registrations().items():
        jax.ffi.register_ffi_target(name, capsule, platform=platform)


def _load_and_register() -> bool:
    """Register the CPU kernel (required) and the CUDA one (if built); True if CUDA is."""
    try:
        from udgs_jax.splatting import _rasterizer_cpu  # type: ignore[attr-defined]
    except ImportError as e:
        raise RasterizerBuildError(
            f"The udgs-jax CPU rasterizer (udgs_jax/splatting/_rasterizer_cpu*.so) is not built "
            f"or cannot be loaded ({e}). {_REBUILD}"
        ) from e
    _register(_rasterizer_cpu, "CPU", "cpu")
    try:
        from udgs_jax.splatting import _rasterizer_cuda  # type: ignore[attr-defined]
    except ImportError:
        return False
    _register(_rasterizer_cuda, "CUDA", "CUDA")
    return True


HAS_CUDA = _load_and_register()


def _check_platform() -> None:
    backend = jax.default_backend()
    if backend == "gpu" and not HAS_CUDA:
        raise RuntimeError(
            "JAX runs on a GPU but the udgs-jax CUDA rasterizer was not built (nvcc was not found "
            "when the package was installed). Install with nvcc on PATH, or run on the CPU with "
            "JAX_PLATFORMS=cpu."
        )


class Raster(NamedTuple):
    """Blended images and per-Gaussian bookkeeping.

    Attributes:
        features: ``[H, W, F]`` ``sum_i f_i alpha_i T_i``.
        alpha: ``[H, W]`` accumulated opacity ``1 - T_final``.
        n_touched: ``[N]`` int32, pixels each Gaussian was blended into (no gradient).
    """

    features: jnp.ndarray
    alpha: jnp.ndarray
    n_touched: jnp.ndarray


def _forward_call(means2d, conics, opacities, features, depths, rects, width, height):
    n, f = features.shape
    dt = features.dtype
    out_types = (
        jax.ShapeDtypeStruct((height, width, f), dt),
        jax.ShapeDtypeStruct((height, width), dt),
        jax.ShapeDtypeStruct((height, width), jnp.int32),
        jax.ShapeDtypeStruct((n,), jnp.int32),
        jax.ShapeDtypeStruct((n,), jnp.int32),
    )
    return jax.ffi.ffi_call(FWD_TARGET, out_types, vmap_method="sequential")(
        means2d, conics, opacities, features, depths, rects, width=np.int64(width), height=np.int64(height)
    )


@functools.partial(jax.custom_vjp, nondiff_argnums=(6, 7))
def _rasterize(means2d, conics, opacities, features, depths, rects, width, height):
    out, final_t, _, n_touched, _ = _forward_call(
        means2d, conics, opacities, features, depths, rects, width, height
    )
    return out, 1.0 - final_t, n_touched


def _rasterize_fwd(means2d, conics, opacities, features, depths, rects, width, height):
    out, final_t, last, n_touched, order = _forward_call(
        means2d, conics, opacities, features, depths, rects, width, height
    )
    residuals = (means2d, conics, opacities, features, depths, rects, order, final_t, last)
    return (out, 1.0 - final_t, n_touched), residuals


def _rasterize_bwd(width, height, residuals, cotangents):
    means2d, conics, opacities, features, depths, rects, order, final_t, last = residuals
    g_out, g_alpha, _ = cotangents
    dt = features.dtype
    out_types = (
        jax.ShapeDtypeStruct(means2d.shape, dt),
        jax.ShapeDtypeStruct(conics.shape, dt),
        jax.ShapeDtypeStruct(opacities.shape, dt),
        jax.ShapeDtypeStruct(features.shape, dt),
    )
    g_means2d, g_conics, g_opac, g_feats = jax.ffi.ffi_call(BWD_TARGET, out_types, vmap_method="sequential")(
        means2d, conics, opacities, features, depths, rects, order, final_t, last,
        g_out.astype(dt), g_alpha.astype(dt), width=np.int64(width), height=np.int64(height),
    )
    return g_means2d, g_conics, g_opac, g_feats, None, None


_rasterize.defvjp(_rasterize_fwd, _rasterize_bwd)


def rasterize(
    means2d: jnp.ndarray,
    conics: jnp.ndarray,
    opacities: jnp.ndarray,
    features: jnp.ndarray,
    depths: jnp.ndarray,
    rects: jnp.ndarray,
    width: int,
    height: int,
) -> Raster:
    """Alpha-blend projected Gaussians front to back, per 16x16 tile.

    Args:
        means2d: ``[N, 2]`` pixel centres.
        conics: ``[N, 3]`` ``(a, b, c)`` of the inverse 2D covariance.
        opacities: ``[N]`` in ``[0, 1]``.
        features: ``[N, F]`` per-Gaussian values to blend (colour, depth, ...).
        depths: ``[N]`` sort key (camera z); no gradient.
        rects: ``[N, 4]`` int32 tile rectangles; empty means culled.
        width, height: static image size.

    Returns:
        :class:`Raster`. Differentiable w.r.t. ``means2d``, ``conics``, ``opacities`` and
        ``features``. float32 and float64 (with ``jax_enable_x64``) are supported.
    """
    _check_platform()
    dt = jnp.result_type(means2d, conics, opacities, features)
    if not jnp.issubdtype(dt, jnp.floating) or dt not in (jnp.float32, jnp.float64):
        dt = jnp.float32
    args = [jnp.asarray(a, dt) for a in (means2d, conics, opacities, features, depths)]
    rects = jnp.asarray(rects, jnp.int32)
    out, alpha, n_touched = _rasterize(*args, rects, int(width), int(height))
    return Raster(out, alpha, n_touched)
