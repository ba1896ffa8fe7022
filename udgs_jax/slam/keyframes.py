"""Keyframe selection and window management (paper Sec. 4.3.1, MonoGS rules).

Host-side numpy on sets of Gaussian indices (the ``visible`` output of tracking): cheap,
once per frame, and independent of the map's capacity.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def _as_set(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v)
    return np.flatnonzero(v) if v.dtype == bool else np.unique(v)


def covisibility_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two sets of observed Gaussians (bool masks or index arrays)."""
    a, b = _as_set(a), _as_set(b)
    inter = len(np.intersect1d(a, b, assume_unique=True))
    union = len(a) + len(b) - inter
    return inter / union if union else 0.0


def overlap_coefficient(a: np.ndarray, b: np.ndarray) -> float:
    """``|a n b| / min(|a|, |b|)``."""
    a, b = _as_set(a), _as_set(b)
    inter = len(np.intersect1d(a, b, assume_unique=True))
    m = min(len(a), len(b))
    return inter / m if m else 0.0


def camera_distance(T_cw_a: np.ndarray, T_cw_b: np.ndarray) -> float:
    """Distance between the camera centres of two world-to-camera poses."""
    ca = -np.asarray(T_cw_a)[:3, :3].T @ np.asarray(T_cw_a)[:3, 3]
    cb = -np.asarray(T_cw_b)[:3, :3].T @ np.asarray(T_cw_b)[:3, 3]
    return float(np.linalg.norm(ca - cb))


def is_keyframe(
    visible_cur: np.ndarray, visible_kf: np.ndarray, dist: float, median_depth: float, frames_since: int,
    *, iou_thresh: float = 0.9, min_dist: float = 0.05, max_dist: float = 0.08, max_interval: int = 0,
) -> tuple[bool, dict]:
    """The keyframe rule: ``(IoU < iou_thresh and dist > min_dist * median_depth) or
    dist > max_dist * median_depth`` (or ``frames_since >= max_interval`` when > 0)."""
    iou = covisibility_iou(visible_cur, visible_kf)
    rel = dist / max(median_depth, 1e-6)
    kf = (iou < iou_thresh and rel > min_dist) or rel > max_dist or (max_interval > 0 and frames_since >= max_interval)
    return bool(kf), {"iou": iou, "rel_dist": rel}


def update_window(
    window: Sequence[int], new_kf: int, visible: dict, centres: dict, size: int, overlap_drop: float = 0.3,
) -> tuple[list[int], list[int]]:
    """Insert ``new_kf`` at the front of ``window`` and keep at most ``size`` keyframes.

    MonoGS's rule: keyframes (other than the new one) whose overlap coefficient with the new
    one is <= ``overlap_drop`` are dropped (the least overlapping first) while the window is
    too large; otherwise the one with the largest DSO distance score
    ``sqrt(d(i, new)) * sum_j 1 / d(i, j)`` (far from the new keyframe, close to the others)
    is dropped. Returns ``(window, removed)``.
    """
    win = [new_kf] + [k for k in window if k != new_kf]
    removed: list[int] = []
    while len(win) > size:
        others = win[1:]
        ov = {k: overlap_coefficient(visible[k], visible[new_kf]) for k in others}
        low = [k for k in others if ov[k] <= overlap_drop]
        if low:
            drop = min(low, key=lambda k: ov[k])
        else:
            def score(i):
                d_new = np.linalg.norm(centres[i] - centres[new_kf])
                s = sum(1.0 / (np.linalg.norm(centres[i] - centres[j]) + 1e-6) for j in others if j != i)
                return np.sqrt(d_new) * s

            drop = max(others, key=score)
        win.remove(drop)
        removed.append(drop)
    return win, removed
