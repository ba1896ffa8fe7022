"""Projection of 3D Gaussians to the image (the paper's Eq. 4), in JAX.

This half of the renderer is plain JAX so that autodiff carries gradients from the 2D
means, conics and depths back to the 3D means, scales, rotations and the camera pose
``T_cw`` (the chain rule of the paper's Eqs. 6-7 is then exact by construction). The
tile stage (``rasterize``) consumes what this returns.

Conventions (3DGS / gsplat):

* ``mu_c = R mu_w + t``; Gaussians with ``z <= 0.01`` m, non-finite parameters or a
  non-positive-definite 2D covariance are culled (empty tile rectangle, radius 0).
* EWA splatting: ``Sigma2d = J R Sigma3d R^T J^T + 0.3 I`` with the perspective Jacobian
  ``J`` evaluated at the mean; as in 3DGS, ``x/z`` and ``y/z`` are clamped to 1.3x the
  half field of view inside ``J`` only, which keeps splats far outside the frustum from
  exploding.
* ``Sigma3d = R S S^T R^T`` with ``S = diag(scales)`` and ``R`` from the (normalised)
  quaternion, wxyz.
* Radius ``ceil(3 sqrt(lambda_max))``; the Gaussian is binned into the 16x16 tiles its
  bounding square touches.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from udgs_jax._pytree import pytree_dataclass
from udgs_jax.geometry import Camera, quat_to_rotmat

TILE_SIZE = 16
NEAR_PLANE = 0.01
LOW_PASS = 0.3


@pytree_dataclass
class Projected:
    """Per-Gaussian screen-space quantities.

    Attributes:
        means2d: ``[N, 2]`` pixel coordinates ``(u, v)``.
        conics: ``[N, 3]`` upper triangle ``(a, b, c)`` of ``Sigma2d^-1``.
        depths: ``[N]`` camera-frame ``z`` (metres).
        radii: ``[N]`` int32 pixel radius, 0 where culled (no gradient).
        rects: ``[N, 4]`` int32 tile rectangle ``(x0, y0, x1, y1)``, half-open, empty where
            culled (no gradient).
    """

    means2d: jnp.ndarray
    conics: jnp.ndarray
    depths: jnp.ndarray
    radii: jnp.ndarray
    rects: jnp.ndarray


def covariance3d(scales: jnp.ndarray, quats: jnp.ndarray) -> jnp.ndarray:
    """``scales [N, 3]`` (linear), ``quats [N, 4]`` wxyz -> ``Sigma3d [N, 3, 3]``."""
    M = quat_to_rotmat(quats) * scales[:, None, :]
    return M @ jnp.swapaxes(M, -1, -2)


def project(
    means: jnp.ndarray,
    scales: jnp.ndarray,
    quats: jnp.ndarray,
    opacities: jnp.ndarray,
    cam: Camera,
    T_cw: jnp.ndarray,
) -> Projected:
    """Project Gaussians into ``cam`` at pose ``T_cw``.

    Args:
        means: ``[N, 3]`` world-frame centres.
        scales: ``[N, 3]`` positive standard deviations (metres).
        quats: ``[N, 4]`` wxyz rotations (normalised here).
        opacities: ``[N]`` in ``[0, 1]``; used only to cull non-finite values.
        cam: the (static) camera.
        T_cw: ``[4, 4]`` world-to-camera pose.

    Returns:
        :class:`Projected`; float fields share the inputs' dtype.
    """
    dtype = means.dtype
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    pc = means @ R.T + t
    finite = (
        jnp.all(jnp.isfinite(pc), axis=-1)
        & jnp.all(jnp.isfinite(scales), axis=-1)
        & jnp.all(jnp.isfinite(quats), axis=-1)
        & jnp.isfinite(opacities)
    )
    z_raw = pc[:, 2]
    in_front = finite & (z_raw > NEAR_PLANE)
    # Culled Gaussians are evaluated at a harmless point so that neither the values nor
    # the gradients of the live ones are polluted by inf/NaN through jnp.where.
    safe_pc = jnp.where(in_front[:, None], pc, jnp.array([0.0, 0.0, 1.0], dtype))
    safe_scales = jnp.where(in_front[:, None], scales, jnp.ones_like(scales))
    safe_quats = jnp.where(in_front[:, None], quats, jnp.array([1.0, 0.0, 0.0, 0.0], dtype))
    x, y, z = safe_pc[:, 0], safe_pc[:, 1], safe_pc[:, 2]
    inv_z = 1.0 / z

    tan_x, tan_y = cam.tan_half_fov
    tx = jnp.clip(x * inv_z, -1.3 * tan_x, 1.3 * tan_x) * z
    ty = jnp.clip(y * inv_z, -1.3 * tan_y, 1.3 * tan_y) * z
    # Sigma2d = (J R M)(J R M)^T with M = R_q diag(s), written as [N]-wise arithmetic:
    # XLA's CPU batched 3x3 matmuls cost several times more than these fused loops.
    # J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]]; rows of A = J R are [N, 3].
    a0 = (cam.fx * inv_z)[:, None] * R[0][None, :] - (cam.fx * tx * inv_z * inv_z)[:, None] * R[2][None, :]
    a1 = (cam.fy * inv_z)[:, None] * R[1][None, :] - (cam.fy * ty * inv_z * inv_z)[:, None] * R[2][None, :]
    M = quat_to_rotmat(safe_quats) * safe_scales[:, None, :]  # [N, 3, 3], M[:, i, k] = Rq_ik s_k
    b0 = jnp.sum(a0[:, :, None] * M, axis=1)  # rows of A M, [N, 3]
    b1 = jnp.sum(a1[:, :, None] * M, axis=1)
    a = jnp.sum(b0 * b0, axis=-1) + LOW_PASS
    b = jnp.sum(b0 * b1, axis=-1)
    c = jnp.sum(b1 * b1, axis=-1) + LOW_PASS
    det = a * c - b * b
    ok = in_front & (det > 0)
    safe_det = jnp.where(ok, det, 1.0)
    conics = jnp.stack([c / safe_det, -b / safe_det, a / safe_det], -1)

    u = cam.fx * x * inv_z + cam.cx
    v = cam.fy * y * inv_z + cam.cy
    means2d = jnp.stack([u, v], -1)

    # Radius and tiles carry no gradient (integers, as in every 3DGS rasterizer).
    a_, c_, det_ = (jax.lax.stop_gradient(q) for q in (a, c, safe_det))
    mid = 0.5 * (a_ + c_)
    lam = mid + jnp.sqrt(jnp.maximum(0.1, mid * mid - det_))
    radius = jnp.ceil(3.0 * jnp.sqrt(lam))
    u_, v_ = jax.lax.stop_gradient(u), jax.lax.stop_gradient(v)
    tiles_x = (cam.width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (cam.height + TILE_SIZE - 1) // TILE_SIZE
    # Clip in float before the int cast: far-off splats would overflow int32.
    x0 = jnp.clip(jnp.floor((u_ - radius) / TILE_SIZE), 0, tiles_x)
    x1 = jnp.clip(jnp.floor((u_ + radius + TILE_SIZE - 1) / TILE_SIZE), 0, tiles_x)
    y0 = jnp.clip(jnp.floor((v_ - radius) / TILE_SIZE), 0, tiles_y)
    y1 = jnp.clip(jnp.floor((v_ + radius + TILE_SIZE - 1) / TILE_SIZE), 0, tiles_y)
    ok = ok & (x1 > x0) & (y1 > y0) & jnp.isfinite(radius)
    rects = jnp.where(ok[:, None], jnp.stack([x0, y0, x1, y1], -1), 0).astype(jnp.int32)
    radii = jnp.where(ok, radius, 0).astype(jnp.int32)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii, rects=rects)
