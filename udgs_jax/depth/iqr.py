"""Interquartile-range outlier filter for predicted depth (UDGS-SLAM Sec. 4.1).

Monocular depth networks produce heavy right tails at depth discontinuities (the paper's
Fig. 3); values outside Tukey's fences ``[Q1 - k IQR, Q3 + k IQR]`` are marked invalid so
that they neither enter the geometric loss nor seed Gaussians. ``k = 0`` is the paper's
literal "within the IQR" (keeps about half of the pixels).

Quartiles are ``jnp.nanquantile``'s (linear interpolation) of the valid pixels, invalid
ones set to NaN, so shapes stay static and the filter jit-compiles once per image size. In
local mode the image is cut into fixed patches by padding and reshaping (no data-dependent
shapes).

How they are computed: XLA's CPU sort is slow (a 320x240 frame's quartiles by
``nanquantile`` cost tens of milliseconds), so on the CPU the two order statistics around
each quartile are selected (``std::nth_element``, O(n)) by a small FFI kernel
(``ffi/iqr_cpu.cc``), and the interpolation between them uses ``nanquantile``'s own
arithmetic: the same fences bit for bit, the same mask. Other platforms sort
(``lax.platform_dependent``). :func:`iqr_filter_reference` keeps the plain
``nanquantile`` version that the tests hold the fast one to.
"""
from __future__ import annotations

import functools
from typing import Callable, Optional

import jax
import jax.numpy as jnp

#: Defaults chosen by measurement on the TUM sequences here (experiments/results/iqr_defaults.md).
DEFAULT_K = 1.5
DEFAULT_MODE = "local"
DEFAULT_PATCH = 32
DEFAULT_MIN_COUNT = 64


_ORDER_STATS_TARGET = "udgs_order_stats"
_registered = False


def _register_order_stats() -> None:
    """Register the CPU selection kernel with XLA (once, at first use)."""
    global _registered
    if _registered:
        return
    try:
        from udgs_jax.depth import _iqr_cpu  # type: ignore[attr-defined]
    except ImportError as e:
        raise ImportError(
            f"The IQR filter's CPU kernel (udgs_jax/depth/_iqr_cpu*.so) is not built or cannot be loaded ({e}). "
            "Rebuild it with `pip install -e .` from the repository root."
        ) from e
    for name, capsule in _iqr_cpu.registrations().items():
        jax.ffi.register_ffi_target(name, capsule, platform="cpu")
    _registered = True


def _order_stats_select(x: jnp.ndarray, ranks: jnp.ndarray) -> jnp.ndarray:
    """``x [B, L]`` (NaN = absent), ``ranks [B, R]`` -> the ranks-th smallest present values."""
    _register_order_stats()
    out = jax.ShapeDtypeStruct(ranks.shape, x.dtype)
    return jax.ffi.ffi_call(_ORDER_STATS_TARGET, out, vmap_method="broadcast_all")(x, ranks.astype(jnp.int32))


def _order_stats_sort(x: jnp.ndarray, ranks: jnp.ndarray) -> jnp.ndarray:
    """The same by sorting (NaN last), for platforms without the selection kernel."""
    return jnp.take_along_axis(jnp.sort(x, axis=-1), ranks, axis=-1)


def _fences_select(x: jnp.ndarray, k) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Tukey fences of the non-NaN values of each row of ``x [B, L]``, with
    ``jnp.nanquantile(x, [0.25, 0.75], axis=-1)``'s arithmetic (its ``_quantile`` with
    ``squash_nans``): positions ``q (n - 1)`` in x's dtype, the two order statistics around
    each, ``low (1 - w) + high w``. Only the order statistics come from selection."""
    q = jnp.array([0.25, 0.75], x.dtype)[:, None]                    # [2, 1]
    counts = jnp.sum(~jnp.isnan(x), axis=-1, dtype=x.dtype)[None]  # [1, B]
    pos = q * (counts - 1)
    low, high = jnp.floor(pos), jnp.ceil(pos)
    high_weight = pos - low
    low_weight = 1 - high_weight
    low = jnp.maximum(0, jnp.minimum(low, counts - 1)).astype(jnp.int32)
    high = jnp.maximum(0, jnp.minimum(high, counts - 1)).astype(jnp.int32)
    ranks = jnp.concatenate([low, high], axis=0).T                    # [B, 4]: lo25, lo75, hi25, hi75
    vals = jax.lax.platform_dependent(x, ranks, cpu=_order_stats_select, default=_order_stats_sort).T
    quart = vals[:2] * low_weight + vals[2:] * high_weight            # [2, B]
    iqr = quart[1] - quart[0]
    return quart[0] - k * iqr, quart[1] + k * iqr


def _fences_nanquantile(x: jnp.ndarray, k) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The reference: ``jnp.nanquantile`` per row of ``x [B, L]``."""
    q = jnp.nanquantile(x, jnp.array([0.25, 0.75], x.dtype), axis=-1)
    iqr = q[1] - q[0]
    return q[0] - k * iqr, q[1] + k * iqr


def _iqr_filter(depth, valid, k, mode, patch, min_count, log_space, fences: Callable) -> jnp.ndarray:
    depth = jnp.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"iqr_filter expects depth [H, W], got shape {depth.shape}")
    if not jnp.issubdtype(depth.dtype, jnp.floating):
        depth = depth.astype(jnp.float32)
    ok = jnp.isfinite(depth) & (depth > 0)
    if valid is not None:
        if valid.shape != depth.shape:
            raise ValueError(f"iqr_filter: valid {valid.shape} and depth {depth.shape} differ in shape")
        ok = ok & valid.astype(bool)
    x = jnp.log(jnp.where(ok, depth, 1.0)) if log_space else depth
    x = jnp.where(ok, x, jnp.nan)

    lo_g, hi_g = fences(x.reshape(1, -1), k)
    lo_g, hi_g = lo_g[0], hi_g[0]
    if mode == "global":
        lo, hi = lo_g, hi_g
    elif mode == "local":
        H, W = depth.shape
        ph, pw = -H % patch, -W % patch
        xp = jnp.pad(x, ((0, ph), (0, pw)), constant_values=jnp.nan)
        nh, nw = xp.shape[0] // patch, xp.shape[1] // patch
        tiles = xp.reshape(nh, patch, nw, patch).transpose(0, 2, 1, 3).reshape(nh * nw, patch * patch)
        lo_t, hi_t = fences(tiles, k)
        enough = jnp.sum(~jnp.isnan(tiles), axis=-1) >= min_count
        lo_t = jnp.where(enough, lo_t, lo_g).reshape(nh, nw)
        hi_t = jnp.where(enough, hi_t, hi_g).reshape(nh, nw)
        up = lambda t: jnp.repeat(jnp.repeat(t, patch, 0), patch, 1)[:H, :W]  # noqa: E731
        lo, hi = up(lo_t), up(hi_t)
    else:
        raise ValueError(f"iqr_filter: mode must be 'global' or 'local', got {mode!r}")
    # NaN comparisons are False, so invalid pixels stay invalid.
    return ok & (x >= lo) & (x <= hi)


@functools.partial(jax.jit, static_argnames=("mode", "patch", "min_count", "log_space"))
def iqr_filter(
    depth: jnp.ndarray,
    valid: Optional[jnp.ndarray] = None,
    k: float = DEFAULT_K,
    *,
    mode: str = DEFAULT_MODE,
    patch: int = DEFAULT_PATCH,
    min_count: int = DEFAULT_MIN_COUNT,
    log_space: bool = False,
) -> jnp.ndarray:
    """Mark depth values outside the interquartile fences as invalid.

    Args:
        depth: float [H, W] depth in metres.
        valid: bool [H, W] pixels to consider (default: finite and > 0). Invalid pixels
            neither count in the statistics nor come back valid.
        k: fence multiplier (traced: changing it does not recompile). Fences are
            ``[Q1 - k IQR, Q3 + k IQR]``; ``k = 0`` keeps only ``[Q1, Q3]``.
        mode: ``"global"`` (quartiles of the whole image) or ``"local"`` (quartiles per
            ``patch x patch`` tile; tiles with fewer than ``min_count`` valid pixels use the
            global fences, since quartiles of a handful of values are noise).
        patch: tile size in pixels for local mode (the image is NaN-padded to a multiple).
        min_count: minimum valid pixels for a tile's own statistics.
        log_space: compute quartiles of ``log(depth)``; fences are then multiplicative,
            which suits depth's right-skewed spread.
    Returns:
        bool [H, W]: ``valid`` and within the fences.
    """
    return _iqr_filter(depth, valid, k, mode, patch, min_count, log_space, _fences_select)


@functools.partial(jax.jit, static_argnames=("mode", "patch", "min_count", "log_space"))
def iqr_filter_reference(
    depth: jnp.ndarray,
    valid: Optional[jnp.ndarray] = None,
    k: float = DEFAULT_K,
    *,
    mode: str = DEFAULT_MODE,
    patch: int = DEFAULT_PATCH,
    min_count: int = DEFAULT_MIN_COUNT,
    log_space: bool = False,
) -> jnp.ndarray:
    """:func:`iqr_filter` with the quartiles from ``jnp.nanquantile`` (a full sort): the
    slow reference that the selection-based filter must match exactly."""
    return _iqr_filter(depth, valid, k, mode, patch, min_count, log_space, _fences_nanquantile)
