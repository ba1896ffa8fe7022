"""Save and load a whole :class:`~udgs_jax.slam.session.Session`, atomically.

One ``.npz`` file (``np.savez``, no pickle): the leaves of the flattened
:class:`SlamState` pytree (map, keyframe buffer, both optax states with their Adam moments
and step counts, pose, velocity, exposure, the PRNG key) as ``state/NNNN``, the host's
arrays (trajectory, keyframe visibility sets and centres) as ``host/...``, and a JSON
document ``meta`` with the format name and version, the camera, the config, the leaves'
tree paths and the host's scalars and lists. Floats in JSON are written as their
shortest round-trip repr and arrays bytewise, so a loaded session is the saved one bit
for bit, and a run resumed from it continues exactly as the uninterrupted run.

Why not Orbax: it is not installed here, and it brings tensorstore and an async, sharded,
multi-host design for arrays of which this state needs none (one host, tens of MB, and a
host part that is not a pytree of arrays); ``np.savez`` plus JSON is a dependency-free,
inspectable format whose bytes are exactly the arrays'.

The file is written to a temporary name and renamed (:mod:`udgs_jax.atomic`): a run
killed while saving, or a full disk, leaves the previous checkpoint intact.
"""
from __future__ import annotations

import json
import os
import time
import zipfile
from pathlib import Path
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax.atomic import atomic_path
from udgs_jax.geometry import Camera
from udgs_jax.slam.config import config_from_dict
from udgs_jax.slam.host import HostState
from udgs_jax.slam.inputs import SlamError
from udgs_jax.slam.session import Session
from udgs_jax.slam.state import init_state

FORMAT = "udgs-slam-checkpoint"
VERSION = 3  # 2: keyframes store their motion (the rolling-shutter model); 3: the map's n_fused
CHECKPOINT_NAME = "checkpoint.npz"

# HostState fields stored as JSON (the rest are arrays, below)
_HOST_JSON = ("timestamps", "tracking", "frame_info", "kf_frames", "kf_median_depth", "window", "last_kf_frame",
              "lost_run", "diverged", "n_grow", "densified", "n_track_iters", "time_track_s", "time_map_s",
              "time_host_s", "time_depth_s", "time_wall_s")

PathLike = Union[str, os.PathLike]


class CheckpointError(SlamError):
    """A checkpoint that cannot be read (the message names the file and the problem)."""


def save_checkpoint(path: PathLike, ss: Session) -> Path:
    """Write ``ss`` to ``path`` (a file; ``<path>/checkpoint.npz`` if ``path`` is a folder)
    atomically. Returns the file written.

    Raises:
        OSError: the write failed (e.g. disk full); the file at ``path`` is unchanged.
    """
    path = _file(path)
    leaves_with_paths = jax.tree_util.tree_flatten_with_path(ss.state)[0]
    arrays = {f"state/{i:04d}": np.asarray(leaf) for i, (_, leaf) in enumerate(leaves_with_paths)}
    h = ss.host
    arrays["host/tracked_c2w"] = np.asarray(h.tracked_c2w, np.float64).reshape(-1, 4, 4)
    arrays["host/kf_centre"] = np.asarray(h.kf_centre, np.float64).reshape(-1, 3)
    arrays["host/kf_visible"] = (np.concatenate(h.kf_visible).astype(np.int64) if h.kf_visible
                                 else np.zeros(0, np.int64))
    arrays["host/kf_visible_offsets"] = np.cumsum([0] + [len(v) for v in h.kf_visible]).astype(np.int64)
    if h.oracle_M is not None:
        arrays["host/oracle_M"] = np.asarray(h.oracle_M, np.float64)
    meta = {
        "format": FORMAT, "version": VERSION, "frames": h.n_frames, "saved_unix": time.time(),
        "jax": jax.__version__,
        "camera": {k: getattr(ss.camera, k) for k in ("fx", "fy", "cx", "cy", "width", "height")},
        "config": ss.config.to_dict(),
        "state_paths": [jax.tree_util.keystr(p) for p, _ in leaves_with_paths],
        "host": {k: _jsonable(getattr(h, k)) for k in _HOST_JSON},
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), np.uint8)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
    return path


def load_checkpoint(path: PathLike) -> Session:
    """The session saved at ``path`` (a file, or a folder holding ``checkpoint.npz``).

    Raises:
        CheckpointError: missing, truncated or corrupt file, not a checkpoint, another
            format version, or a state that does not fit this code's (naming the file).
    """
    path = _file(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as e:
        raise CheckpointError(f"{path}: cannot read the checkpoint (truncated or corrupt file?): {e}") from None
    if "meta" not in data:
        raise CheckpointError(f"{path}: not a SLAM checkpoint (no 'meta' entry)")
    try:
        meta = json.loads(data["meta"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: unreadable checkpoint metadata: {e}") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a SLAM checkpoint (format {meta.get('format')!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {meta.get('version')!r}, this code reads version {VERSION} "
            f"({'older' if isinstance(meta.get('version'), int) and meta['version'] < VERSION else 'other'} format: "
            "start the run again, or resume it with the code that wrote the checkpoint)"
        )
    try:
        cfg = config_from_dict(meta["config"])
        cam = Camera(**meta["camera"])
    except (ValueError, TypeError, KeyError) as e:
        raise CheckpointError(f"{path}: config or camera does not fit this code: {e}") from None
    template = init_state(cam, cfg)
    tpaths, treedef = jax.tree_util.tree_flatten_with_path(template)
    names = [jax.tree_util.keystr(p) for p, _ in tpaths]
    if names != meta["state_paths"]:
        diff = sorted(set(names) ^ set(meta["state_paths"]))[:4]
        raise CheckpointError(f"{path}: the saved state's structure differs from this code's (e.g. {diff})")
    leaves = []
    for i, (name, (_, t)) in enumerate(zip(names, tpaths)):
        a = data.get(f"state/{i:04d}")
        if a is None or a.dtype != np.asarray(t).dtype or a.ndim != np.ndim(t):
            raise CheckpointError(f"{path}: state leaf {name} missing or of the wrong type "
                                  f"({None if a is None else (a.dtype, a.shape)}, expected {np.asarray(t).dtype})")
        leaves.append(jnp.asarray(a))
    state = jax.tree_util.tree_unflatten(treedef, leaves)
    hj = meta["host"]
    off = data["host/kf_visible_offsets"]
    vis = data["host/kf_visible"]
    host = HostState(
        timestamps=tuple(float(t) for t in hj["timestamps"]),
        tracked_c2w=tuple(np.array(T) for T in data["host/tracked_c2w"]),
        tracking=tuple(hj["tracking"]),
        frame_info=tuple(hj["frame_info"]),
        kf_frames=tuple(int(k) for k in hj["kf_frames"]),
        kf_visible=tuple(vis[off[k]:off[k + 1]].copy() for k in range(len(off) - 1)),
        kf_centre=tuple(np.array(c) for c in data["host/kf_centre"]),
        kf_median_depth=tuple(float(d) for d in hj["kf_median_depth"]),
        window=tuple(int(k) for k in hj["window"]),
        last_kf_frame=int(hj["last_kf_frame"]), lost_run=int(hj["lost_run"]),
        diverged=tuple(int(k) for k in hj["diverged"]), n_grow=int(hj["n_grow"]), densified=int(hj["densified"]),
        n_track_iters=int(hj["n_track_iters"]),
        **{k: float(hj[k]) for k in ("time_track_s", "time_map_s", "time_host_s", "time_depth_s", "time_wall_s")},
        oracle_M=np.array(data["host/oracle_M"]) if "host/oracle_M" in data else None,
    )
    n = host.n_frames
    if not (len(host.tracked_c2w) == len(host.tracking) == len(host.frame_info) == n == meta["frames"]):
        raise CheckpointError(f"{path}: inconsistent checkpoint (per-frame lists of different lengths)")
    return Session(state, host, cam, cfg)


def checkpoint_info(path: PathLike) -> dict:
    """The metadata of a checkpoint without loading its arrays (frames, config, version)."""
    path = _file(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(z["meta"].tobytes().decode("utf-8"))
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError) as e:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {e}") from None


def _file(path: PathLike) -> Path:
    p = Path(path)
    return p / CHECKPOINT_NAME if p.is_dir() or p.suffix != ".npz" else p


def _jsonable(v):
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    return v
