"""``run(frames, config)``: the short host loop over the jitted steps.

Per frame: one ``track_step`` call (the whole pose optimisation), a host-side keyframe
decision on the Gaussians it saw, and at keyframes the host-side map edits (insertion,
pruning, growth) followed by one ``map_step`` call. The host waits on the device once
after tracking (it needs the pose and visibility for the keyframe rule) and once at the
end of the frame (progress bar); never inside the optimisation loops.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from typing import Callable, Iterable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.data.tum import DataError, Frame
from udgs_jax.geometry import Camera
from udgs_jax.densify import densify
from udgs_jax.seeding import insertion_mask, seed_gaussians
from udgs_jax.slam import keyframes as KF
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.mapping import map_step, refine_step
from udgs_jax.slam.state import (
    FrameData, SlamState, empty_keyframes, gauss_optimizer, grow_opt_state, init_state, kf_optimizer, kf_params,
)
from udgs_jax.slam.tracking import render_view, track_step

log = logging.getLogger(__name__)


def _inv(T: np.ndarray) -> np.ndarray:
    """Closed-form rigid inverse (never raises; NaN in -> NaN out)."""
    T = np.asarray(T, np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


class SlamError(RuntimeError):
    """The SLAM run cannot go on (bad input, or tracking diverged repeatedly)."""


@dataclasses.dataclass
class SlamResult:
    """Outputs of :func:`run`.

    timestamps: [N]; poses_c2w: [N, 4, 4] camera-to-world of every frame (keyframes carry
    their final, mapping-refined pose); tracked_c2w: [N, 4, 4] the poses as tracked;
    kf_frames: frame indices of the keyframes; gmap: the final Gaussian map; camera;
    state: the final :class:`SlamState`; diverged: frames whose tracking was flagged;
    stats: timings (s), counts, fps.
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

    @property
    def kf_poses_c2w(self) -> np.ndarray:
        return self.poses_c2w[self.kf_frames]

    def render(self, pose_c2w: np.ndarray):
        """Render the final map at a camera-to-world pose (returns a RenderOutput)."""
        return render_view(self.gmap, jnp.asarray(np.linalg.inv(pose_c2w), jnp.float32), self.camera)


@dataclasses.dataclass(frozen=True, eq=False)
class FrameView:
    """A read-only look at the run just after frame ``index``, for live viewers
    (``run(on_view=...)``); nothing in it is copied unless asked for.

    index: frame number in the run; frame: the input :class:`Frame`; data: the
    :class:`FrameData` it was tracked (and, at a keyframe, mapped) with (rgb float [H, W, 3],
    depth float32 [H, W] m, depth_valid, rgb_valid); pose_c2w: float64 [4, 4] its pose;
    info: the dict ``on_frame`` gets; state: the :class:`SlamState` after the frame (map,
    keyframes); camera.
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
        return render_view(self.state.gmap, jnp.asarray(_inv(self.pose_c2w), jnp.float32), self.camera)


def _frame_name(frame: Frame) -> str:
    return f"frame {frame.index}" + (f" ({frame.rgb_path})" if frame.rgb_path else "")


def prepare_frame(frame: Frame, depth: Optional[np.ndarray], cfg: SlamConfig, allow_missing: bool = False) -> FrameData:
    """Checks the depth (clear errors naming the frame), applies range and IQR filter.

    With ``allow_missing`` (every frame but the first), a frame without depth (``None``, as
    when no sensor depth lies within the association tolerance) or with almost no valid
    depth is returned with an all-invalid depth mask and a warning: it is tracked on colour
    alone and never becomes a keyframe. Non-finite depth is always an error.
    """
    rgb_valid = np.asarray(frame.valid_mask, bool)
    if depth is None:
        if not allow_missing:
            raise SlamError(f"{_frame_name(frame)}: no depth (no sensor depth within tolerance, or the source gave none)")
        log.warning("%s: no depth; tracked on colour alone, not a keyframe candidate", _frame_name(frame))
        return _without_depth(frame, rgb_valid)
    depth = np.asarray(depth, np.float32)
    if depth.shape != frame.rgb.shape[:2]:
        raise SlamError(f"{_frame_name(frame)}: depth shape {depth.shape} differs from the image {frame.rgb.shape[:2]}")
    bad = ~np.isfinite(depth)
    if bad.any():
        raise SlamError(f"{_frame_name(frame)}: depth has {int(bad.sum())} non-finite values (NaN/inf)")
    valid = rgb_valid & (depth > cfg.min_depth) & (depth < cfg.max_depth)
    if valid.mean() < 0.01 and allow_missing:
        log.warning("%s: only %d pixels of valid depth; tracked on colour alone", _frame_name(frame), int(valid.sum()))
        return _without_depth(frame, rgb_valid)
    if valid.mean() < 0.01:
        raise SlamError(
            f"{_frame_name(frame)}: only {int(valid.sum())} pixels of valid depth in "
            f"[{cfg.min_depth}, {cfg.max_depth}] m (empty depth?)"
        )
    dv = jnp.asarray(valid)
    if cfg.depth_filter:
        from udgs_jax.depth.iqr import iqr_filter

        dv = iqr_filter(jnp.asarray(depth), dv, cfg.iqr_k, mode=cfg.iqr_mode, patch=cfg.iqr_patch)
    return FrameData(
        rgb=jnp.asarray(frame.rgb, jnp.float32) / 255.0,
        depth=jnp.asarray(np.where(valid, depth, 0.0)),
        depth_valid=dv,
        rgb_valid=jnp.asarray(rgb_valid),
    )


def _without_depth(frame: Frame, rgb_valid: np.ndarray) -> FrameData:
    h, w = frame.rgb.shape[:2]
    return FrameData(
        rgb=jnp.asarray(frame.rgb, jnp.float32) / 255.0,
        depth=jnp.zeros((h, w), jnp.float32),
        depth_valid=jnp.zeros((h, w), bool),
        rgb_valid=jnp.asarray(rgb_valid),
    )


class _Mapper:
    """Host-side bookkeeping of keyframes, window and map edits around the jitted steps."""

    def __init__(self, cam: Camera, cfg: SlamConfig):
        self.cam, self.cfg = cam, cfg
        self.kf_frames: list[int] = []
        self.kf_visible: dict[int, np.ndarray] = {}
        self.kf_centre: dict[int, np.ndarray] = {}
        self.kf_median_depth: dict[int, float] = {}
        self.window: list[int] = []
        self.n_grow = 0
        self.densified = 0

    def _edited(self, state: SlamState, gmap: G.GaussianMap, slots: np.ndarray, grown: bool) -> SlamState:
        """``state`` with an edited map: the optimiser state follows a capacity change and
        forgets the moments of the rewritten ``slots``."""
        gopt = state.gauss_opt
        if grown:
            self.n_grow += 1
            gopt = grow_opt_state(gauss_optimizer(self.cfg), gopt, gmap.params())
        return state.replace(gmap=gmap, gauss_opt=G.reset_rows(gopt, gmap.capacity, slots))

    def add_keyframe(self, state: SlamState, fd: FrameData, depth: jnp.ndarray, frame_idx: int,
                     T_cw: np.ndarray, visible: np.ndarray, need: Optional[np.ndarray]) -> tuple[SlamState, int]:
        cfg, cam = self.cfg, self.cam
        slot = len(self.kf_frames)
        kfs = state.kfs
        if slot >= kfs.capacity:
            old = kfs.capacity
            pad = empty_keyframes(old, cam)
            kfs = jax.tree.map(lambda a, b: jnp.concatenate([a, b], 0), kfs, pad)
            state = state.replace(kfs=kfs, kf_opt=grow_opt_state(kf_optimizer(cfg), state.kf_opt, kf_params(kfs)))
            log.info("keyframe buffer full: capacity %d -> %d", old, kfs.capacity)
            self.n_grow += 1
        kfs = kfs.replace(
            poses=kfs.poses.at[slot].set(jnp.asarray(T_cw, jnp.float32)),
            rgb=kfs.rgb.at[slot].set(jnp.round(fd.rgb * 255.0).astype(jnp.uint8)),
            depth=kfs.depth.at[slot].set(depth),
            depth_valid=kfs.depth_valid.at[slot].set(fd.depth_valid),
            rgb_valid=kfs.rgb_valid.at[slot].set(fd.rgb_valid),
            exposure=kfs.exposure.at[slot].set(state.exposure),
            used=kfs.used.at[slot].set(True),
            frame_index=kfs.frame_index.at[slot].set(frame_idx),
        )
        state = state.replace(kfs=kfs, latest_kf=jnp.asarray(slot, jnp.int32))

        # densification where mapping's view-space gradients say the map is under-reconstructed
        # (statistics accumulated since the previous keyframe), then insertion where the map
        # does not explain the new frame
        old_cap = state.gmap.capacity
        if cfg.densify_grad > 0 and slot > 0:
            gmap, dinfo, grown = densify(
                state.gmap, cam, T_cw, np.random.default_rng((cfg.seed, frame_idx)), grad_thresh=cfg.densify_grad,
                split_px=cfg.densify_split_px, max_new=cfg.densify_max_new, kf_id=slot, frame=frame_idx,
            )
            state = self._edited(state, gmap, dinfo.slots, grown)
            self.densified += dinfo.cloned + dinfo.split
        depth_np = np.asarray(depth)
        dvalid = np.asarray(fd.depth_valid)
        new = seed_gaussians(
            np.asarray(fd.rgb), depth_np, dvalid, cam, T_cw, need=need, rgb_valid=np.asarray(fd.rgb_valid),
            cell_max=cfg.insert_cell_max, cell_min=cfg.insert_cell_min, color_tol=cfg.insert_color_tol,
            depth_tol=cfg.insert_depth_tol, scale_mult=cfg.init_scale_mult, opacity=cfg.init_opacity,
            fill_holes=cfg.insert_fill_holes,
        )
        gmap, slots, grown = G.insert(state.gmap, new, slot, frame_idx)
        state = self._edited(state, gmap, slots, grown)
        gmap, gopt = state.gmap, state.gauss_opt
        med = float(np.median(depth_np[dvalid])) if dvalid.any() else 1.0
        # pruning (after the insertion: the new Gaussians are young and safe)
        if slot > 0:
            pm = G.prune_mask(gmap, frame_idx, min_obs=cfg.prune_min_obs, age=cfg.prune_age,
                              min_opacity=cfg.prune_opacity, max_scale=cfg.prune_max_scale * med)
            gmap = G.remove(gmap, pm)
            self.last_pruned = int(pm.sum())
        state = state.replace(gmap=gmap)
        if gmap.capacity != old_cap:
            log.info("Gaussian capacity %d -> %d at frame %d (re-jit once)", old_cap, gmap.capacity, frame_idx)

        vis = np.flatnonzero(np.asarray(visible)[: old_cap]) if visible is not None else np.zeros(0, np.int64)
        self.kf_visible[slot] = np.union1d(vis, slots)
        self.kf_centre[slot] = -np.asarray(T_cw)[:3, :3].T @ np.asarray(T_cw)[:3, 3]
        self.kf_median_depth[slot] = med
        self.kf_frames.append(frame_idx)
        self.window, removed = KF.update_window(self.window, slot, self.kf_visible, self.kf_centre,
                                                cfg.window_size, cfg.window_overlap_drop)
        win = np.full((cfg.window_size,), -1, np.int32)
        win[: len(self.window)] = self.window
        state = state.replace(window=jnp.asarray(win))
        return state, len(new["means"])


class _OraclePoses:
    """A study tool (``oracle_poses``): replace each tracked pose by the ground truth, so that
    the map can be measured apart from the tracker. The ground-truth world is tied to the
    map's world at the first frame that has a ground-truth pose; frames before it (and any
    without ground truth) keep their tracked pose. Never a result of the SLAM system."""

    def __init__(self):
        self.M: Optional[np.ndarray] = None  # ground-truth world -> map world

    def apply(self, state: SlamState, info, frame: Frame, cam: Camera, T_prev):
        if frame.pose_c2w is None:
            return state, info
        G_wc = np.asarray(frame.pose_c2w, np.float64)
        if self.M is None:
            self.M = _inv(np.asarray(info.pose, np.float64)) @ _inv(G_wc)
        T = jnp.asarray(_inv(self.M @ G_wc), jnp.float32)
        out = render_view(state.gmap, T, cam)
        state = state.replace(pose=T, velocity=jnp.asarray(np.asarray(T) @ _inv(np.asarray(T_prev)), jnp.float32))
        info = info._replace(pose=T, visible=out.visible & state.gmap.active, alpha=out.alpha,
                             depth_render=out.depth, color_render=out.color)
        return state, info


def run(
    frames: Iterable[Frame],
    config: Optional[SlamConfig] = None,
    depth_fn: Optional[Callable[[Frame], np.ndarray]] = None,
    *,
    total: Optional[int] = None,
    on_frame: Optional[Callable[[int, dict], None]] = None,
    on_view: Optional[Callable[[FrameView], None]] = None,
) -> SlamResult:
    """Run UDGS-SLAM over ``frames``.

    Args:
        frames: :class:`~udgs_jax.data.tum.Frame` objects (a ``TumSequence`` or a list).
        config: :class:`SlamConfig` (defaults if None).
        depth_fn: ``frame -> depth [H, W]`` (e.g. a depth network); ``frame.depth`` if None.
        total: number of frames, for the progress bar.
        on_frame: optional ``callback(index, info_dict)`` after each frame.
        on_view: optional ``callback(FrameView)`` after each frame (live viewers: the frame,
            its pose, the state; :meth:`FrameView.render` renders the map there).
    Raises:
        SlamError: missing/NaN/empty depth (naming the frame), or tracking that diverged in
            five consecutive frames. A single diverged frame is flagged in
            ``result.diverged`` and its pose replaced by the motion prediction.
    """
    cfg = config or SlamConfig()
    if total is None and hasattr(frames, "__len__"):
        total = len(frames)  # type: ignore[arg-type]
    pbar = None
    if cfg.progress:
        from tqdm import tqdm

        pbar = tqdm(total=total, unit="frame", dynamic_ncols=True)
    state: Optional[SlamState] = None
    mapper: Optional[_Mapper] = None
    cam: Optional[Camera] = None
    timestamps, tracked, diverged, infos = [], [], [], []
    t_track = t_map = t_host = t_depth = 0.0
    n_track_iters = 0
    consecutive_bad = 0
    last_kf_frame = 0
    oracle = _OraclePoses()
    t_start = time.perf_counter()
    for i, frame in enumerate(frames):
        t0 = time.perf_counter()
        depth = depth_fn(frame) if depth_fn is not None else frame.depth
        t_depth += time.perf_counter() - t0
        t0 = time.perf_counter()
        fd = prepare_frame(frame, depth, cfg, allow_missing=i > 0)
        has_depth = bool(np.asarray(fd.depth_valid).any())
        info_d: dict = {"frame": i, "has_depth": has_depth}
        if i == 0:
            cam = frame.camera
            if cfg.track_scale < 1 and (cam.width % round(1 / cfg.track_scale) or cam.height % round(1 / cfg.track_scale)):
                raise SlamError(f"image size {cam.width}x{cam.height} not divisible by 1/track_scale")
            T0 = np.eye(4)
            if cfg.init_pose == "gt":
                if frame.pose_c2w is None:
                    log.warning("%s: init_pose 'gt' but the first frame has no ground truth; using identity", _frame_name(frame))
                else:
                    T0 = np.linalg.inv(frame.pose_c2w)
            state = init_state(cam, cfg, T0)
            mapper = _Mapper(cam, cfg)
            state, n_new = mapper.add_keyframe(state, fd, fd.depth, 0, T0, None, None)
            t_host += time.perf_counter() - t0
            t0 = time.perf_counter()
            state, mloss = map_step(state, cfg.init_iters, cam, cfg)
            jax.block_until_ready(state)
            t_map += time.perf_counter() - t0
            pose_cw = T0
            info_d.update(keyframe=True, new=n_new, map_loss=float(mloss))
        else:
            prev = state
            state, info = track_step(state, fd, cam, cfg)
            if cfg.oracle_poses:
                state, info = oracle.apply(state, info, frame, cam, prev.pose)
            info = jax.device_get(info)
            t_track += time.perf_counter() - t0
            t0 = time.perf_counter()
            n_track_iters += int(info.iters)
            info_d.update(track_loss=float(info.loss), iters=int(info.iters))
            R = np.asarray(info.pose, np.float64)[:3, :3]
            if bool(info.ok) and not np.allclose(R.T @ R, np.eye(3), atol=1e-3):
                info = info._replace(ok=np.asarray(False))
            if not bool(info.ok):
                diverged.append(i)
                consecutive_bad += 1
                log.warning("frame %d: tracking diverged (loss %s); pose replaced by the motion prediction", i, info.loss)
                if consecutive_bad >= 5:
                    raise SlamError(f"tracking diverged in 5 consecutive frames (last: {_frame_name(frame)}, loss {info.loss})")
                T_pred = np.asarray(prev.velocity @ prev.pose)
                state = prev.replace(pose=jnp.asarray(T_pred), frame=prev.frame + 1)
                pose_cw = T_pred
                t_host += time.perf_counter() - t0
            else:
                consecutive_bad = 0
                pose_cw = np.asarray(info.pose, np.float64)
                last = len(mapper.kf_frames) - 1
                dist = KF.camera_distance(pose_cw, np.asarray(state.kfs.poses[last]))
                kf, kinfo = KF.is_keyframe(
                    info.visible, mapper.kf_visible[last], dist, mapper.kf_median_depth[last], i - last_kf_frame,
                    iou_thresh=cfg.kf_iou, min_dist=cfg.kf_min_dist, max_dist=cfg.kf_max_dist,
                    max_interval=cfg.kf_max_interval,
                )
                kf = kf and has_depth  # a frame without depth cannot seed Gaussians
                info_d.update(keyframe=kf, **kinfo)
                if kf:
                    need = insertion_mask(info.depth, np.asarray(fd.depth_valid), info.alpha, info.depth_render,
                                          cfg.insert_alpha, cfg.insert_depth_err, np.asarray(fd.rgb_valid))
                    state, n_new = mapper.add_keyframe(state, fd, jnp.asarray(info.depth), i, pose_cw, info.visible, need)
                    info_d["new"] = n_new
                    last_kf_frame = i
                    t_host += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    state, mloss = map_step(state, cfg.map_iters_kf, cam, cfg)
                    slot = len(mapper.kf_frames) - 1
                    state = state.replace(pose=state.kfs.poses[slot])
                    info_d["map_loss"] = float(mloss)
                    t_map += time.perf_counter() - t0
                elif cfg.map_iters_frame > 0:
                    t_host += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    state, _ = map_step(state, cfg.map_iters_frame, cam, cfg)
                    jax.block_until_ready(state.gmap.means)
                    t_map += time.perf_counter() - t0
                else:
                    t_host += time.perf_counter() - t0
        timestamps.append(frame.timestamp)
        tracked.append(_inv(pose_cw))
        infos.append(info_d)
        if on_frame is not None:
            on_frame(i, info_d)
        if on_view is not None:
            on_view(FrameView(i, frame, fd, tracked[-1], info_d, state, cam))
        if pbar is not None:
            el = time.perf_counter() - t_start
            pbar.set_postfix(fps=f"{(i + 1) / el:.2f}", kf=len(mapper.kf_frames), gauss=G.num_active(state.gmap))
            pbar.update(1)
    if pbar is not None:
        pbar.close()
    if state is None:
        raise SlamError("no frames")
    if cfg.final_refine_iters > 0:
        t0 = time.perf_counter()
        state, _ = refine_step(state, cfg.final_refine_iters, cam, cfg)
        jax.block_until_ready(state)
        t_map += time.perf_counter() - t0
    jax.block_until_ready(state)
    wall = time.perf_counter() - t_start
    tracked = np.stack(tracked)
    poses = tracked.copy()
    kf_poses = np.asarray(state.kfs.poses, np.float64)
    for slot, fi in enumerate(mapper.kf_frames):
        poses[fi] = _inv(kf_poses[slot])
    n = len(timestamps)
    stats = {
        "frames": n, "wall_s": wall, "fps": n / wall, "keyframes": len(mapper.kf_frames),
        "gaussians": G.num_active(state.gmap), "capacity": state.gmap.capacity, "grow_events": mapper.n_grow,
        "densified": mapper.densified,
        "time_track_s": t_track, "time_map_s": t_map, "time_host_s": t_host, "time_depth_s": t_depth,
        "mean_track_iters": n_track_iters / max(n - 1, 1), "diverged_frames": len(diverged),
    }
    return SlamResult(np.asarray(timestamps), poses, tracked, list(mapper.kf_frames), state.gmap, cam, state,
                      diverged, stats, infos)
