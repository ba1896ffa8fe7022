"""Replica in the layout of NICE-SLAM / MonoGS / SplaTAM, behind the TUM reader's ``Frame``.

A scene folder (``room0``, ...) holds ``results/frame000000.jpg``, ``results/depth000000.png``
(uint16, 6553.5 units per metre) and ``traj.txt``: one camera-to-world 4x4 matrix per line,
16 numbers row-major, OpenCV camera axes (x right, y down, z forward), one line per frame.
The rendering camera is the same for every scene: 1200x680, fx = fy = 600, cx = 599.5,
cy = 339.5 (NICE-SLAM's ``configs/Replica/replica.yaml``). Replica has no timestamps: frame
``i`` gets ``i / fps`` (30 Hz, nominal), so that TUM-style association and RPE work.

The archive (about 12 GB, the eight scenes of iMAP/NICE-SLAM) is fetched by
``python -m experiments.download --dataset replica`` into ``<data>/Replica``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterator, Optional, Union

import cv2
import numpy as np

from udgs_jax.data.trajectory import Trajectory
from udgs_jax.data.tum import DataError, Frame, data_search_path, load_depth, load_rgb
from udgs_jax.geometry import Camera

PathLike = Union[str, os.PathLike]

REPLICA_CAMERA = Camera(600.0, 600.0, 599.5, 339.5, 1200, 680)
REPLICA_DEPTH_SCALE = 6553.5  # depth PNG units per metre
REPLICA_FPS = 30.0
REPLICA_URL = "https://cvg-data.inf.ethz.ch/nice-slam/data/Replica.zip"
REPLICA_ARCHIVE_FOLDER = "Replica"  # what the archive unpacks to

#: The scenes of the NICE-SLAM archive (short name = folder name).
REPLICA_SCENES = ("room0", "room1", "room2", "office0", "office1", "office2", "office3", "office4")


def is_replica_folder(path: PathLike) -> bool:
    p = Path(path)
    return (p / "traj.txt").is_file() and (p / "results").is_dir()


def read_replica_trajectory(path: PathLike) -> np.ndarray:
    """``traj.txt`` -> float64 [N, 4, 4] camera-to-world poses.

    Raises:
        DataError: missing file, a line without exactly 16 numbers, a non-finite value, a
            last row other than ``0 0 0 1`` (a transposed, column-major matrix) or a rotation
            block that is not a rotation; the message names the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: Replica trajectory not found")
    poses = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 16:
                raise DataError(f"{path}:{lineno}: expected 16 numbers (a 4x4 camera-to-world matrix, row-major), "
                                f"found {len(parts)}: {s[:80]!r}")
            try:
                T = np.array([float(v) for v in parts], np.float64).reshape(4, 4)
            except ValueError:
                raise DataError(f"{path}:{lineno}: not a number in {s[:80]!r}") from None
            if not np.all(np.isfinite(T)):
                raise DataError(f"{path}:{lineno}: non-finite value")
            if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
                raise DataError(f"{path}:{lineno}: last row is {T[3].tolist()}, expected [0, 0, 0, 1] "
                                "(a column-major or projection matrix?)")
            R = T[:3, :3]
            if not (np.allclose(R.T @ R, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0):
                raise DataError(f"{path}:{lineno}: the 3x3 block is not a rotation")
            poses.append(T)
    if not poses:
        raise DataError(f"{path}: no poses")
    return np.stack(poses)


def write_replica_trajectory(path: PathLike, poses_c2w: np.ndarray) -> None:
    """Write float64 [N, 4, 4] poses as ``traj.txt`` (16 numbers a line, full precision)."""
    poses_c2w = np.asarray(poses_c2w, np.float64).reshape(-1, 4, 4)
    with open(path, "w", encoding="utf-8") as f:
        for T in poses_c2w:
            f.write(" ".join(repr(float(v)) for v in T.reshape(-1)) + "\n")


def _numbered(folder: Path, prefix: str, exts: tuple[str, ...]) -> dict[int, Path]:
    pat = re.compile(rf"{prefix}(\d+)$")
    out = {}
    for p in folder.iterdir():
        m = pat.match(p.stem)
        if m and p.suffix.lower() in exts:
            out[int(m.group(1))] = p
    return out


class ReplicaSequence:
    """Lazy reader of one Replica scene folder.

    Args:
        path: the scene folder (``traj.txt`` and ``results/`` inside).
        stride, max_frames: keep every ``stride``-th frame, at most ``max_frames``.
        scale: resize factor (0.5 -> 600x340).
        camera: intrinsics at the native size (default :data:`REPLICA_CAMERA`).
        depth_scale: depth PNG units per metre (default 6553.5).
        fps: nominal rate for the timestamps ``i / fps``.

    Raises:
        DataError: no ``results/frame*.jpg``, frame numbers with gaps, a depth image
            missing for a frame, a malformed ``traj.txt``, or fewer poses than frames.
    """

    def __init__(self, path: PathLike, *, stride: int = 1, max_frames: Optional[int] = None, scale: float = 1.0,
                 camera: Optional[Camera] = None, depth_scale: float = REPLICA_DEPTH_SCALE,
                 fps: float = REPLICA_FPS) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise DataError(f"{self.path}: Replica scene folder not found")
        if stride < 1:
            raise DataError(f"stride must be >= 1, got {stride}")
        if not scale > 0:
            raise DataError(f"scale must be > 0, got {scale}")
        self.name = self.path.name
        self.depth_scale = float(depth_scale)
        results = self.path / "results"
        if not results.is_dir():
            raise DataError(f"{results}: not found (a Replica scene has results/frame*.jpg, results/depth*.png)")
        rgb = _numbered(results, "frame", (".jpg", ".jpeg", ".png"))
        depth = _numbered(results, "depth", (".png",))
        if not rgb:
            raise DataError(f"{results}: no frame*.jpg images")
        idx = sorted(rgb)
        if idx != list(range(idx[0], idx[0] + len(idx))):
            missing = sorted(set(range(idx[0], idx[-1] + 1)) - set(idx))[:5]
            raise DataError(f"{results}: frame numbers have gaps (missing e.g. {missing})")
        no_depth = [i for i in idx if i not in depth]
        if no_depth:
            raise DataError(f"{results}: no depth{no_depth[0]:06d}.png for {rgb[no_depth[0]].name} "
                            f"({len(no_depth)} frames without depth)")
        poses = read_replica_trajectory(self.path / "traj.txt")
        if len(poses) < len(idx):
            raise DataError(f"{self.path / 'traj.txt'}: {len(poses)} poses for {len(idx)} frames in {results}")
        poses = poses[: len(idx)]
        all_ts = np.arange(len(idx)) / float(fps)
        self.gt_trajectory = Trajectory(all_ts, poses)

        keep = np.arange(len(idx))[::stride]
        if max_frames is not None:
            keep = keep[: int(max_frames)]
        self._keep = keep
        self._rgb = [rgb[idx[k]] for k in keep]
        self._depth = [depth[idx[k]] for k in keep]
        self._ts = all_ts[keep]
        self._poses = poses[keep]
        self.native_camera = camera or REPLICA_CAMERA
        w = int(round(self.native_camera.width * scale))
        h = int(round(self.native_camera.height * scale))
        self.camera = self.native_camera if (w, h) == (self.native_camera.width, self.native_camera.height) \
            else self.native_camera.resized(w, h)
        self._valid_mask = np.ones((self.camera.height, self.camera.width), bool)

    def __len__(self) -> int:
        return len(self._rgb)

    @property
    def timestamps(self) -> np.ndarray:
        return self._ts.copy()

    @property
    def valid_mask(self) -> np.ndarray:
        return self._valid_mask

    def gt_pose(self, i: int) -> np.ndarray:
        return self._poses[i].copy()

    def has_depth(self, i: int) -> bool:
        return True

    def rgb_path(self, i: int) -> Path:
        return self._rgb[i]

    def __getitem__(self, i: int) -> Frame:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {self.name} ({n} frames)")
        i = i % n
        hw = (self.native_camera.height, self.native_camera.width)
        rgb = load_rgb(self._rgb[i], hw)
        depth = load_depth(self._depth[i], hw, self.depth_scale)
        size = (self.camera.width, self.camera.height)
        if size != (hw[1], hw[0]):
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            # Centre-aligned nearest: no averaging across depth edges (as the TUM reader).
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST_EXACT)
        return Frame(index=i, timestamp=float(self._ts[i]), rgb=rgb, depth=depth, pose_c2w=self.gt_pose(i),
                     valid_mask=self._valid_mask, camera=self.camera, rgb_path=self._rgb[i])

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return f"ReplicaSequence({self.name!r}, frames={len(self)}, camera={self.camera})"


def replica_search_path(data_dir: Optional[PathLike] = None) -> list[Path]:
    """Folders that may hold Replica scenes: each TUM search folder, its ``Replica/``
    subfolder (the archive's), and ``<shared>/data/replica``."""
    out = []
    for d in data_search_path(data_dir):
        out += [d / REPLICA_ARCHIVE_FOLDER, d]
    from udgs_jax.data.tum import shared_dir

    out.append(shared_dir() / "data" / "replica")
    return out


def resolve_replica(name: PathLike, data_dir: Optional[PathLike] = None) -> Path:
    """The folder of Replica scene ``name`` (a short name such as ``room0``, or a path).

    Raises:
        DataError: not found; the message lists where it looked and the download command.
    """
    p = Path(name)
    if is_replica_folder(p):
        return p
    searched = replica_search_path(data_dir)
    for d in searched:
        if is_replica_folder(d / p.name):
            return d / p.name
    hint = ("download the archive (about 12 GB) with: python -m experiments.download --dataset replica [--data DIR]"
            if p.name in REPLICA_SCENES else f"unknown Replica scene; known: {', '.join(REPLICA_SCENES)}")
    raise DataError(f"Replica scene {str(name)!r} not found in: " + ", ".join(str(d) for d in searched) + f"; {hint}")


def open_replica(name: PathLike, data_dir: Optional[PathLike] = None, **kwargs) -> ReplicaSequence:
    """``ReplicaSequence(resolve_replica(name, data_dir), **kwargs)``."""
    return ReplicaSequence(resolve_replica(name, data_dir), **kwargs)
