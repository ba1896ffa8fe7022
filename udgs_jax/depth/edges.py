"""Depth-discontinuity mask for a predicted depth map.

A sensor sees a silhouette as a step: the pixel on either side has the depth of its own
surface, and where it cannot see (a Kinect shadow, a surface out of range) it says nothing.
A depth network, or any depth that is interpolated, says something everywhere: across a
silhouette and across what the sensor could not see it predicts a ramp from the near
surface to the far one. Those values lie between the two surfaces, inside the range of
their neighbourhood, so the IQR filter (``udgs_jax.depth.iqr``, Sec. 4.1) keeps them; back-
projected, they become a sheet of floaters joining the object to its background, and the
tracker is pulled by a depth no surface has.

What tells a ramp from a surface is its slope in log depth. A surface changes ``log d`` by
little per pixel: on TUM fr3_teddy's sensor depth (frames 0, 50, 100, 150) the median is
0.003-0.004 and the 90th percentile 0.01 per pixel at 640 px width; a floor seen 10 degrees
below the horizon gives ``cot(10 deg) / f`` = 0.011. A silhouette ramp changes it by
``log(d_far / d_near) / n`` over its ``n`` pixels: 0.7 / 10 = 0.07 for a bear 1 m in front
of a wall 2 m away. This module marks the pixels whose largest log-depth difference to a
4-neighbour exceeds a threshold. Both a surface's and a ramp's per-pixel slope halve when
the image doubles, so the threshold is given at :data:`REF_WIDTH` and scaled by ``REF_WIDTH / W``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

#: Image width at which the threshold is stated (TUM's native width).
REF_WIDTH = 640.0


@jax.jit
def log_depth_slope(depth: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    """Per pixel, the largest ``|log d_p - log d_q|`` over its valid 4-neighbours ``q``.

    Args:
        depth: float [H, W] metres.
        valid: bool [H, W]; invalid pixels neither have nor contribute a slope.
    Returns:
        float [H, W], 0 where the pixel or all its neighbours are invalid.
    """
    valid = valid & (depth > 0)
    ld = jnp.log(jnp.where(valid, depth, 1.0))
    dy = jnp.where(valid[1:] & valid[:-1], jnp.abs(ld[1:] - ld[:-1]), 0.0)  # [H-1, W]
    dx = jnp.where(valid[:, 1:] & valid[:, :-1], jnp.abs(ld[:, 1:] - ld[:, :-1]), 0.0)  # [H, W-1]
    zr = jnp.zeros((1, depth.shape[1]), ld.dtype)
    zc = jnp.zeros((depth.shape[0], 1), ld.dtype)
    # a difference belongs to both pixels of its pair
    slope = jnp.maximum(jnp.concatenate([dy, zr], 0), jnp.concatenate([zr, dy], 0))
    slope = jnp.maximum(slope, jnp.maximum(jnp.concatenate([dx, zc], 1), jnp.concatenate([zc, dx], 1)))
    return jnp.where(valid, slope, 0.0)


def discontinuity_mask(depth: jnp.ndarray, valid: jnp.ndarray, threshold: float) -> jnp.ndarray:
    """Pixels on a depth discontinuity or a ramp across one.

    Args:
        depth: float [H, W] metres.
        valid: bool [H, W].
        threshold: log-depth difference per pixel at :data:`REF_WIDTH` px width (> 0);
            scaled by ``REF_WIDTH / W`` for an image ``W`` pixels wide.
    Returns:
        bool [H, W], True where the pixel is valid and its slope exceeds the threshold.
    """
    if not threshold > 0:
        raise ValueError(f"discontinuity threshold must be > 0, got {threshold}")
    per_px = threshold * REF_WIDTH / depth.shape[1]
    return _above(jnp.asarray(depth), jnp.asarray(valid), per_px)


@jax.jit
def _above(depth, valid, per_px):
    # one compiled call per image size: 3.0 ms a 320x240 frame against 8.8 ms eager (medians
    # of 5 x 50 calls, 2-core AMD machine, nothing else running)
    return valid & (log_depth_slope(depth, valid) > per_px)
