"""The SLAM run a frame at a time: ``start`` / ``step`` / ``finish`` over one :class:`Session`.

    ss = start(camera, config)
    for frame in frames:                 # a TumSequence, a camera loop, another program
        ss, info = step(ss, frame, depth)    # depth None: frame.depth
    result = finish(ss)

A session is the device state (:class:`SlamState`, one pytree: the map, the keyframe
buffer, both optimisers' states, pose, velocity, exposure and the PRNG key) plus
:class:`HostState`, the host's bookkeeping as plain data, and the (static) camera and
config. Nothing else carries from one frame to the next: a session saved after any
frame and loaded in a fresh process (:mod:`udgs_jax.slam.checkpoint`) continues exactly
as the uninterrupted run would, and ``step`` never changes the session it is given.

Per frame: one ``track_step`` call (the whole pose optimisation), the tracking check,
the keyframe rule on the Gaussians the frame saw, and at a keyframe (its depth swept
against the previous keyframes with ``kf_depth_mvs``) the host-side map edits
(:func:`udgs_jax.slam.new_keyframe.add_keyframe`) followed by one ``map_step`` call. The host waits on the device once after tracking (the keyframe rule needs the pose
and visibility) and once at the end of the frame; never inside the optimisation loops.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.data.tum import Frame
from udgs_jax.geometry import Camera, interpolate_pose_np
from udgs_jax.seeding import insertion_mask
from udgs_jax.slam import keyframes as KF
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.host import LOST, OK, RELOCALISED, HostState
from udgs_jax.slam.inputs import SlamError, check_frame, frame_name, prepare_frame
from udgs_jax.slam.mapping import map_step, refine_step, shutter_twist
from udgs_jax.slam.new_keyframe import (
    add_keyframe, fuse_map_depth, keeps_scale, multiview_depth, resweep_keyframe, se3_log_jit,
)
from udgs_jax.slam.relocalise import relocalise, tracked_agreement
from udgs_jax.slam.state import FrameData, SlamState, init_state
from udgs_jax.slam.tracking import TrackInfo, render_view, retrack_keyframes, track_step

log = logging.getLogger("udgs_jax.slam.driver")


def inv_pose(T: np.ndarray) -> np.ndarray:
    """Closed-form rigid inverse (never raises; NaN in -> NaN out)."""
    T = np.asarray(T, np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Session:
    """A SLAM run between frames: ``state`` (device pytree), ``host`` (plain data), and the
    static ``camera`` and ``config`` the jitted steps are compiled for."""

    state: SlamState
    host: HostState
    camera: Camera
    config: SlamConfig

    @property
    def n_frames(self) -> int:
        return self.host.n_frames

    def replace(self, **kw) -> "Session":
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass
class SlamResult:
    """Outputs of :func:`finish` (and :func:`~udgs_jax.slam.run`).

    timestamps: [N]; poses_c2w: [N, 4, 4] camera-to-world of every frame (keyframes carry
    their final, mapping-refined pose; NaN where tracking was lost); tracked_c2w: [N, 4, 4]
    the poses as tracked; tracking: [N] 'ok' / 'lost' / 'relocalised'; kf_frames: frame
    indices of the keyframes; gmap: the final Gaussian map; camera; state: the final
    :class:`SlamState`; diverged: frames whose tracking failed its check; stats: timings
    (s), counts, fps; frame_info: the per-frame dicts.
    """

    timestamps: np.ndarray
    poses_c2w: np.ndarray
    tracked_c2w: np.ndarray
    kf_frames: list
    gmap: G.GaussianMap
    camera: Camera
    state: SlamState
    diverged: list
    stats: dict
    frame_info: list
    tracking: list = dataclasses.field(default_factory=list)
    config: Optional[SlamConfig] = None

    @property
    def kf_poses_c2w(self) -> np.ndarray:
        return self.poses_c2w[self.kf_frames]

    @property
    def posed(self) -> np.ndarray:
        """bool [N]: frames that have a pose (tracking not lost)."""
        return np.all(np.isfinite(self.poses_c2w.reshape(len(self.poses_c2w), -1)), axis=1)

    def render(self, pose_c2w: np.ndarray, rs_twist: Optional[np.ndarray] = None):
        """Render the final map at a camera-to-world pose (returns a RenderOutput);
        ``rs_twist``: a rolling-shutter frame's motion over the readout (``render``'s)."""
        tw = None if rs_twist is None else jnp.asarray(rs_twist, jnp.float32)
        return render_view(self.gmap, jnp.asarray(np.linalg.inv(pose_c2w), jnp.float32), self.camera, tw)

    def frame_twist(self, i: int) -> Optional[np.ndarray]:
        """The rolling-shutter twist of frame ``i`` as the map models it (None: the map is
        global-shutter, ``map_rolling_shutter`` off): a keyframe's stored one, else the
        readout times ``log(T_i T_{i-1}^-1)`` of the final poses (0 where one is missing)."""
        cfg = self.config
        if cfg is None or cfg.map_readout == 0:
            return None
        if i in self.kf_frames:
            return np.asarray(shutter_twist(self.state.kfs, self.kf_frames.index(i), cfg), np.float64)
        if i == 0 or not (self.posed[i] and self.posed[i - 1]):
            return np.zeros(6)
        rel = inv_pose(self.poses_c2w[i]) @ self.poses_c2w[i - 1]
        return cfg.map_readout * np.asarray(se3_log_jit(jnp.asarray(rel, jnp.float32)), np.float64)

    def render_frame(self, i: int):
        """The final map rendered as frame ``i`` was seen: at its pose, with its shutter."""
        return self.render(self.poses_c2w[i], self.frame_twist(i))


def start(camera: Camera, config: Optional[SlamConfig] = None) -> Session:
    """A new session for images of ``camera`` (the first frame's pose is set by ``step``)."""
    cfg = config or SlamConfig()
    f = round(1 / cfg.track_scale)
    if cfg.track_scale < 1 and (camera.width % f or camera.height % f):
        raise SlamError(f"image size {camera.width}x{camera.height} not divisible by 1/track_scale = {f}")
    return Session(init_state(camera, cfg), HostState(), camera, cfg)


def step(ss: Session, frame: Frame, depth: Optional[np.ndarray] = None) -> tuple[Session, dict]:
    """Process one frame; returns the new session and the frame's info dict.

    Args:
        frame: the :class:`~udgs_jax.data.tum.Frame` (its camera must be the session's).
        depth: float32 [H, W] metres for this frame (e.g. a network's); ``frame.depth`` if
            None (which may itself be None: a frame without depth is tracked on colour).
    Info: ``frame``, ``has_depth``, ``tracking`` ('ok' | 'lost' | 'relocalised'),
    ``keyframe``, the keyframe rule's numbers, losses, and the frame's per-phase times
    ``time_track_s`` (input preparation and tracking), ``time_map_s``, ``time_host_s``.
    Raises:
        SlamError: the frame does not fit the camera, or bad depth (naming the frame).
    """
    ss, info, _ = step_frame(ss, frame, depth)
    return ss, info


def step_frame(ss: Session, frame: Frame, depth: Optional[np.ndarray] = None) -> tuple[Session, dict, FrameData]:
    """:func:`step`, also returning the :class:`FrameData` the frame was processed with."""
    cfg, cam = ss.config, ss.camera
    t_begin = t0 = time.perf_counter()
    check_frame(frame, cam)
    i = ss.n_frames
    if depth is None:
        depth = frame.depth
    fd = prepare_frame(frame, depth, cfg, allow_missing=i > 0)
    times = {"track": 0.0, "map": 0.0, "host": 0.0}
    if i == 0:
        times["host"] = time.perf_counter() - t0
        state, host, info_d, pose_cw = _first_frame(ss, frame, fd, times)
    else:
        state, host, info_d, pose_cw = _next_frame(ss, frame, fd, times, t0)
    info_d.update({f"time_{k}_s": v for k, v in times.items()})
    host = host.replace(
        timestamps=host.timestamps + (float(frame.timestamp),),
        tracked_c2w=host.tracked_c2w + (inv_pose(pose_cw) if np.isfinite(pose_cw).all() else np.full((4, 4), np.nan),),
        tracking=host.tracking + (info_d["tracking"],),
        frame_info=host.frame_info + (info_d,),
    ).add_times(**times, wall=time.perf_counter() - t_begin)
    return Session(state, host, cam, cfg), info_d, fd


def _first_frame(ss: Session, frame: Frame, fd: FrameData, times: dict):
    """The first frame: its pose (identity or ground truth), seeding, ``init_iters`` mapping."""
    cfg, cam = ss.config, ss.camera
    t0 = time.perf_counter()
    T0 = np.eye(4)
    if cfg.init_pose == "gt":
        if frame.pose_c2w is None:
            log.warning("%s: init_pose 'gt' but the first frame has no ground truth; using identity", frame_name(frame))
        else:
            T0 = np.linalg.inv(frame.pose_c2w)
    state = ss.state.replace(pose=jnp.asarray(T0, jnp.float32))
    state, host, edits = add_keyframe(state, ss.host, fd, fd.depth, 0, T0, None, None, cam, cfg)
    times["host"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    state, mloss = map_step(state, cfg.init_iters, cam, cfg, False)  # closing given: refine_step shares the cache entry
    jax.block_until_ready(state)
    times["map"] += time.perf_counter() - t0
    info_d = {"frame": 0, "has_depth": bool(np.asarray(fd.depth_valid).any()), "tracking": OK, "keyframe": True, "new": edits["new"],
              "map_loss": float(mloss)}
    return state, host, info_d, T0


def _next_frame(ss: Session, frame: Frame, fd: FrameData, times: dict, t0: float):
    cfg, cam = ss.config, ss.camera
    i = ss.n_frames
    host = ss.host
    has_depth = bool(np.asarray(fd.depth_valid).any())
    info_d: dict = {"frame": i, "has_depth": has_depth}
    prev = ss.state
    state, info = track_step(prev, fd, cam, cfg)
    if cfg.oracle_poses:
        state, info, host = _oracle_pose(state, info, host, frame, cam, prev.pose)
    info = jax.device_get(info)
    times["track"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    host = host.replace(n_track_iters=host.n_track_iters + int(info.iters))
    ok, agree = tracking_check(info, state, fd, cfg)
    info_d.update(track_loss=float(info.loss), iters=int(info.iters), agreement=agree,
                  depth_scale=float(info.depth_scale), prior_reliability=float(info.reliability))
    tracking = OK
    if not ok:
        host = host.replace(diverged=host.diverged + (i,))
        times["host"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        r = relocalise(prev, fd, cam, cfg, host.n_keyframes, lambda inf, st: tracking_check(inf, st, fd, cfg))
        times["track"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        info_d["reloc_candidates"] = r.candidates
        if not r.ok:
            host = host.replace(lost_run=host.lost_run + 1)
            log.warning("%s: tracking lost (loss %.4g, agreement %.2f; relocalisation from %d candidates failed): "
                        "no pose", frame_name(frame), float(info.loss), agree, len(r.candidates))
            # the map is not touched; the next frame starts from the last good pose
            state = prev.replace(velocity=jnp.eye(4, dtype=jnp.float32), frame=prev.frame + 1)
            info_d.update(tracking=LOST, keyframe=False)
            times["host"] += time.perf_counter() - t0
            return state, host, info_d, np.full((4, 4), np.nan)
        state, info, tracking = r.state, r.info, RELOCALISED
        info_d.update(track_loss=float(info.loss), agreement=r.agreement)
        log.warning("%s: tracking failed (agreement %.2f), relocalised (agreement %.2f, after %d lost frames)",
                    frame_name(frame), agree, r.agreement, host.lost_run)
    host = host.replace(lost_run=0)
    info_d["tracking"] = tracking
    pose_cw = np.asarray(info.pose, np.float64)
    kf, kinfo = keyframe_rule(host, state, info, pose_cw, i, has_depth, cfg)
    # not at a relocalised frame: its pose is the least sure, and a wrong one would seed a ghost map
    kf = kf and tracking == OK
    info_d.update(keyframe=kf, **kinfo)
    if kf:
        kf_depth = jnp.asarray(info.depth)
        # the prior's reliability in this frame picks whose scale the sweep keeps, for this
        # keyframe's sweep and for the resweep of the keyframe two before it
        keep = keeps_scale(info.reliability, cfg)
        alpha, depth_render, color_render = info.alpha, info.depth_render, info.color_render
        if cfg.kf_depth_mvs:
            kf_depth, mvs = multiview_depth(state, host.n_keyframes, fd, kf_depth, pose_cw, cam, cfg, keep)
            info_d.update(mvs, mvs_keep_scale=keep)
            if cfg.mvs_reseat:
                # the keyframe two before is swept again now, this one among its sources, so
                # that its Gaussians move before this keyframe seeds where they were
                state, mvs = resweep_keyframe(state, host.n_keyframes + 1, cam, cfg, keep,
                                              pending=(host.n_keyframes, fd.rgb, pose_cw))
                info_d.update(mvs)
                if mvs.get("resweep_reseated"):
                    alpha, depth_render, color_render = _render_moved(state, pose_cw, cam, cfg)
        if cfg.map_depth_fuse:
            # before the seeding, which then judges what is new against the moved map
            state, info_d["map_fused"] = fuse_map_depth(state, np.asarray(kf_depth), np.asarray(fd.depth_valid),
                                                       pose_cw, np.asarray(alpha), np.asarray(depth_render), cam,
                                                       cfg.kf_fuse_gate)
            if info_d["map_fused"]:
                alpha, depth_render, color_render = _render_moved(state, pose_cw, cam, cfg)
        # a reliable prior's disagreement with the map is new surface; an unreliable one's
        # counts only where the map's colour is off too (insert_color_err)
        color_err = cfg.insert_color_err if (cfg.insert_color_all or not keep) else 0.0
        colors = (np.asarray(fd.rgb), np.asarray(color_render)) if color_err > 0 else (None, None)
        need = insertion_mask(np.asarray(kf_depth), np.asarray(fd.depth_valid), alpha, depth_render,
                              cfg.insert_alpha, cfg.insert_depth_err, np.asarray(fd.rgb_valid),
                              cfg.insert_behind, *colors, color_err)
        state, host, edits = add_keyframe(state, host, fd, kf_depth, i, pose_cw, info.visible, need, cam, cfg)
        if cfg.kf_depth_mvs and not cfg.mvs_reseat:
            state, mvs = resweep_keyframe(state, host.n_keyframes, cam, cfg, keep)
            info_d.update(mvs)
        info_d["new"] = edits["new"]
        times["host"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        state, mloss = map_step(state, cfg.map_iters_kf, cam, cfg, False)
        # the keyframe's pose as mapping refined it is where the next frame starts from
        state = state.replace(pose=state.kfs.poses[host.n_keyframes - 1])
        info_d["map_loss"] = float(mloss)
        times["map"] += time.perf_counter() - t0
    elif cfg.map_iters_frame > 0:
        times["host"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        state, _ = map_step(state, cfg.map_iters_frame, cam, cfg, False)
        jax.block_until_ready(state.gmap.means)
        times["map"] += time.perf_counter() - t0
    else:
        times["host"] += time.perf_counter() - t0
    return state, host, info_d, pose_cw


def _render_moved(state: SlamState, pose_cw: np.ndarray, cam: Camera, cfg: SlamConfig):
    """``(alpha, depth, color)`` of the map rendered at the new keyframe (its own shutter)
    after an edit moved Gaussians, for the insertion to judge against the moved map."""
    tw = None if cfg.map_readout == 0 else cfg.map_readout * se3_log_jit(state.velocity)
    out = render_view(state.gmap, jnp.asarray(pose_cw, jnp.float32), cam, rs_twist=tw)
    return out.alpha, out.depth, out.color


def tracking_check(info: TrackInfo, state: SlamState, fd: FrameData, cfg: SlamConfig) -> tuple[bool, float]:
    """``(ok, agreement)``: the optimiser's test (finite pose and loss below
    ``max_track_loss``, ``info.ok``; a rotation still orthonormal) and, with
    ``lost_agreement`` > 0, the map's agreement with the frame at the tracked pose
    (:func:`udgs_jax.slam.relocalise.agreement`)."""
    R = np.asarray(info.pose, np.float64)[:3, :3]
    ok = bool(info.ok) and bool(np.allclose(R.T @ R, np.eye(3), atol=1e-3))
    agree = tracked_agreement(info, fd, state.exposure, cfg) if ok else 0.0
    return ok and agree >= cfg.lost_agreement, agree


def keyframe_rule(host: HostState, state: SlamState, info: TrackInfo, pose_cw: np.ndarray, i: int, has_depth: bool,
                  cfg: SlamConfig) -> tuple[bool, dict]:
    """Is frame ``i`` (tracked at ``pose_cw``) a keyframe? The covisibility/distance rule
    against the newest keyframe (:func:`keyframes.is_keyframe`); a frame without depth
    cannot seed Gaussians and never is one."""
    last = host.n_keyframes - 1
    dist = KF.camera_distance(pose_cw, np.asarray(state.kfs.poses[last]))
    kf, kinfo = KF.is_keyframe(
        info.visible, host.kf_visible[last], dist, host.kf_median_depth[last], i - host.last_kf_frame,
        iou_thresh=cfg.kf_iou, min_dist=cfg.kf_min_dist, max_dist=cfg.kf_max_dist, max_interval=cfg.kf_max_interval,
    )
    return kf and has_depth, {k: float(v) for k, v in kinfo.items()}


def _oracle_pose(state: SlamState, info: TrackInfo, host: HostState, frame: Frame, cam: Camera, T_prev):
    """A study tool (``oracle_poses``): replace the tracked pose by the ground truth, so that
    the map can be measured apart from the tracker. The ground-truth world is tied to the
    map's world at the first frame that has a ground-truth pose; frames before it (and any
    without ground truth) keep their tracked pose. Never a result of the SLAM system."""
    if frame.pose_c2w is None:
        return state, info, host
    G_wc = np.asarray(frame.pose_c2w, np.float64)
    M = host.oracle_M
    if M is None:
        M = inv_pose(np.asarray(info.pose, np.float64)) @ inv_pose(G_wc)
        host = host.replace(oracle_M=M)
    T = jnp.asarray(inv_pose(M @ G_wc), jnp.float32)
    out = render_view(state.gmap, T, cam)
    state = state.replace(pose=T, velocity=jnp.asarray(np.asarray(T) @ inv_pose(np.asarray(T_prev)), jnp.float32))
    info = info._replace(pose=T, visible=out.visible & state.gmap.active, alpha=out.alpha,
                         depth_render=out.depth, color_render=out.color)
    return state, info, host


def carry_corrections(poses_c2w: np.ndarray, kf_frames, kf_before_c2w: np.ndarray,
                      kf_after_c2w: np.ndarray) -> np.ndarray:
    """Move every frame with the keyframes around it after their poses were refined.

    Keyframe ``j`` (frame ``kf_frames[j]``) moved by the world correction
    ``W_j = after_j before_j^-1``; a frame between keyframes ``a`` and ``b`` gets ``W``
    interpolated between ``W_a`` and ``W_b`` by its frame index (rotation along the
    geodesic, translation linearly), one before the first or after the last keyframe that
    keyframe's ``W``, so that its pose relative to the keyframes it was tracked against is
    kept. poses_c2w: [N, 4, 4] float64 (NaN rows, lost frames, stay NaN); kf_frames: [K]
    increasing frame indices; kf_*_c2w: [K, 4, 4]. Returns the corrected [N, 4, 4].
    """
    kf = np.asarray(kf_frames, int)
    W = np.einsum("kij,kjl->kil", kf_after_c2w, np.linalg.inv(kf_before_c2w))
    out = np.array(poses_c2w, np.float64, copy=True)
    for f in range(len(out)):
        b = int(np.searchsorted(kf, f, side="left"))
        if b < len(kf) and kf[b] == f:
            Wf = W[b]
        elif b == 0 or b == len(kf):
            Wf = W[min(b, len(kf) - 1)]
        else:
            a = b - 1
            Wf = interpolate_pose_np(W[a], W[b], (f - kf[a]) / (kf[b] - kf[a]))
        out[f] = Wf @ out[f]
    return out


def finish(ss: Session) -> SlamResult:
    """The closing: the map refinement (``final_refine_iters``, timed as mapping) between two
    re-trackings of the keyframes (``final_retrack``, timed as tracking), and the result.
    ``ss`` itself is unchanged (a session can be finished, saved, or go on)."""
    if ss.n_frames == 0:
        raise SlamError("no frames")
    cfg, cam, state = ss.config, ss.camera, ss.state
    kf_before = np.asarray(state.kfs.poses, np.float64)
    t_retrack = 0.0

    def retrack(state, when):
        nonlocal t_retrack
        t = time.perf_counter()
        state, n = retrack_keyframes(state, cam, cfg)
        jax.block_until_ready(state)
        t_retrack += time.perf_counter() - t
        log.info("closing: %d keyframes re-tracked %s the refinement (%.1f s)", n, when, time.perf_counter() - t)
        return state

    # final_retrack: the refinement starts from poses at the map's optimum, and ends there
    if cfg.final_retrack:
        state = retrack(state, "before")
    t0 = time.perf_counter()
    if cfg.final_refine_iters > 0:
        state, _ = refine_step(state, cfg.final_refine_iters, cam, cfg)
    jax.block_until_ready(state)
    t_refine = time.perf_counter() - t0
    if cfg.final_refine_iters > 0:
        log.info("closing: %d refinement iterations (%.1f s)", cfg.final_refine_iters, t_refine)
    if cfg.final_retrack:
        state = retrack(state, "after")
    moved = (cfg.final_refine_iters > 0 and cfg.final_refine_poses) or cfg.final_retrack
    return closed_result(ss, state, kf_before, moved, t_refine, t_retrack)


def closed_result(ss: Session, state: SlamState, kf_before: np.ndarray, moved: bool, t_refine: float,
                  t_retrack: float) -> SlamResult:
    """The :class:`SlamResult` of session ``ss`` whose closing produced ``state``:
    ``kf_before`` [K, 4, 4] the keyframe poses (T_cw) before the closing; ``moved``: the
    closing moved them, so every other frame carries the corrections of the keyframes
    around it (:func:`carry_corrections`); ``t_refine`` / ``t_retrack``: the closing's
    times, added to mapping / tracking. :func:`finish`'s second half, also what
    experiments/closing_study.py builds its results with."""
    cfg, cam, host = ss.config, ss.camera, ss.host
    host = host.add_times(map=t_refine if cfg.final_refine_iters > 0 else 0.0, track=t_retrack,
                          wall=t_refine + t_retrack)
    tracked = np.stack(host.tracked_c2w)
    poses = tracked.copy()
    kf_poses = np.asarray(state.kfs.poses, np.float64)
    nk = len(host.kf_frames)
    if moved and nk:
        poses = carry_corrections(poses, host.kf_frames, np.stack([inv_pose(T) for T in kf_before[:nk]]),
                                  np.stack([inv_pose(T) for T in kf_poses[:nk]]))
    for slot, fi in enumerate(host.kf_frames):
        poses[fi] = inv_pose(kf_poses[slot])
    n = host.n_frames
    wall = host.time_wall_s
    counts = {s: sum(t == s for t in host.tracking) for s in ("ok", "lost", "relocalised")}
    stats = {
        "frames": n, "wall_s": wall, "fps": n / wall, "keyframes": host.n_keyframes,
        "gaussians": G.num_active(state.gmap), "capacity": state.gmap.capacity, "grow_events": host.n_grow,
        "densified": host.densified,
        "time_track_s": host.time_track_s, "time_map_s": host.time_map_s, "time_host_s": host.time_host_s,
        "time_depth_s": host.time_depth_s, "time_refine_s": t_refine,  # the closing refinement (also in time_map_s)
        "time_retrack_s": t_retrack,  # final_retrack (also in time_track_s)
        "mean_track_iters": host.n_track_iters / max(n - 1, 1), "diverged_frames": len(host.diverged),
        **{f"frames_{k}": v for k, v in counts.items()},
    }
    return SlamResult(np.asarray(host.timestamps), poses, tracked, list(host.kf_frames), state.gmap, cam, state,
                      list(host.diverged), stats, list(host.frame_info), list(host.tracking), cfg)
