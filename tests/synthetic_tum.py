"""A synthetic sequence written in TUM's layout (``rgb/``, ``depth/``, ``rgb.txt``,
``depth.txt``, ``groundtruth.txt``) for the stream, checkpoint, fault and relocalisation
tests: the box room of tests/test_slam.py rendered with the freiburg3 calibration at
80x60 and written at 640x480 (each pixel an 8x8 block), so that ``TumSequence(...,
scale=0.125)`` and ``experiments.tum --scale 0.125`` read back exactly the rendered images
(depth quantised to TUM's 1/5000 m), through the same reader as real data.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import jax.numpy as jnp
import numpy as np

from test_slam import FAST, _scene, _trajectory
from udgs_jax.data.tum import ROLLING_SHUTTER_FILE, TumSequence, calibration
from udgs_jax.data.trajectory import rotmat_to_quat_xyzw_np
from udgs_jax.slam import SlamConfig
from udgs_jax.splatting import render

UP = 8  # 80x60 -> 640x480
SCALE = 1.0 / UP
CAM = calibration("freiburg3")[0].resized(640 // UP, 480 // UP)
T0 = 1000.0  # first timestamp (s); frames at 30 Hz

# The configuration of these tests: few iterations (what they test is bookkeeping and
# bit-for-bit equality, not accuracy, which tests/test_slam.py covers), a keyframe every
# other frame (window, random past views and the closing refinement all draw on the PRNG
# key), densification on, and capacities small enough that the map and the keyframe
# buffer both grow during a run. One config and one camera for all these tests: the
# jitted steps compile once.
CFG = SlamConfig(**{**FAST, "init_iters": 30, "map_iters_kf": 5, "track_iters": 15, "final_refine_iters": 10,
                    "kf_max_interval": 2, "densify_grad": 1e-4, "capacity": 1024, "kf_capacity": 2})


def other_scene() -> dict:
    """A different room for cuts: the box room 0.8 m farther away, its colours permuted and
    darkened (neither geometry nor colours agree with the first)."""
    sc = dict(_scene(0))
    sc["means"] = sc["means"] + np.array([0.3, 0.0, 0.8], np.float32)
    sc["colors"] = 0.6 * sc["colors"][:, ::-1] ** 2
    return sc


def render_frames(n: int, start: int = 0, scene: dict | None = None):
    """``[(rgb uint8 [60, 80, 3], depth float32 [60, 80] m, T_wc float64 [4, 4])]`` along the
    test trajectory (poses ``start .. start + n - 1``) in ``scene`` (the box room if None)."""
    sc = _scene(0) if scene is None else scene
    out = []
    for T_wc in _trajectory(start + n)[start:]:
        o = render(sc["means"], sc["scales"], sc["quats"], sc["colors"], sc["opacities"], CAM,
                   jnp.asarray(np.linalg.inv(T_wc), jnp.float32))
        a = np.asarray(o.alpha)
        depth = np.where(a > 0.5, np.asarray(o.depth) / np.maximum(a, 1e-6), 0.0).astype(np.float32)
        rgb = (np.clip(np.asarray(o.color), 0, 1) * 255).round().astype(np.uint8)
        out.append((rgb, depth, T_wc))
    return out


def write_sequence(root: Path, frames, name: str = "rgbd_dataset_freiburg3_synthetic") -> Path:
    """Write ``frames`` (as :func:`render_frames` gives them) as a TUM sequence folder."""
    seq = Path(root) / name
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_l, dep_l, gt_l = ["# color images"], ["# depth maps"], ["# timestamp tx ty tz qx qy qz qw"]
    for k, (rgb, depth, T_wc) in enumerate(frames):
        t = T0 + k / 30.0
        big = np.repeat(np.repeat(rgb, UP, 0), UP, 1)
        cv2.imwrite(str(seq / f"rgb/{t:.6f}.png"), big[..., ::-1])
        d = np.repeat(np.repeat(np.round(depth * 5000.0).astype(np.uint16), UP, 0), UP, 1)
        cv2.imwrite(str(seq / f"depth/{t:.6f}.png"), d)
        rgb_l.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep_l.append(f"{t:.6f} depth/{t:.6f}.png")
        q = rotmat_to_quat_xyzw_np(T_wc[None, :3, :3])[0]
        gt_l.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T_wc[:3, 3], *q)))
    (seq / "rgb.txt").write_text("\n".join(rgb_l) + "\n")
    (seq / "depth.txt").write_text("\n".join(dep_l) + "\n")
    (seq / "groundtruth.txt").write_text("\n".join(gt_l) + "\n")
    (seq / ROLLING_SHUTTER_FILE).write_text("0\n")  # rendered: a global shutter, not the freiburg3 camera's
    return seq


def open_synthetic(seq: Path, **kw) -> TumSequence:
    s = TumSequence(seq, scale=SCALE, **kw)
    assert s.camera == CAM
    return s
