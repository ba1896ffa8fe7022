"""Separable 'valid' window sums, the local moments of SSIM (:func:`udgs_jax.slam.losses.ssim_map`).

``window_sum(x, g)``: ``x [..., H, W, C]`` -> ``[..., H-k+1, W-k+1, C]``,
``y[i, j] = sum_{a, b} g[a] g[b] x[i + a, j + b]`` for a 1D window ``g`` of ``k`` taps.

Two implementations of the same linear map:

* :func:`window_sum_reference`: two banded matrix products, one per image axis. On XLA's
  CPU backend these ran forward and backward 5-10x faster than shifted slices or a
  depthwise convolution, but they do about ``H / k`` times the arithmetic needed: D-SSIM's
  forward and backward took 15.5-16.5 ms per 320x240 view with them, 8.6 with the kernel
  (experiments/results/speed.md). It is what GPUs run, and what the tests hold the kernel
  to.
* a custom call on the CPU (``ffi/blur_cpu.cc``): ``k`` multiply-adds per element and
  pass, vectorised over each (column, channel) row.

:func:`window_sum` is a linear primitive whose transpose (:func:`window_sum_adjoint`, also a
kernel on the CPU) is the adjoint 'full' window sum, so ``grad``, ``jvp``, ``linearize`` and
``vmap`` work as for the reference.
"""
from __future__ import annotations

import numpy as np

import jax
import jax.numpy as jnp
from jax.core import ShapedArray
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

TARGET = "udgs_window_sum"


def _register() -> bool:
    try:
        from udgs_jax.slam import _blur_cpu  # type: ignore[attr-defined]
    except ImportError:
        return False  # an older build: the banded products everywhere (correct, slower on the CPU)
    for name, capsule in _blur_cpu.registrations().items():
        jax.ffi.register_ffi_target(name, capsule, platform="cpu")
    return True


HAS_CPU_KERNEL = _register()


def _band(n: int, g: np.ndarray) -> np.ndarray:
    """``[n - k + 1, n]`` matrix whose rows are the 'valid' positions of the window ``g``."""
    k = len(g)
    m = np.zeros((max(n - k + 1, 0), n), np.float64)
    for i in range(n - k + 1):
        m[i, i:i + k] = g
    return m


def window_sum_reference(x: jnp.ndarray, taps) -> jnp.ndarray:
    """:func:`window_sum` as two banded matrix products (pure JAX)."""
    g = np.asarray(taps, np.float64)
    H, W = x.shape[-3], x.shape[-2]
    bh, bw = jnp.asarray(_band(H, g), x.dtype), jnp.asarray(_band(W, g), x.dtype)
    return jnp.einsum("jw,...iwc->...ijc", bw, jnp.einsum("ih,...hwc->...iwc", bh, x))


def _adjoint_reference(y: jnp.ndarray, taps) -> jnp.ndarray:
    g = np.asarray(taps, np.float64)
    k = len(g)
    H, W = y.shape[-3] + k - 1, y.shape[-2] + k - 1
    bh, bw = jnp.asarray(_band(H, g), y.dtype), jnp.asarray(_band(W, g), y.dtype)
    return jnp.einsum("ih,...iwc->...hwc", bh, jnp.einsum("jw,...ijc->...iwc", bw, y))


window_sum_p = Primitive("udgs_window_sum")
window_sum_adjoint_p = Primitive("udgs_window_sum_adjoint")


def window_sum(x: jnp.ndarray, taps) -> jnp.ndarray:
    """``x [..., H, W, C]`` (float32 or float64) -> ``[..., H-k+1, W-k+1, C]``, the separable
    sum of the window ``taps`` (a 1D sequence of ``k`` floats, static) over each valid
    position."""
    x = jnp.asarray(x)
    taps = tuple(float(t) for t in np.asarray(taps, np.float64).ravel())
    if x.ndim < 3 or len(taps) == 0 or x.shape[-3] < len(taps) or x.shape[-2] < len(taps):
        raise ValueError(f"window_sum: x [..., H, W, C] with H, W >= {len(taps)} taps, got {x.shape}")
    if x.dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"window_sum: float32 or float64, got {x.dtype}")
    return window_sum_p.bind(x, taps=taps)


def window_sum_adjoint(y: jnp.ndarray, taps) -> jnp.ndarray:
    """The transpose of :func:`window_sum`: ``[..., H', W', C]`` -> ``[..., H'+k-1, W'+k-1, C]``."""
    y = jnp.asarray(y)
    taps = tuple(float(t) for t in np.asarray(taps, np.float64).ravel())
    return window_sum_adjoint_p.bind(y, taps=taps)


def _abstract(x, *, taps, sign):
    k = len(taps)
    return ShapedArray(x.shape[:-3] + (x.shape[-3] + sign * (k - 1), x.shape[-2] + sign * (k - 1), x.shape[-1]),
                       x.dtype)


window_sum_p.def_abstract_eval(lambda x, *, taps: _abstract(x, taps=taps, sign=-1))
window_sum_adjoint_p.def_abstract_eval(lambda y, *, taps: _abstract(y, taps=taps, sign=1))
window_sum_p.def_impl(lambda x, *, taps: jax.jit(window_sum_reference, static_argnums=1)(x, taps))
window_sum_adjoint_p.def_impl(lambda y, *, taps: jax.jit(_adjoint_reference, static_argnums=1)(y, taps))
mlir.register_lowering(window_sum_p, mlir.lower_fun(lambda x, *, taps: window_sum_reference(x, taps),
                                                     multiple_results=False))
mlir.register_lowering(window_sum_adjoint_p, mlir.lower_fun(lambda y, *, taps: _adjoint_reference(y, taps),
                                                             multiple_results=False))
if HAS_CPU_KERNEL:
    _ffi = jax.ffi.ffi_lowering(TARGET)
    mlir.register_lowering(
        window_sum_p, lambda ctx, x, *, taps: _ffi(ctx, x, taps=np.asarray(taps, np.float64), adjoint=False),
        platform="cpu")
    mlir.register_lowering(
        window_sum_adjoint_p, lambda ctx, y, *, taps: _ffi(ctx, y, taps=np.asarray(taps, np.float64), adjoint=True),
        platform="cpu")

ad.deflinear2(window_sum_p, lambda ct, x, *, taps: [window_sum_adjoint_p.bind(ad.instantiate_zeros(ct), taps=taps)])
ad.deflinear2(window_sum_adjoint_p, lambda ct, y, *, taps: [window_sum_p.bind(ad.instantiate_zeros(ct), taps=taps)])


def _batch(prim):
    def rule(args, dims, *, taps):
        (x,), (d,) = args, dims
        # the window runs over the last three axes; a batch axis among them moves to the front
        if d >= x.ndim - 3:
            x, d = jnp.moveaxis(x, d, 0), 0
        return prim.bind(x, taps=taps), d
    return rule


batching.primitive_batchers[window_sum_p] = _batch(window_sum_p)
batching.primitive_batchers[window_sum_adjoint_p] = _batch(window_sum_adjoint_p)
