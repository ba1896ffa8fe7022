"""Trajectory evaluation: association, Umeyama SE(3)/Sim(3) alignment, ATE and RPE.

Matches ``evo`` (``evo_ape tum gt est -a`` / ``-as``, ``evo_rpe``): association by nearest
timestamp within ``max_diff`` (default 0.01 s, evo's), starting from the shorter
trajectory; alignment of camera centres by Umeyama (1991); ATE = RMSE of the translation
error after alignment. float64 numpy on the host throughout.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from udgs_jax.data.trajectory import Trajectory
from udgs_jax.data.tum import DataError, associate_nearest


def associate_trajectories(est: Trajectory, gt: Trajectory, max_diff: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i_est, i_gt)`` (int64 [M] each) of timestamps within ``max_diff``.

    Like evo, every pose of the shorter trajectory looks for its nearest partner in the
    longer one.

    Raises:
        DataError: no pair within ``max_diff``.
    """
    if len(est) <= len(gt):
        j = associate_nearest(est.timestamps, gt.timestamps, max_diff)
        i = np.nonzero(j >= 0)[0]
        pairs = (i, j[i])
    else:
        k = associate_nearest(gt.timestamps, est.timestamps, max_diff)
        g = np.nonzero(k >= 0)[0]
        pairs = (k[g], g)
    if pairs[0].size == 0:
        raise DataError(
            f"no estimated pose within {max_diff} s of a ground-truth timestamp "
            f"(estimate {len(est)} poses, ground truth {len(gt)})"
        )
    return pairs[0].astype(np.int64), pairs[1].astype(np.int64)


@dataclasses.dataclass(frozen=True)
class Alignment:
    """``y ~= scale * R @ x + t``. R float64 [3, 3], t float64 [3]."""

    R: np.ndarray
    t: np.ndarray
    scale: float

    def apply_points(self, x: np.ndarray) -> np.ndarray:
        return self.scale * x @ self.R.T + self.t

    def apply_poses(self, T: np.ndarray) -> np.ndarray:
        """Camera-to-world poses [N, 4, 4] moved by the alignment (rotation unscaled)."""
        out = np.array(T, np.float64, copy=True)
        out[:, :3, :3] = self.R @ T[:, :3, :3]
        out[:, :3, 3] = self.apply_points(T[:, :3, 3])
        return out


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> Alignment:
    """Least-squares similarity (or rigid) transform taking points ``x`` onto ``y``.

    Args:
        x, y: float64 [N, 3] corresponding points (N >= 3, not collinear for rotation).
        with_scale: estimate the scale (Sim(3)); otherwise scale is 1 (SE(3)).
    Raises:
        ValueError: mismatched shapes or a degenerate (rank < 2) point set.
    """
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"umeyama needs two [N, 3] arrays, got {x.shape} and {y.shape}")
    n = x.shape[0]
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    var_x = np.sum(xc * xc) / n
    cov = yc.T @ xc / n
    U, d, Vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(np.float64).eps) < 2:
        raise ValueError(f"umeyama: degenerate point set (covariance singular values {d})")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0  # reflection -> rotation (Kabsch)
    R = U @ S @ Vt
    scale = float(np.trace(np.diag(d) @ S) / var_x) if with_scale else 1.0
    t = my - scale * R @ mx
    return Alignment(R, t, scale)


@dataclasses.dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error of camera centres after alignment (metres).

    ``errors`` float64 [M] per associated pose; ``timestamps`` of the estimate.
    """

    rmse: float
    mean: float
    median: float
    max: float
    num_pairs: int
    alignment: Alignment
    errors: np.ndarray
    timestamps: np.ndarray

    @property
    def scale(self) -> float:
        return self.alignment.scale


def ate(est: Trajectory, gt: Trajectory, align: str = "se3", max_diff: float = 0.01) -> AteResult:
    """ATE over associated timestamps.

    Args:
        align: ``"se3"`` (metric; ``evo_ape -a``), ``"sim3"`` (scale corrected;
            ``evo_ape -as``) or ``"none"``.
    """
    ie, ig = associate_trajectories(est, gt, max_diff)
    pe, pg = est.positions[ie], gt.positions[ig]
    if align == "none":
        al = Alignment(np.eye(3), np.zeros(3), 1.0)
    elif align in ("se3", "sim3"):
        al = umeyama(pe, pg, with_scale=align == "sim3")
    else:
        raise ValueError(f"align must be 'se3', 'sim3' or 'none', got {align!r}")
    err = np.linalg.norm(al.apply_points(pe) - pg, axis=1)
    return AteResult(
        rmse=float(np.sqrt(np.mean(err**2))),
        mean=float(err.mean()),
        median=float(np.median(err)),
        max=float(err.max()),
        num_pairs=int(err.size),
        alignment=al,
        errors=err,
        timestamps=est.timestamps[ie],
    )


@dataclasses.dataclass(frozen=True)
class RpeResult:
    """Relative pose error over pose pairs ``delta`` apart (in associated poses).

    trans_rmse in metres, rot_rmse in degrees.
    """

    trans_rmse: float
    rot_rmse: float
    trans_mean: float
    num_pairs: int
    delta: int


def rpe(
    est: Trajectory, gt: Trajectory, delta: int = 1, scale: float = 1.0, max_diff: float = 0.01, all_pairs: bool = False
) -> RpeResult:
    """RPE like ``evo_rpe tum gt est --delta D --delta_unit f [--all_pairs]``.

    ``E_i = (G_i^-1 G_j)^-1 (P_i^-1 P_j)`` over associated poses ``j = i + delta``: like
    evo, consecutive pairs ``(0, d), (d, 2d), ...`` unless ``all_pairs``. ``scale``
    multiplies estimated translations first (pass ``ate(..., 'sim3').scale`` for
    monocular estimates).
    """
    ie, ig = associate_trajectories(est, gt, max_diff)
    if ie.size <= delta:
        raise DataError(f"RPE needs more than delta={delta} associated poses, got {ie.size}")
    P = np.array(est.poses_c2w[ie], copy=True)
    P[:, :3, 3] *= scale
    G = gt.poses_c2w[ig]
    n = ie.size
    i = np.arange(n - delta) if all_pairs else np.arange(0, n, delta)[:-1]
    j = i + delta
    j = j[j < n]
    i = i[: j.size]
    rel_p = np.linalg.inv(P[i]) @ P[j]
    rel_g = np.linalg.inv(G[i]) @ G[j]
    E = np.linalg.inv(rel_g) @ rel_p
    te = np.linalg.norm(E[:, :3, 3], axis=1)
    # atan2 of sin and cos: arccos alone loses precision near zero angle.
    Re = E[:, :3, :3]
    cos = (np.trace(Re, axis1=1, axis2=2) - 1.0) / 2.0
    w = np.stack([Re[:, 2, 1] - Re[:, 1, 2], Re[:, 0, 2] - Re[:, 2, 0], Re[:, 1, 0] - Re[:, 0, 1]], -1)
    re = np.degrees(np.arctan2(0.5 * np.linalg.norm(w, axis=1), cos))
    return RpeResult(
        trans_rmse=float(np.sqrt(np.mean(te**2))),
        rot_rmse=float(np.sqrt(np.mean(re**2))),
        trans_mean=float(te.mean()),
        num_pairs=int(te.size),
        delta=delta,
    )


def evaluate_trajectory(est: Trajectory, gt: Trajectory, max_diff: float = 0.01, rpe_delta: int = 1) -> dict:
    """Both ATE flavours and RPE as a JSON-ready dict (metres / degrees)."""
    a_se3 = ate(est, gt, "se3", max_diff)
    a_sim3 = ate(est, gt, "sim3", max_diff)
    out = {
        "ate_se3_rmse": a_se3.rmse,
        "ate_sim3_rmse": a_sim3.rmse,
        "sim3_scale": a_sim3.scale,
        "num_pairs": a_se3.num_pairs,
        "num_estimated": len(est),
    }
    try:
        r = rpe(est, gt, rpe_delta, scale=a_sim3.scale, max_diff=max_diff)
        out.update(rpe_trans_rmse=r.trans_rmse, rpe_rot_rmse_deg=r.rot_rmse, rpe_delta=rpe_delta)
    except DataError:
        pass
    return out
