"""The host's part of a SLAM session: plain data (ints, floats, strings, tuples, numpy
arrays), never device arrays, so that it serialises as JSON plus a few arrays
(:mod:`udgs_jax.slam.checkpoint`) and two sessions never share anything mutable."""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

# Tracking state of a frame (``HostState.tracking``).
OK, LOST, RELOCALISED = "ok", "lost", "relocalised"
TRACKING_STATES = (OK, LOST, RELOCALISED)


@dataclasses.dataclass(frozen=True, eq=False)
class HostState:
    """What the host keeps between frames (N frames processed, K keyframes).

    Per frame: timestamps: float [N]; tracked_c2w: float64 [4, 4] each, the pose as tracked
    (NaN for a frame whose tracking is lost: no pose is made up); tracking: ``'ok' | 'lost' |
    'relocalised'`` each (the first frame is 'ok'); frame_info: the per-frame dicts
    ``on_frame`` gets (JSON scalars; read them, do not edit them).
    Per keyframe (slot k = position in ``kf_frames``): kf_frames: frame index; kf_visible:
    int64 [M_k] the Gaussian slots it saw or seeded (covisibility rule, window); kf_centre:
    float64 [3] camera centre at insertion; kf_median_depth: median valid depth (m).
    window: keyframe slots of the local window, newest first. last_kf_frame: frame of the
    newest keyframe; lost_run: frames lost in a row; diverged: frames whose tracking
    failed its check before any relocalisation. Counters: n_grow (capacity doublings of
    map or keyframe buffer), densified, n_track_iters. Timers (seconds, summed over the
    frames; wall also covers the caller's depth and callbacks in ``run``). oracle_M: the
    ground-truth-to-map transform of the ``oracle_poses`` study tool, once known.
    """

    timestamps: tuple = ()
    tracked_c2w: tuple = ()
    tracking: tuple = ()
    frame_info: tuple = ()
    kf_frames: tuple = ()
    kf_visible: tuple = ()
    kf_centre: tuple = ()
    kf_median_depth: tuple = ()
    window: tuple = ()
    last_kf_frame: int = 0
    lost_run: int = 0
    diverged: tuple = ()
    n_grow: int = 0
    densified: int = 0
    n_track_iters: int = 0
    time_track_s: float = 0.0
    time_map_s: float = 0.0
    time_host_s: float = 0.0
    time_depth_s: float = 0.0
    time_wall_s: float = 0.0
    oracle_M: Optional[np.ndarray] = None

    @property
    def n_frames(self) -> int:
        return len(self.timestamps)

    @property
    def n_keyframes(self) -> int:
        return len(self.kf_frames)

    def replace(self, **kw) -> "HostState":
        return dataclasses.replace(self, **kw)

    def add_times(self, **dt: float) -> "HostState":
        """The timers plus ``dt`` (keys ``track``, ``map``, ``host``, ``depth``, ``wall``)."""
        return self.replace(**{f"time_{k}_s": getattr(self, f"time_{k}_s") + float(v) for k, v in dt.items()})
