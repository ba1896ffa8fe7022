"""The tile stage of the renderer (the paper's Eqs. 3 and 5) through the XLA FFI.

This is the one place that loads the compiled kernels and registers them with JAX. The
forward, backward and forward-mode (JVP) targets are registered under one name per platform
(``cpu`` from ``ffi/rasterize_cpu.cc``, ``CUDA`` from ``ffi/rasterize_cuda.cu`` when it was
built), so XLA picks the kernel of whatever device the computation runs on; ``render`` never
branches on the platform itself.

The tile stage is a JAX primitive, so that both modes of autodiff work, the way they do for
JAX's own primitives:

* ``udgs_rasterize`` (forward kernel) returns the images and the residuals the derivative
  kernels need (final transmittance, a blend bound per pixel, depth order). Its JVP rule
  binds it for the primal and ``udgs_rasterize_jvp`` for the tangents.
* ``udgs_rasterize_jvp`` (forward-mode kernel) is linear in its last four operands, K
  stacked tangents of (means2d, conics, opacities, features); ``jacfwd`` / ``vmap`` over
  tangents folds into K, one kernel pass for all of them. Its transpose rule is the
  hand-written backward kernel, so ``grad`` / ``vjp`` / ``jacrev`` = linearize + transpose
  give the same numbers as that kernel alone.

Batching over anything but tangents is sequential (one kernel call per batch element), as
``ffi_call``'s ``vmap_method="sequential"``.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.core import ShapedArray
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

FWD_TARGET = "udgs_rasterize_fwd"
BWD_TARGET = "udgs_rasterize_bwd"
JVP_TARGET = "udgs_rasterize_jvp"
ABI_VERSION = 4  # must match udgs_rasterizer_abi_version() in ffi/rasterize_cpu.cc (and the CUDA one)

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


def _ffi_forward(means2d, conics, opacities, features, depths, rects, *, width, height):
    """``[N, 2], [N, 3], [N], [N, F], [N], [N, 4] int32`` -> ``out [H, W, F]``, ``final_t [H, W]``,
    ``last [H, W] int32`` (the blend bound, ffi/rasterize_signature.h), ``n_touched [N] int32``,
    ``order [N] int32`` (-1 padded)."""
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


def _ffi_backward(means2d, conics, opacities, features, depths, rects, order, final_t, last, g_out, g_alpha, *,
                  width, height):
    """Cotangents ``g_out [H, W, F]``, ``g_alpha [H, W]`` -> those of means2d, conics, opacities,
    features (shapes of the inputs)."""
    dt = features.dtype
    out_types = (
        jax.ShapeDtypeStruct(means2d.shape, dt),
        jax.ShapeDtypeStruct(conics.shape, dt),
        jax.ShapeDtypeStruct(opacities.shape, dt),
        jax.ShapeDtypeStruct(features.shape, dt),
    )
    # "sequential": jacrev batches the cotangents of the transpose below.
    return jax.ffi.ffi_call(BWD_TARGET, out_types, vmap_method="sequential")(
        means2d, conics, opacities, features, depths, rects, order, final_t, last,
        g_out.astype(dt), g_alpha.astype(dt), width=np.int64(width), height=np.int64(height),
    )


def _ffi_jvp(means2d, conics, opacities, features, rects, order, last, t_means2d, t_conics, t_opacities, t_features,
             *, width, height):
    """K stacked tangents ``[K, N, 2], [K, N, 3], [K, N], [K, N, F]`` -> ``d_out [K, H, W, F]``,
    ``d_alpha [K, H, W]``."""
    k = t_means2d.shape[0]
    f = features.shape[1]
    dt = features.dtype
    out_types = (
        jax.ShapeDtypeStruct((k, height, width, f), dt),
        jax.ShapeDtypeStruct((k, height, width), dt),
    )
    return jax.ffi.ffi_call(JVP_TARGET, out_types, vmap_method="sequential")(
        means2d, conics, opacities, features, rects, order, last, t_means2d, t_conics, t_opacities, t_features,
        width=np.int64(width), height=np.int64(height),
    )


def _sequential_batch(prim, axis_data, args, dims, **params):
    """Batching rule: one ``prim`` call per batch element (``lax.map``). It rebinds ``prim``
    rather than the FFI call so that the mapped call stays differentiable."""
    del axis_data
    mapped = [d is not None for d in dims]
    if not any(mapped):  # a batch trace may hand over values it does not map
        outs = prim.bind(*args, **params)
        return outs, [None] * len(outs)
    xs = [jnp.moveaxis(a, d, 0) for a, d in zip(args, dims) if d is not None]

    def one(xs):
        it = iter(xs)
        return prim.bind(*[next(it) if m else a for a, m in zip(args, mapped)], **params)

    outs = jax.lax.map(one, xs)
    return outs, [0] * len(outs)


# ---------------------------------------------------------------------------------------
# udgs_rasterize: (means2d, conics, opacities, features, depths, rects) ->
#                 (out, final_t, last, n_touched, order)

_rasterize_p = Primitive("udgs_rasterize")
_rasterize_p.multiple_results = True
_rasterize_p.def_impl(_ffi_forward)
mlir.register_lowering(_rasterize_p, mlir.lower_fun(_ffi_forward, multiple_results=True))


@_rasterize_p.def_abstract_eval
def _rasterize_abstract(means2d, conics, opacities, features, depths, rects, *, width, height):
    n, f = features.shape
    dt = features.dtype
    return (
        ShapedArray((height, width, f), dt),
        ShapedArray((height, width), dt),
        ShapedArray((height, width), jnp.int32),
        ShapedArray((n,), jnp.int32),
        ShapedArray((n,), jnp.int32),
    )


def _rasterize_jvp_rule(primals, tangents, *, width, height):
    outs = _rasterize_p.bind(*primals, width=width, height=height)
    out, final_t, last, n_touched, order = outs
    no_tangent = [ad.Zero(jax.typeof(x).to_tangent_aval()) for x in (last, n_touched, order)]
    # depths (the sort key) and rects have no derivative: the order is piecewise constant.
    diff = tangents[:4]
    if all(type(t) is ad.Zero for t in diff):
        return outs, [ad.Zero(jax.typeof(out).to_tangent_aval()), ad.Zero(jax.typeof(final_t).to_tangent_aval()),
                      *no_tangent]
    stacked = [jax.lax.expand_dims(ad.instantiate_zeros(t), (0,)) for t in diff]  # K = 1
    d_out, d_alpha = _rasterize_jvp_p.bind(*primals, order, final_t, last, *stacked, width=width, height=height)
    d_final_t = -jax.lax.squeeze(d_alpha, (0,))  # alpha = 1 - final_t
    return outs, [jax.lax.squeeze(d_out, (0,)), d_final_t, *no_tangent]


ad.primitive_jvps[_rasterize_p] = _rasterize_jvp_rule
batching.fancy_primitive_batchers[_rasterize_p] = functools.partial(_sequential_batch, _rasterize_p)


# ---------------------------------------------------------------------------------------
# udgs_rasterize_jvp: (means2d, conics, opacities, features, depths, rects, order, final_t,
#                      last, t_means2d [K,N,2], t_conics [K,N,3], t_opacities [K,N],
#                      t_features [K,N,F]) -> (d_out [K,H,W,F], d_alpha [K,H,W])
# Linear in the last four operands; depths and final_t are carried for the transpose (the
# backward kernel's operands), the forward-mode kernel does not read them.

_N_PRIMAL = 9
_rasterize_jvp_p = Primitive("udgs_rasterize_jvp")
_rasterize_jvp_p.multiple_results = True


def _jvp_impl(means2d, conics, opacities, features, depths, rects, order, final_t, last, *tangents, width, height):
    return _ffi_jvp(means2d, conics, opacities, features, rects, order, last, *tangents, width=width, height=height)


_rasterize_jvp_p.def_impl(_jvp_impl)
mlir.register_lowering(_rasterize_jvp_p, mlir.lower_fun(_jvp_impl, multiple_results=True))


@_rasterize_jvp_p.def_abstract_eval
def _rasterize_jvp_abstract(*args, width, height):
    features, t_means2d = args[3], args[_N_PRIMAL]
    k, f = t_means2d.shape[0], features.shape[1]
    return ShapedArray((k, height, width, f), features.dtype), ShapedArray((k, height, width), features.dtype)


def _rasterize_jvp_transpose(cts, *args, width, height):
    primal, tangents = args[:_N_PRIMAL], args[_N_PRIMAL:]
    if any(ad.is_undefined_primal(a) for a in primal):
        raise NotImplementedError("udgs_rasterize_jvp is linear only in its tangent operands")
    ct_out, ct_alpha = cts
    if type(ct_out) is ad.Zero and type(ct_alpha) is ad.Zero:
        return [None] * len(args)
    k = tangents[0].aval.shape[0] if ad.is_undefined_primal(tangents[0]) else tangents[0].shape[0]
    ct_out, ct_alpha = ad.instantiate_zeros(ct_out), ad.instantiate_zeros(ct_alpha)

    def backward(g_out, g_alpha):
        return _ffi_backward(*primal, g_out, g_alpha, width=width, height=height)

    if k == 1:  # what grad / vjp produce: one backward call on the plain cotangent images
        grads = [g[None] for g in backward(ct_out[0], ct_alpha[0])]
    elif k == 0:
        grads = [jnp.zeros(t.aval.shape if ad.is_undefined_primal(t) else t.shape, primal[3].dtype) for t in tangents]
    else:
        grads = jax.vmap(backward)(ct_out, ct_alpha)  # one backward call per tangent
    return [None] * _N_PRIMAL + [g if ad.is_undefined_primal(t) else None for g, t in zip(grads, tangents)]


ad.primitive_transposes[_rasterize_jvp_p] = _rasterize_jvp_transpose


def _rasterize_jvp_batch(axis_data, args, dims, *, width, height):
    params = dict(width=width, height=height)
    if all(d is None for d in dims):
        return _rasterize_jvp_p.bind(*args, **params), (None, None)
    if any(d is not None for d in dims[:_N_PRIMAL]):
        return _sequential_batch(_rasterize_jvp_p, axis_data, args, dims, **params)
    # Only tangents are batched (jacfwd, vmap over directions): fold the batch into K so
    # that one kernel pass carries all of them.
    size = axis_data.size
    stacked = []
    for t, d in zip(args[_N_PRIMAL:], dims[_N_PRIMAL:]):
        t = jnp.broadcast_to(t, (size, *t.shape)) if d is None else jnp.moveaxis(t, d, 0)
        stacked.append(t.reshape((size * t.shape[1], *t.shape[2:])))
    d_out, d_alpha = _rasterize_jvp_p.bind(*args[:_N_PRIMAL], *stacked, **params)
    return (d_out.reshape((size, -1, *d_out.shape[1:])), d_alpha.reshape((size, -1, *d_alpha.shape[1:]))), (0, 0)


batching.fancy_primitive_batchers[_rasterize_jvp_p] = _rasterize_jvp_batch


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
        ``features`` in both modes (``grad``/``vjp``/``jacrev`` and ``jvp``/``linearize``/
        ``jacfwd``). float32 and float64 (with ``jax_enable_x64``) are supported.
    """
    _check_platform()
    dt = jnp.result_type(means2d, conics, opacities, features)
    if not jnp.issubdtype(dt, jnp.floating) or dt not in (jnp.float32, jnp.float64):
        dt = jnp.float32
    args = [jnp.asarray(a, dt) for a in (means2d, conics, opacities, features, depths)]
    rects = jnp.asarray(rects, jnp.int32)
    out, final_t, _, n_touched, _ = _rasterize_p.bind(*args, rects, width=int(width), height=int(height))
    return Raster(out, 1.0 - final_t, n_touched)
