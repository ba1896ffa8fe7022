"""``open_dataset(name_or_path)``: the reader chosen by the folder's layout.

TUM RGB-D (``rgb.txt``), Replica (``traj.txt`` + ``results/``), or your own RGB data (a video
file or a folder of images; these need ``intrinsics=``). Short names are looked up in the
TUM table first (``fr1_desk``, ...), then in the Replica one (``room0``, ...). Every reader
returns :class:`~udgs_jax.data.tum.Frame` objects, is lazy, indexable and has ``name``,
``camera``, ``timestamps`` and ``gt_trajectory`` (None without ground truth).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Union

from udgs_jax.data.replica import REPLICA_SCENES, ReplicaSequence, is_replica_folder, resolve_replica
from udgs_jax.data.tum import SEQUENCES, DataError, TumSequence, resolve_sequence
from udgs_jax.data.video import is_video_file, open_rgb

PathLike = Union[str, os.PathLike]


def dataset_kind(name_or_path: PathLike, data_dir: Optional[PathLike] = None) -> str:
    """``'tum' | 'replica' | 'rgb'`` for a path by its layout, or a short name by its table.

    Raises:
        DataError: neither an existing dataset folder / video nor a known short name.
    """
    p = Path(name_or_path)
    if (p / "rgb.txt").is_file():
        return "tum"
    if is_replica_folder(p):
        return "replica"
    if p.is_dir() or is_video_file(p):
        return "rgb"
    s = str(name_or_path)
    if s in SEQUENCES or s.startswith("rgbd_dataset_"):
        return "tum"
    if p.name in REPLICA_SCENES:
        return "replica"
    # Unknown: the TUM resolver's message (where it looked, the known names), plus the rest.
    try:
        resolve_sequence(name_or_path, data_dir)
    except DataError as e:
        raise DataError(
            f"{e}; nor is it a Replica scene ({', '.join(REPLICA_SCENES)}; traj.txt + results/), a video file or "
            "an image folder"
        ) from None
    return "tum"


def open_dataset(name_or_path: PathLike, data_dir: Optional[PathLike] = None, **kwargs):
    """Open a TUM sequence, a Replica scene or an RGB video / image folder.

    ``kwargs`` go to the reader (``stride``, ``max_frames``, ``scale`` for all; see
    :class:`~udgs_jax.data.tum.TumSequence`, :class:`~udgs_jax.data.replica.ReplicaSequence`,
    :func:`~udgs_jax.data.video.open_rgb`, which also needs ``intrinsics=``).
    """
    kind = dataset_kind(name_or_path, data_dir)
    if kind == "tum":
        return TumSequence(resolve_sequence(name_or_path, data_dir), **kwargs)
    if kind == "replica":
        return ReplicaSequence(resolve_replica(name_or_path, data_dir), **kwargs)
    if "intrinsics" not in kwargs:
        raise DataError(f"{name_or_path}: a video or image folder needs intrinsics= (a calibration, or a guess)")
    intr = kwargs.pop("intrinsics")
    return open_rgb(name_or_path, intr, **kwargs)
