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

import functools

import jax
import jax.numpy as jnp

from udgs_jax._pytree import pytree_dataclass
from udgs_jax.geometry import Camera, quat_to_rotmat
from udgs_jax.splatting.components import stack, unstack

TILE_SIZE = 16
NEAR_PLANE = 0.01
LOW_PASS = 0.3


def block_low_pass(f: int, low_pass: float = LOW_PASS) -> float:
    """The low-pass variance (in reduced pixels^2) of a render that matches the full
    resolution render block-averaged by ``f``.

    Block averaging convolves each splat with the ``f``-sample box, of variance
    ``(f^2 - 1) / 12`` full pixels^2, on top of the full-resolution low-pass; in reduced
    pixels both shrink by ``f^2``: ``(low_pass + (f^2 - 1) / 12) / f^2`` (0.1375 at f = 2
    where the plain 0.3 would blur each splat by 2.2x the variance the target has).
    """
    return (low_pass + (f * f - 1) / 12.0) / (f * f)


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


def shutter_means(means: jnp.ndarray, cam: Camera, T_cw: jnp.ndarray, rs_twist: jnp.ndarray) -> jnp.ndarray:
    """World-frame centres ``means [N, 3]`` moved so that ``T_cw`` projects them where a
    rolling-shutter camera sees them, to first order.

    Row ``v`` of ``H`` is exposed at ``Exp(kappa(v) rs_twist) T_cw`` with
    ``kappa(v) = (v + 1/2) / H - 1/2`` (the middle row at ``T_cw``): ``rs_twist [6]``
    ``[rho, theta]`` is the camera's motion from the first row's exposure to the last's, that
    is the readout (a fraction of the frame interval) times the frame-to-frame motion. A
    camera-frame point ``p`` moves by ``kappa (rho + theta x p)`` with ``kappa`` of the row
    its centre projects to at ``T_cw``, clipped to the frame (a splat is one rigid thing at
    one row's pose, exact to first order in the motion for splats a few rows tall; the row
    moves by a few pixels at most, which changes ``kappa`` by less than 1 % of the motion);
    the world point by ``R^T`` of that. The splat's rotation is left at ``T_cw``'s
    (``kappa |theta|`` is below 0.01 rad at TUM's fastest motion); :func:`project` shears its
    2D covariance for the rows it spans. Moved in the world frame, the centres enter the
    projection (and its pose tangents) as any centres do: done in the camera frame, XLA
    fused the shift into every ``[K, N]`` loop of :func:`project_pose_tangents` (a tracking
    linearisation 2.4x slower, measured).
    """
    # per component ([N] loops; XLA's CPU code for a minor axis of 3 is several times slower)
    tw = jnp.asarray(rs_twist, means.dtype)
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    m = unstack(means)
    x, y, z = (R[i, 0] * m[0] + R[i, 1] * m[1] + R[i, 2] * m[2] + t[i] for i in range(3))
    kappa = jnp.clip((cam.fy * y / jnp.where(z > NEAR_PLANE, z, 1.0) + cam.cy + 0.5) / cam.height - 0.5, -0.5, 0.5)
    d = (kappa * (tw[0] + tw[4] * z - tw[5] * y), kappa * (tw[1] + tw[5] * x - tw[3] * z),
         kappa * (tw[2] + tw[3] * y - tw[4] * x))
    return stack([m[j] + R[0, j] * d[0] + R[1, j] * d[1] + R[2, j] * d[2] for j in range(3)])


def _camera_points(means, scales, quats, opacities, T_cw):
    """Camera-frame centres, Gaussian axes and the culling both projections share, as [N]
    components (structure of arrays).

    Returns ``(in_front [N] bool, (x, y, z), (s0, s1, s2), Rq)`` with ``Rq[i][k]`` the
    entries of the (normalised) quaternion's rotation: culled Gaussians (non-finite, or not
    in front of the near plane) are replaced by a harmless point, scale and rotation, so
    that neither the values nor the gradients of the live ones are polluted by inf/NaN
    through ``jnp.where``. Components, not [N, 3] arrays: XLA's CPU code for arrays with a
    minor axis of 3 and batched 3x3 products is several times slower than these fused
    loops, and the projection runs over every slot of the map's capacity, active or not
    (experiments/results/speed.md). The one exception is the camera-frame centre, a
    matrix product: written per component, XLA fused its strided reads of ``means`` into
    every ``[K, N]`` loop of :func:`project_pose_tangents`, which made a linearisation 2.5x
    slower (experiments/results/speed.md, "A regression found and fixed").
    """
    pc = means @ T_cw[:3, :3].T + T_cw[:3, 3]
    px, py, pz = unstack(pc)
    s0, s1, s2 = unstack(scales)
    qw, qx, qy, qz = unstack(quats)
    finite = functools.reduce(jnp.logical_and, [jnp.isfinite(v) for v in (px, py, pz, s0, s1, s2, qw, qx, qy, qz,
                                                                            opacities)])
    in_front = finite & (pz > NEAR_PLANE)
    x, y, z = jnp.where(in_front, px, 0.0), jnp.where(in_front, py, 0.0), jnp.where(in_front, pz, 1.0)
    s0, s1, s2 = (jnp.where(in_front, v, 1.0) for v in (s0, s1, s2))
    qw = jnp.where(in_front, qw, 1.0)
    qx, qy, qz = (jnp.where(in_front, v, 0.0) for v in (qx, qy, qz))
    inv_n = 1.0 / jnp.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw * inv_n, qx * inv_n, qy * inv_n, qz * inv_n
    Rq = ((1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
          (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
          (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)))
    return in_front, (x, y, z), (s0, s1, s2), Rq


def project(
    means: jnp.ndarray,
    scales: jnp.ndarray,
    quats: jnp.ndarray,
    opacities: jnp.ndarray,
    cam: Camera,
    T_cw: jnp.ndarray,
    low_pass: float = LOW_PASS,
    rs_twist: jnp.ndarray | None = None,
    shifted: bool = False,
) -> Projected:
    """Project Gaussians into ``cam`` at pose ``T_cw``.

    Args:
        means: ``[N, 3]`` world-frame centres.
        scales: ``[N, 3]`` positive standard deviations (metres).
        quats: ``[N, 4]`` wxyz rotations (normalised here).
        opacities: ``[N]`` in ``[0, 1]``; used only to cull non-finite values.
        cam: the (static) camera.
        T_cw: ``[4, 4]`` world-to-camera pose.
        low_pass: the screen-space low-pass variance (pixels^2) added to every 2D
            covariance (3DGS's 0.3); a render at a reduced resolution that stands in for a
            block-averaged image uses :func:`block_low_pass`.
        rs_twist: optional ``[6]`` motion of a rolling-shutter camera over its readout
            (:func:`shutter_means`); None (or zeros): a global shutter at ``T_cw``.
        shifted: ``means`` are already :func:`shutter_means`'s (the covariance's shear only).

    Returns:
        :class:`Projected`; float fields share the inputs' dtype.
    """
    R = T_cw[:3, :3]
    if rs_twist is not None and not shifted:
        means = shutter_means(means, cam, T_cw, rs_twist)
    in_front, (x, y, z), (s0, s1, s2), ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)) = _camera_points(
        means, scales, quats, opacities, T_cw)
    inv_z = 1.0 / z

    tan_x, tan_y = cam.tan_half_fov
    tx = jnp.clip(x * inv_z, -1.3 * tan_x, 1.3 * tan_x) * z
    ty = jnp.clip(y * inv_z, -1.3 * tan_y, 1.3 * tan_y) * z
    # Sigma2d = B B^T with B = J R Rq diag(s); J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]]
    j00, j02 = cam.fx * inv_z, -cam.fx * tx * inv_z * inv_z
    j11, j12 = cam.fy * inv_z, -cam.fy * ty * inv_z * inv_z
    a00, a01, a02 = j00 * R[0, 0] + j02 * R[2, 0], j00 * R[0, 1] + j02 * R[2, 1], j00 * R[0, 2] + j02 * R[2, 2]
    a10, a11, a12 = j11 * R[1, 0] + j12 * R[2, 0], j11 * R[1, 1] + j12 * R[2, 1], j11 * R[1, 2] + j12 * R[2, 2]
    b00 = (a00 * r00 + a01 * r10 + a02 * r20) * s0
    b01 = (a00 * r01 + a01 * r11 + a02 * r21) * s1
    b02 = (a00 * r02 + a01 * r12 + a02 * r22) * s2
    b10 = (a10 * r00 + a11 * r10 + a12 * r20) * s0
    b11 = (a10 * r01 + a11 * r11 + a12 * r21) * s1
    b12 = (a10 * r02 + a11 * r12 + a12 * r22) * s2
    if rs_twist is not None:
        # a splat spans rows, each at its own pose: to first order the image motion m of its
        # centre over the readout shears it, a point d_v rows below the centre moving by
        # (d_v / H) m more; Sigma2d -> A Sigma2d A^T with A = I + m [0, 1] / H
        # (m = J v with the clamped J of the covariance: near the camera plane and far outside
        # the view the unclamped one would shear a splat across the whole image; a shear
        # beyond 1/4 of the rows is no first-order effect, and is clipped)
        tw = jnp.asarray(rs_twist, x.dtype)
        vx = tw[0] + tw[4] * z - tw[5] * y
        vy = tw[1] + tw[5] * x - tw[3] * z
        vz = tw[2] + tw[3] * y - tw[4] * x
        su = jnp.clip((j00 * vx + j02 * vz) / cam.height, -0.25, 0.25)
        sv = jnp.clip((j11 * vy + j12 * vz) / cam.height, -0.25, 0.25)
        b00, b01, b02 = b00 + su * b10, b01 + su * b11, b02 + su * b12
        b10, b11, b12 = (1.0 + sv) * b10, (1.0 + sv) * b11, (1.0 + sv) * b12
    a = b00 * b00 + b01 * b01 + b02 * b02 + low_pass
    b = b00 * b10 + b01 * b11 + b02 * b12
    c = b10 * b10 + b11 * b11 + b12 * b12 + low_pass
    det = a * c - b * b
    ok = in_front & (det > 0)
    safe_det = jnp.where(ok, det, 1.0)
    conics = stack([c / safe_det, -b / safe_det, a / safe_det])

    u = cam.fx * x * inv_z + cam.cx
    v = cam.fy * y * inv_z + cam.cy
    means2d = stack([u, v])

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
    rects = stack([jnp.where(ok, q, 0).astype(jnp.int32) for q in (x0, y0, x1, y1)])
    radii = jnp.where(ok, radius, 0).astype(jnp.int32)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii, rects=rects)


def project_pose_tangents(
    means: jnp.ndarray,
    scales: jnp.ndarray,
    quats: jnp.ndarray,
    opacities: jnp.ndarray,
    cam: Camera,
    T_cw: jnp.ndarray,
    tangents: jnp.ndarray,
    low_pass: float = LOW_PASS,
    rs_twist: jnp.ndarray | None = None,
) -> tuple[Projected, tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]]:
    """:func:`project` and its derivatives w.r.t. a left pose perturbation, written out.

    ``T = Exp(tau) T_cw`` with ``tau = [rho, theta]``; at ``tau = 0`` a camera-frame point
    moves by ``rho + theta x p_c`` and the rotation by ``[theta]x R``. The chain rule
    through the means, the perspective Jacobian (with its field-of-view clamp) and the EWA
    covariance is written as ``[K, N]``-wise arithmetic: the same numbers as ``jax.jvp`` of
    ``project`` w.r.t. such a tau (tests/test_tracking.py holds them to it), at a fraction
    of its cost, because autodiff through ``project`` materialises every intermediate once
    per tangent while XLA fuses these loops (tracking's K = 6 Jacobian pays for it on
    every linearisation).

    With ``rs_twist`` (a rolling shutter, held fixed) the primal is ``project``'s with it and
    the tangents are those of the shifted camera-frame points, without the shift's and the
    shear's own (second-order: ``kappa |theta_twist|`` against 1) variation: a Jacobian for
    Gauss-Newton, whose fixed point is set by the exact primal.

    Args: as :func:`project`, plus ``tangents [K, 6]`` directions ``[rho, theta]``.
    Returns: ``(project(...), (d_means2d [K, N, 2], d_conics [K, N, 3], d_depths [K, N]))``.
    """
    if rs_twist is not None:
        means = shutter_means(means, cam, T_cw, rs_twist)
    proj = project(means, scales, quats, opacities, cam, T_cw, low_pass, rs_twist, shifted=True)
    dtype = means.dtype
    tangents = jnp.asarray(tangents, dtype)
    rho, theta = tangents[:, :3], tangents[:, 3:]
    R = T_cw[:3, :3]
    # The primal intermediates, recomputed exactly as project() does (XLA shares them).
    in_front, (x, y, z), sc, Rq = _camera_points(means, scales, quats, opacities, T_cw)
    inv_z = 1.0 / z
    tan_x, tan_y = cam.tan_half_fov
    qx, qy = x * inv_z, y * inv_z
    tx = jnp.clip(qx, -1.3 * tan_x, 1.3 * tan_x) * z
    ty = jnp.clip(qy, -1.3 * tan_y, 1.3 * tan_y) * z

    # Everything below is [K, N] (or [N], [K, 1]) arrays of scalar components: XLA's CPU
    # backend fuses such elementwise chains into one loop, where [K, N, 3] arrays with a
    # minor axis of 3 and small reductions ran no faster than autodiff (measured).
    Mc = [[Rq[i][k] * sc[k] for k in range(3)] for i in range(3)]  # M = Rq diag(s)
    col = lambda v, i: v[:, i:i + 1]  # noqa: E731  [K, 1]
    r_x, r_y, r_z, t_x, t_y, t_z = (col(rho, 0), col(rho, 1), col(rho, 2), col(theta, 0), col(theta, 1), col(theta, 2))
    live = in_front[None, :]
    # camera-frame point: rho + theta x p_c (culled Gaussians sit at a constant)
    dx = jnp.where(live, r_x + t_y * z - t_z * y, 0.0)
    dy = jnp.where(live, r_y + t_z * x - t_x * z, 0.0)
    dz = jnp.where(live, r_z + t_x * y - t_y * x, 0.0)
    d_inv_z = -dz * inv_z * inv_z
    dqx, dqy = dx * inv_z + x * d_inv_z, dy * inv_z + y * d_inv_z
    # the clamp passes the derivative strictly inside its bounds (lax.clamp's rule)
    in_x = (qx > -1.3 * tan_x) & (qx < 1.3 * tan_x)
    in_y = (qy > -1.3 * tan_y) & (qy < 1.3 * tan_y)
    dtx = jnp.where(in_x, dqx, 0.0) * z + (tx * inv_z) * dz
    dty = jnp.where(in_y, dqy, 0.0) * z + (ty * inv_z) * dz

    # rows of dR = [theta]x R, component j: [K, 1]
    dR0 = [-t_z * R[1, j] + t_y * R[2, j] for j in range(3)]
    dR1 = [t_z * R[0, j] - t_x * R[2, j] for j in range(3)]
    dR2 = [-t_y * R[0, j] + t_x * R[1, j] for j in range(3)]

    # A = J R: rows a0 = c0 R0 - c2 R2, a1 = e0 R1 - e2 R2, and their tangents
    c0, c2 = cam.fx * inv_z, cam.fx * tx * inv_z * inv_z
    e0, e2 = cam.fy * inv_z, cam.fy * ty * inv_z * inv_z
    dc0 = cam.fx * d_inv_z
    dc2 = cam.fx * (dtx * inv_z * inv_z + 2.0 * tx * inv_z * d_inv_z)
    de0 = cam.fy * d_inv_z
    de2 = cam.fy * (dty * inv_z * inv_z + 2.0 * ty * inv_z * d_inv_z)
    a0 = [c0 * R[0, j] - c2 * R[2, j] for j in range(3)]
    a1 = [e0 * R[1, j] - e2 * R[2, j] for j in range(3)]
    da0 = [dc0 * R[0, j] + c0 * dR0[j] - dc2 * R[2, j] - c2 * dR2[j] for j in range(3)]
    da1 = [de0 * R[1, j] + e0 * dR1[j] - de2 * R[2, j] - e2 * dR2[j] for j in range(3)]
    # B = A M (rows b0, b1), Sigma2d = B B^T + 0.3 I = [[a, b], [b, c]]
    b0 = [sum(a0[i] * Mc[i][k] for i in range(3)) for k in range(3)]
    b1 = [sum(a1[i] * Mc[i][k] for i in range(3)) for k in range(3)]
    db0 = [sum(da0[i] * Mc[i][k] for i in range(3)) for k in range(3)]
    db1 = [sum(da1[i] * Mc[i][k] for i in range(3)) for k in range(3)]
    a = sum(b0[k] * b0[k] for k in range(3)) + low_pass
    b = sum(b0[k] * b1[k] for k in range(3))
    c = sum(b1[k] * b1[k] for k in range(3)) + low_pass
    da = 2.0 * sum(b0[k] * db0[k] for k in range(3))
    db = sum(db0[k] * b1[k] + b0[k] * db1[k] for k in range(3))
    dc = 2.0 * sum(b1[k] * db1[k] for k in range(3))
    det = a * c - b * b
    ok = in_front & (det > 0)
    sd = jnp.where(ok, det, 1.0)
    dsd = jnp.where(ok[None, :], da * c + a * dc - 2.0 * b * db, 0.0)
    inv_sd2 = 1.0 / (sd * sd)
    d_conics = stack([dc / sd - c * dsd * inv_sd2, -db / sd + b * dsd * inv_sd2, da / sd - a * dsd * inv_sd2])
    d_means2d = stack([cam.fx * dqx, cam.fy * dqy])
    return proj, (d_means2d, d_conics, dz)
