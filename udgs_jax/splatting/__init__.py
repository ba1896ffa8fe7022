"""Differentiable 3D Gaussian splatting: ``render`` and its pure-JAX reference.

``render`` = :func:`projection.project` (JAX, Eq. 4) followed by
:func:`rasterize.rasterize` (XLA FFI kernel with a hand-written backward, Eqs. 3 and 5).
``render(..., rasterizer=rasterize_reference)`` swaps in the dense reference.
"""
from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp

from udgs_jax._pytree import pytree_dataclass
from udgs_jax.geometry import Camera
from udgs_jax.splatting.projection import LOW_PASS, Projected, block_low_pass, project
from udgs_jax.splatting.rasterize import Raster, rasterize
from udgs_jax.splatting.reference import rasterize_reference

__all__ = ["RenderOutput", "render", "render_reference", "project", "rasterize", "rasterize_reference"]


@pytree_dataclass
class RenderOutput:
    """What ``render`` returns.

    Attributes:
        color: ``[H, W, 3]`` ``sum_i c_i alpha_i T_i`` over a black background (Eq. 3).
        depth: ``[H, W]`` ``sum_i z_i alpha_i T_i`` (Eq. 5; not divided by ``alpha``).
        alpha: ``[H, W]`` accumulated opacity ``1 - T_final``.
        visible: ``[N]`` bool, the Gaussian was blended into at least one pixel (no gradient).
        n_touched: ``[N]`` int32, number of pixels it was blended into (no gradient).
        radii: ``[N]`` int32 projected radius in pixels, 0 if culled (no gradient).
        means2d: ``[N, 2]`` projected centres (no gradient).
    """

    color: jnp.ndarray
    depth: jnp.ndarray
    alpha: jnp.ndarray
    visible: jnp.ndarray
    n_touched: jnp.ndarray
    radii: jnp.ndarray
    means2d: jnp.ndarray


def render(
    means: jnp.ndarray,
    scales: jnp.ndarray,
    quats: jnp.ndarray,
    colors: jnp.ndarray,
    opacities: jnp.ndarray,
    cam: Camera,
    T_cw: jnp.ndarray,
    *,
    means2d_offset: Optional[jnp.ndarray] = None,
    rs_twist: Optional[jnp.ndarray] = None,
    rasterizer: Callable[..., Raster] = rasterize,
    low_pass: float = LOW_PASS,
) -> RenderOutput:
    """Render colour, depth and opacity of a set of 3D Gaussians.

    Args:
        means: ``[N, 3]`` world-frame centres.
        scales: ``[N, 3]`` positive standard deviations (linear, not log).
        quats: ``[N, 4]`` wxyz rotations, normalised inside.
        colors: ``[N, 3]``.
        opacities: ``[N]`` in ``[0, 1]`` (activations belong to the caller).
        cam: static :class:`~udgs_jax.geometry.Camera`.
        T_cw: ``[4, 4]`` world-to-camera pose.
        means2d_offset: optional ``[N, 2]`` added to the projected centres (pass zeros):
            its gradient is the view-space positional gradient that 3DGS densification
            accumulates (``d loss / d means2d`` in pixels).
        rs_twist: optional ``[6]`` ``[rho, theta]``: the camera's motion from the first
            row's exposure to the last's (a rolling shutter; ``T_cw`` is the middle row's
            pose); each Gaussian is projected at the pose of the row it falls on, to first
            order (:func:`~udgs_jax.splatting.projection.shutter_means`). None: a global shutter.
        rasterizer: the tile stage; the FFI kernel by default, ``rasterize_reference`` for
            the dense reference.
        low_pass: screen-space low-pass variance in pixels^2 (static; see
            :func:`~udgs_jax.splatting.projection.block_low_pass`).

    Returns:
        :class:`RenderOutput`. ``color``, ``depth`` and ``alpha`` are differentiable w.r.t.
        every array argument (``T_cw`` included). Works under ``jit``, ``grad``, ``vmap``
        (sequentially over the batch), ``scan`` and with ``N = 0``. A Gaussian with
        non-finite geometry or opacity is culled; non-finite colours propagate into the
        pixels the Gaussian covers.
    """
    dt = jnp.result_type(means, scales, quats, colors, opacities, T_cw)
    means, scales, quats, colors, opacities, T_cw = (
        jnp.asarray(a, dt) for a in (means, scales, quats, colors, opacities, T_cw)
    )
    proj = project(means, scales, quats, opacities, cam, T_cw, low_pass,
                   None if rs_twist is None else jnp.asarray(rs_twist, dt))
    features = jnp.concatenate([colors, proj.depths[:, None]], axis=-1)
    means2d = proj.means2d if means2d_offset is None else proj.means2d + jnp.asarray(means2d_offset, dt)
    raster = rasterizer(
        means2d, proj.conics, opacities, features, jax.lax.stop_gradient(proj.depths), proj.rects,
        cam.width, cam.height,
    )
    n_touched = jax.lax.stop_gradient(raster.n_touched)
    return RenderOutput(
        color=raster.features[..., :3],
        depth=raster.features[..., 3],
        alpha=raster.alpha,
        visible=n_touched > 0,
        n_touched=n_touched,
        radii=proj.radii,
        means2d=jax.lax.stop_gradient(proj.means2d),
    )


def render_reference(means, scales, quats, colors, opacities, cam: Camera, T_cw) -> RenderOutput:
    """``render`` with the dense pure-JAX tile stage (slow; for tests and debugging)."""
    return render(means, scales, quats, colors, opacities, cam, T_cw, rasterizer=rasterize_reference)
