"""TUM-format trajectory files: ``timestamp tx ty tz qx qy qz qw`` per line, camera to world.

Host-side I/O only (numpy float64): trajectories are read once and evaluated on the CPU,
and float32 would lose millimetres at TUM's absolute coordinates and timestamps.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Iterator, Union

import numpy as np

from udgs_jax.geometry import quat_wxyz_to_rotmat_np

PathLike = Union[str, os.PathLike]


class TrajectoryError(ValueError):
    """A trajectory file that is missing or cannot be parsed (names the file and line)."""


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A timed sequence of camera-to-world poses.

    Attributes:
        timestamps: float64 [N], seconds, strictly increasing is not required.
        poses_c2w: float64 [N, 4, 4] homogeneous camera-to-world matrices.
    """

    timestamps: np.ndarray
    poses_c2w: np.ndarray

    def __post_init__(self) -> None:
        ts = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        poses = np.asarray(self.poses_c2w, dtype=np.float64)
        if poses.shape != (ts.shape[0], 4, 4):
            raise TrajectoryError(
                f"Trajectory needs poses of shape [{ts.shape[0]}, 4, 4] for {ts.shape[0]} "
                f"timestamps, got {poses.shape}"
            )
        object.__setattr__(self, "timestamps", ts)
        object.__setattr__(self, "poses_c2w", poses)

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """float64 [N, 3] camera centres in the world frame."""
        return self.poses_c2w[:, :3, 3]


def rotmat_to_quat_xyzw_np(R: np.ndarray) -> np.ndarray:
    """float64 ``[..., 3, 3] -> [..., 4]`` quaternion ``(qx, qy, qz, qw)`` with ``qw >= 0``.

    Shepperd's method per matrix (numerically stable for every rotation), in numpy so that
    written files keep float64 precision.
    """
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
        q = np.array([x, y, z, w])
        q /= np.linalg.norm(q)
        out[i] = -q if q[3] < 0 else q
    return out.reshape(R.shape[:-2] + (4,))


def data_lines(path: Path, error: type[Exception], what: str) -> Iterator[tuple[int, str, list[str]]]:
    """``(line number, stripped line, fields)`` of a TUM text file, comments skipped.

    Lines starting with ``#`` are comments whatever their text; commas count as spaces.
    Raises ``error`` naming the file when it is missing.
    """
    if not path.is_file():
        raise error(f"{path}: {what} not found")
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                yield lineno, s, s.replace(",", " ").split()


def read_tum_trajectory(path: PathLike) -> Trajectory:
    """Read a TUM trajectory file (``groundtruth.txt`` or an estimate).

    Lines starting with ``#`` (whatever their text, e.g. ``#time, x, y, z, ...``) and blank
    lines are skipped; commas are accepted as separators. Quaternions are normalised.

    Raises:
        TrajectoryError: the file is missing, a line does not have 8 numbers, or a value is
            not finite; the message names the file and the line.
    """
    path = Path(path)
    rows = []
    for lineno, s, parts in data_lines(path, TrajectoryError, "trajectory file"):
        if len(parts) != 8:
            raise TrajectoryError(
                f"{path}:{lineno}: expected 8 values 'timestamp tx ty tz qx qy qz qw', "
                f"found {len(parts)}: {s[:80]!r}"
            )
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise TrajectoryError(f"{path}:{lineno}: not a number in {s[:80]!r}") from None
        if not np.all(np.isfinite(vals)):
            raise TrajectoryError(f"{path}:{lineno}: non-finite value in {s[:80]!r}")
        if np.linalg.norm(vals[4:8]) < 1e-12:
            raise TrajectoryError(f"{path}:{lineno}: zero quaternion")
        rows.append(vals)
    if not rows:
        return Trajectory(np.zeros((0,)), np.zeros((0, 4, 4)))
    a = np.asarray(rows, dtype=np.float64)
    poses = np.tile(np.eye(4), (a.shape[0], 1, 1))
    # TUM stores (qx, qy, qz, qw); the geometry helper takes wxyz.
    poses[:, :3, :3] = quat_wxyz_to_rotmat_np(a[:, [7, 4, 5, 6]])
    poses[:, :3, 3] = a[:, 1:4]
    return Trajectory(a[:, 0], poses)


def write_tum_trajectory(path: PathLike, trajectory: Trajectory, header: str | None = None) -> None:
    """Write ``trajectory`` in TUM format (timestamps with 6 decimals, values with 9).

    Rotations are re-orthonormalised through the quaternion, as every TUM tool does on
    reading anyway.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    q = rotmat_to_quat_xyzw_np(trajectory.poses_c2w[:, :3, :3]) if len(trajectory) else np.zeros((0, 4))
    t = trajectory.positions
    with open(path, "w", encoding="utf-8") as f:
        f.write(f"# {header}\n" if header else "# timestamp tx ty tz qx qy qz qw\n")
        for i in range(len(trajectory)):
            vals = " ".join(f"{v:.9f}" for v in (*t[i], *q[i]))
            f.write(f"{trajectory.timestamps[i]:.6f} {vals}\n")
