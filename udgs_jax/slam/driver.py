"""``run(frames, config)``: the loop over :func:`~udgs_jax.slam.session.step`, with the
callbacks (``on_frame``, ``on_view``, ``on_session``) and the progress bar.

The per-frame work (tracking, the keyframe rule, map edits, mapping) is in
:mod:`udgs_jax.slam.session`; ``run`` only feeds it frames and depth, and can start from a
saved session (``session=``, see :mod:`udgs_jax.slam.checkpoint`) to resume a run.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable, Iterable, Optional

import jax.numpy as jnp
import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.data.tum import Frame
from udgs_jax.geometry import Camera
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.host import HostState
from udgs_jax.slam.inputs import SlamError, prepare_frame
from udgs_jax.slam.new_keyframe import add_keyframe
from udgs_jax.slam.session import Session, SlamResult, finish, inv_pose, start, step_frame
from udgs_jax.slam.state import FrameData, SlamState
from udgs_jax.slam.tracking import render_view

__all__ = ["FrameView", "SlamError", "SlamResult", "prepare_frame", "run"]


@dataclasses.dataclass(frozen=True, eq=False)
class FrameView:
    """A read-only look at the run just after frame ``index``, for live viewers
    (``run(on_view=...)``); nothing in it is copied unless asked for.

    index: frame number in the run; frame: the input :class:`Frame`; data: the
    :class:`FrameData` it was tracked (and, at a keyframe, mapped) with (rgb float [H, W, 3],
    depth float32 [H, W] m, depth_valid, rgb_valid); pose_c2w: float64 [4, 4] its pose (for
    a frame whose tracking is lost, ``info['tracking'] == 'lost'``: the last pose tracking
    holds, not the frame's); info: the dict ``on_frame`` gets; state: the
    :class:`SlamState` after the frame (map, keyframes); camera.
    """

    index: int
    frame: Frame
    data: FrameData
    pose_c2w: np.ndarray
    info: dict
    state: SlamState
    camera: Camera

    def render(self):
        """The current map rendered at the frame's pose (a RenderOutput; one extra render)."""
        return render_view(self.state.gmap, jnp.asarray(inv_pose(self.pose_c2w), jnp.float32), self.camera)


def run(
    frames: Iterable[Frame],
    config: Optional[SlamConfig] = None,
    depth_fn: Optional[Callable[[Frame], np.ndarray]] = None,
    *,
    total: Optional[int] = None,
    on_frame: Optional[Callable[[int, dict], None]] = None,
    on_view: Optional[Callable[[FrameView], None]] = None,
    session: Optional[Session] = None,
    on_session: Optional[Callable[[Session], None]] = None,
) -> SlamResult:
    """Run UDGS-SLAM over ``frames``.

    Args:
        frames: :class:`~udgs_jax.data.tum.Frame` objects (a ``TumSequence`` or a list).
        config: :class:`SlamConfig` (defaults if None; ignored with ``session``, which
            carries its own).
        depth_fn: ``frame -> depth [H, W]`` (e.g. a depth network); ``frame.depth`` if None.
        total: number of frames, for the progress bar.
        on_frame: optional ``callback(index, info_dict)`` after each frame.
        on_view: optional ``callback(FrameView)`` after each frame (live viewers: the frame,
            its pose, the state; :meth:`FrameView.render` renders the map there).
        session: continue this session (e.g. a loaded checkpoint) with ``frames`` as the
            frames that follow the ones it has processed.
        on_session: optional ``callback(Session)`` after each frame (checkpoints).
    Raises:
        SlamError: a frame that does not fit the camera, missing/NaN/empty depth (naming
            the frame). Tracking that fails is recorded per frame (``result.tracking``:
            'lost' frames get no pose, see :mod:`udgs_jax.slam.relocalise`), not raised.
    """
    cfg = session.config if session is not None else (config or SlamConfig())
    if total is None and hasattr(frames, "__len__"):
        total = len(frames)  # type: ignore[arg-type]
    pbar = None
    if cfg.progress:
        from tqdm import tqdm

        pbar = tqdm(total=total, unit="frame", dynamic_ncols=True)
    ss = session
    t_start = time.perf_counter()
    n_start = 0 if ss is None else ss.n_frames
    for frame in frames:
        t0 = time.perf_counter()
        depth = depth_fn(frame) if depth_fn is not None else frame.depth
        t_depth = time.perf_counter() - t0
        if ss is None:
            ss = start(frame.camera, cfg)
        ss, info, fd = step_frame(ss, frame, depth)
        t0 = time.perf_counter()
        i = ss.n_frames - 1
        if on_frame is not None:
            on_frame(i, info)
        if on_view is not None:
            pose = ss.host.tracked_c2w[-1]
            if not np.all(np.isfinite(pose)):
                pose = inv_pose(np.asarray(ss.state.pose, np.float64))
            on_view(FrameView(i, frame, fd, pose, info, ss.state, ss.camera))
        if pbar is not None:
            el = time.perf_counter() - t_start
            pbar.set_postfix(fps=f"{(i + 1 - n_start) / el:.2f}", kf=ss.host.n_keyframes,
                             gauss=G.num_active(ss.state.gmap))
            pbar.update(1)
        # the session's wall clock also counts the caller's depth and the callbacks
        ss = ss.replace(host=ss.host.add_times(depth=t_depth, wall=t_depth + time.perf_counter() - t0))
        if on_session is not None:
            on_session(ss)
    if pbar is not None:
        pbar.close()
    if ss is None:
        raise SlamError("no frames")
    return finish(ss)


class _Mapper:
    """Adapter for studies and tests that seed one keyframe without a session:
    ``_Mapper(cam, cfg).add_keyframe(state, fd, depth, frame_idx, T_cw, visible, need)``."""

    def __init__(self, cam: Camera, cfg: SlamConfig):
        self.cam, self.cfg = cam, cfg
        self.host = HostState()

    def add_keyframe(self, state: SlamState, fd: FrameData, depth, frame_idx: int, T_cw: np.ndarray,
                     visible: Optional[np.ndarray], need: Optional[np.ndarray]) -> tuple[SlamState, int]:
        state, self.host, edits = add_keyframe(state, self.host, fd, depth, frame_idx, T_cw, visible, need,
                                               self.cam, self.cfg)
        return state, edits["new"]
