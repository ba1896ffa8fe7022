"""Camera model and the SE(3) / SO(3) Lie groups used for poses.

Conventions
-----------
* Poses are 4x4 homogeneous matrices. ``T_cw`` maps world points into the camera
  frame (``x_c = R x_w + t``); ``T_wc = inv(T_cw)`` is the camera-to-world pose that TUM
  ground truth stores.
* A tangent vector is ``tau = [rho, theta]`` (translation part first, then rotation;
  the order of jaxlie and MonoGS). Updates are applied on the left:
  ``T <- Exp(tau) @ T`` (the paper's Eq. 7 is the Jacobian of this update at tau = 0).
* Quaternions are ``wxyz`` (as in 3DGS); ``quat_to_rotmat`` normalises its input.

Every function is pure, jit/grad/vmap-friendly and safe at zero rotation: the small-angle
branches use Taylor series with a ``where`` on a guarded argument so that gradients at
``theta = 0`` are finite (no NaN from ``sqrt(0)`` or ``0/0``).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

# ---------------------------------------------------------------------------------------
# Camera


@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of an undistorted image (OpenCV convention).

    Pixel column ``i``, row ``j`` is evaluated at image point ``(i, j)``. The camera is
    hashable and static under ``jax.jit`` (pass it as a static argument or close over it).

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels.
        width, height: image size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("width", "height"):
            object.__setattr__(self, name, int(getattr(self, name)))
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"Camera size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"Camera focal lengths must be positive, got {self.fx}, {self.fy}")

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix, float64 numpy."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def resized(self, width: int, height: int) -> "Camera":
        """Intrinsics of the image resized to ``width x height`` by ``cv2.resize`` or by
        block averaging.

        Both align pixel *centres*: with pixel ``i`` at point ``i``, a point ``u`` maps to
        ``(u + 0.5) s - 0.5`` with ``s = new / old`` per axis.
        """
        sx, sy = width / self.width, height / self.height
        return Camera(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height)

    def scaled(self, factor: float) -> "Camera":
        """:meth:`resized` by ``factor`` (e.g. 0.5 for 640x480 -> 320x240)."""
        return self.resized(int(round(self.width * factor)), int(round(self.height * factor)))

    @property
    def tan_half_fov(self) -> tuple[float, float]:
        return (0.5 * self.width / self.fx, 0.5 * self.height / self.fy)


# ---------------------------------------------------------------------------------------
# SO(3)


def skew(v: jnp.ndarray) -> jnp.ndarray:
    """``[3] -> [3, 3]`` cross-product matrix, ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def _safe_norm_sq(theta: jnp.ndarray, eps: float) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``(theta^2, small, theta_safe)``: theta_safe is 1 where small, for grad safety."""
    t2 = jnp.sum(theta * theta, axis=-1)
    small = t2 < eps
    t2_safe = jnp.where(small, 1.0, t2)
    return t2, small, jnp.sqrt(t2_safe)


def so3_exp(theta: jnp.ndarray) -> jnp.ndarray:
    """Rodrigues' formula, ``[..., 3] -> [..., 3, 3]``."""
    t2, small, t = _safe_norm_sq(theta, 1e-8)
    a = jnp.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - jnp.cos(t)) / (t * t))
    K = skew(theta)
    eye = jnp.eye(3, dtype=theta.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_log(R: jnp.ndarray) -> jnp.ndarray:
    """Inverse of ``so3_exp`` for rotation angles in ``[0, pi)``, ``[..., 3, 3] -> [..., 3]``.

    Goes through the quaternion, which is well conditioned everywhere except at exactly pi.
    """
    q = rotmat_to_quat(R)
    w, v = q[..., 0], q[..., 1:]
    # Choose the hemisphere with w >= 0 so that the angle is in [0, pi].
    sign = jnp.where(w < 0, -1.0, 1.0)
    w, v = w * sign, v * sign[..., None]
    n2, small, n = _safe_norm_sq(v, 1e-12)
    angle = 2.0 * jnp.arctan2(n, w)
    scale = jnp.where(small, 2.0 / jnp.maximum(w, 1e-12) * (1.0 - n2 / (3.0 * w * w)), angle / n)
    return v * scale[..., None]


def quat_to_rotmat(q: jnp.ndarray) -> jnp.ndarray:
    """``[..., 4]`` wxyz quaternion (normalised here) to ``[..., 3, 3]`` rotation."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rotmat_to_quat(R: jnp.ndarray) -> jnp.ndarray:
    """``[..., 3, 3] -> [..., 4]`` wxyz unit quaternion (Shepperd's method, branch-free)."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack([1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
            jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]], -1),
            jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        -2,
    )  # [..., 4 candidates, 4]
    diag = jnp.stack([1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------
# SE(3)


def _left_jacobian_coeffs(theta: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    t2, small, t = _safe_norm_sq(theta, 1e-8)
    b = jnp.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - jnp.cos(t)) / (t * t))
    c = jnp.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (t - jnp.sin(t)) / (t * t * t))
    return b, c


def se3_exp(tau: jnp.ndarray) -> jnp.ndarray:
    """``[..., 6]`` tangent ``[rho, theta]`` to ``[..., 4, 4]`` pose."""
    rho, theta = tau[..., :3], tau[..., 3:]
    R = so3_exp(theta)
    b, c = _left_jacobian_coeffs(theta)
    K = skew(theta)
    eye = jnp.eye(3, dtype=tau.dtype)
    V = eye + b[..., None, None] * K + c[..., None, None] * (K @ K)
    t = jnp.einsum("...ij,...j->...i", V, rho)
    return make_pose(R, t)


def se3_log(T: jnp.ndarray) -> jnp.ndarray:
    """``[..., 4, 4]`` pose to ``[..., 6]`` tangent ``[rho, theta]`` (inverse of se3_exp)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    theta = so3_log(R)
    b, c = _left_jacobian_coeffs(theta)
    K = skew(theta)
    eye = jnp.eye(3, dtype=T.dtype)
    V = eye + b[..., None, None] * K + c[..., None, None] * (K @ K)
    rho = jnp.linalg.solve(V, t[..., None])[..., 0]
    return jnp.concatenate([rho, theta], axis=-1)


def make_pose(R: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
    """``R [..., 3, 3], t [..., 3] -> [..., 4, 4]``."""
    top = jnp.concatenate([R, t[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=R.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def pose_inverse(T: jnp.ndarray) -> jnp.ndarray:
    """Closed-form inverse of a rigid transform ``[..., 4, 4]``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    Rt = jnp.swapaxes(R, -1, -2)
    return make_pose(Rt, -jnp.einsum("...ij,...j->...i", Rt, t))


def transform_points(T: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """Apply ``T [4, 4]`` to points ``x [N, 3]``."""
    return x @ T[:3, :3].T + T[:3, 3]


def retract(tau: jnp.ndarray, T: jnp.ndarray) -> jnp.ndarray:
    """The left update of the tracking problem: ``Exp(tau) @ T``."""
    return se3_exp(tau) @ T


def quat_wxyz_to_rotmat_np(q: np.ndarray) -> np.ndarray:
    """float64 numpy twin of ``quat_to_rotmat`` for host-side I/O (keeps full precision)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def pose_from_tum(tx: float, ty: float, tz: float, qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """A TUM ground-truth line (camera-to-world) as a float64 4x4 numpy matrix."""
    T = np.eye(4)
    T[:3, :3] = quat_wxyz_to_rotmat_np(np.array([qw, qx, qy, qz]))
    T[:3, 3] = [tx, ty, tz]
    return T


def interpolate_pose_np(Ta: np.ndarray, Tb: np.ndarray, t: float) -> np.ndarray:
    """float64 4x4 pose a fraction ``t`` of the way from ``Ta`` to ``Tb`` (host side):
    rotation along the geodesic, translation linearly (``t = 0``: ``Ta``; ``1``: ``Tb``)."""
    import cv2

    Ra, Rb = Ta[:3, :3], Tb[:3, :3]
    rvec = cv2.Rodrigues(np.ascontiguousarray(Ra.T @ Rb))[0]
    T = np.eye(4)
    T[:3, :3] = Ra @ cv2.Rodrigues(t * rvec)[0]
    T[:3, 3] = (1 - t) * Ta[:3, 3] + t * Tb[:3, 3]
    return T
