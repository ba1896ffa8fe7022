"""Interquartile-range outlier filter for predicted depth (UDGS-SLAM Sec. 4.1).

Monocular depth networks produce heavy right tails at depth discontinuities (the paper's
Fig. 3); values outside Tukey's fences ``[Q1 - k IQR, Q3 + k IQR]`` are marked invalid so
that they neither enter the geometric loss nor seed Gaussians. ``k = 0`` is the paper's
literal "within the IQR" (keeps about half of the pixels).

Quartiles come from ``jnp.nanquantile`` with invalid pixels set to NaN, so shapes stay
static and the filter jit-compiles once per image size. In local mode the image is cut
into fixed patches by padding and reshaping (no data-dependent shapes).
"""
from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp

#: Defaults chosen by measurement on the TUM sequences here (experiments/results/iqr_defaults.md).
DEFAULT_K = 1.5
DEFAULT_MODE = "local"
DEFAULT_PATCH = 32
DEFAULT_MIN_COUNT = 64


def _fences(x: jnp.ndarray, k, axis) -> tuple[jnp.ndarray, jnp.ndarray]:
    q = jnp.nanquantile(x, jnp.array([0.25, 0.75], x.dtype), axis=axis)
    iqr = q[1] - q[0]
    return q[0] - k * iqr, q[1] + k * iqr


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

    lo_g, hi_g = _fences(x, k, axis=None)
    if mode == "global":
        lo, hi = lo_g, hi_g
    elif mode == "local":
        H, W = depth.shape
        ph, pw = -H % patch, -W % patch
        xp = jnp.pad(x, ((0, ph), (0, pw)), constant_values=jnp.nan)
        nh, nw = xp.shape[0] // patch, xp.shape[1] // patch
        tiles = xp.reshape(nh, patch, nw, patch).transpose(0, 2, 1, 3).reshape(nh, nw, patch * patch)
        lo_t, hi_t = _fences(tiles, k, axis=-1)
        enough = jnp.sum(~jnp.isnan(tiles), axis=-1) >= min_count
        lo_t = jnp.where(enough, lo_t, lo_g)
        hi_t = jnp.where(enough, hi_t, hi_g)
        up = lambda t: jnp.repeat(jnp.repeat(t, patch, 0), patch, 1)[:H, :W]
        lo, hi = up(lo_t), up(hi_t)
    else:
        raise ValueError(f"iqr_filter: mode must be 'global' or 'local', got {mode!r}")
    # NaN comparisons are False, so invalid pixels stay invalid.
    return ok & (x >= lo) & (x <= hi)
