"""What a new keyframe does to the session (host-side map edits around the jitted steps).

In order, each in one function: with ``kf_depth_mvs`` the keyframe's depth is first
corrected by a multi-view sweep against the previous keyframes (:func:`multiview_depth`);
with ``map_depth_fuse`` the map's surface that it sees takes its depth into a running
mean (:func:`fuse_map_depth`); the keyframe goes into its buffer slot (the buffer doubles
when full), densification where mapping's view-space gradients say the map is
under-reconstructed, seeding where the map
does not explain the frame (the map doubles when full, nothing is dropped), pruning, and
the local window update; with ``kf_depth_mvs`` the keyframe two before it is then swept
again against the two that follow it (:func:`resweep_keyframe`; with ``mvs_reseat`` before
the seeding, and the Gaussians that keyframe seeded follow its corrected depth,
:func:`reseat_gaussians`). Each edit that rewrites
Gaussian slots resets their optimiser moments; a capacity change grows the optimiser
state with it (one re-jit).
"""
from __future__ import annotations

import logging
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.depth import multiview as MV
from udgs_jax.densify import densify
from udgs_jax.geometry import Camera, se3_log
from udgs_jax.seeding import seed_gaussians
from udgs_jax.slam import keyframes as KF
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.host import HostState
from udgs_jax.slam.mapping import shutter_twist
from udgs_jax.slam.state import (
    FrameData, SlamState, empty_keyframes, gauss_optimizer, grow_opt_state, kf_optimizer, kf_params,
)

log = logging.getLogger(__name__)
# one compilation; eagerly, each of its ~30 small ops compiled on its own (measured: +65
# compilations, +8 s of a fr3_teddy run)
se3_log_jit = jax.jit(se3_log)


def add_keyframe(state: SlamState, host: HostState, fd: FrameData, depth: jnp.ndarray, frame_idx: int,
                 T_cw: np.ndarray, visible: Optional[np.ndarray], need: Optional[np.ndarray], cam: Camera,
                 cfg: SlamConfig) -> tuple[SlamState, HostState, dict]:
    """Frame ``frame_idx`` (tracked at ``T_cw``, float64 [4, 4]) becomes the next keyframe.

    depth: float32 [H, W] the depth tracking used; visible: bool [C] Gaussians seen at
    ``T_cw`` (None for the first frame); need: bool [H, W] where to seed (None: everywhere).
    Returns the new state and host and ``{"new", "densified", "pruned"}`` counts.
    """
    slot = host.n_keyframes
    state, grown_kf = store_keyframe(state, slot, fd, depth, T_cw, frame_idx, cam, cfg)
    old_cap = state.gmap.capacity
    n_dens = n_pruned = 0
    grown = 0
    if cfg.densify_grad > 0 and slot > 0:
        state, n_dens, g1 = densify_at_keyframe(state, T_cw, frame_idx, slot, cam, cfg)
        grown += g1
    state, slots, g2 = seed(state, fd, depth, need, T_cw, frame_idx, slot, cam, cfg)
    grown += g2
    depth_np, dvalid = np.asarray(depth), np.asarray(fd.depth_valid)
    med = float(np.median(depth_np[dvalid])) if dvalid.any() else 1.0
    if slot > 0:  # after the insertion: the new Gaussians are young and safe
        state, n_pruned = prune(state, frame_idx, med, cfg)
    if state.gmap.capacity != old_cap:
        log.info("Gaussian capacity %d -> %d at frame %d (re-jit once)", old_cap, state.gmap.capacity, frame_idx)

    vis = np.flatnonzero(np.asarray(visible)[:old_cap]) if visible is not None else np.zeros(0, np.int64)
    host = host.replace(
        kf_frames=host.kf_frames + (int(frame_idx),),
        kf_visible=host.kf_visible + (np.union1d(vis, slots).astype(np.int64),),
        kf_centre=host.kf_centre + (-np.asarray(T_cw)[:3, :3].T @ np.asarray(T_cw)[:3, 3],),
        kf_median_depth=host.kf_median_depth + (med,),
        last_kf_frame=int(frame_idx),
        n_grow=host.n_grow + grown_kf + grown,
        densified=host.densified + n_dens,
    )
    state, host = update_window(state, host, slot, cfg)
    return state, host, {"new": int(len(slots)), "densified": int(n_dens), "pruned": int(n_pruned)}


def sweep_sources(state: SlamState, ref_rgb: jnp.ndarray, prior: jnp.ndarray, valid: jnp.ndarray, T_cw,
                  slots: list[int], cam: Camera, cfg: SlamConfig, keep_scale: bool = False,
                  pending: Optional[tuple] = None) -> tuple[jnp.ndarray, dict]:
    """The prior ``[H, W]`` of a view at ``T_cw`` with its shape corrected by a depth sweep
    against the keyframes ``slots`` at their current poses (:mod:`udgs_jax.depth.multiview`).
    The sources are padded to ``mvs_sources`` slots (the padding masked) so that the sweep
    compiles once. Returns ``(depth, {"mvs_confident", "mvs_correction"})``: the fraction
    of valid pixels the sweep was sure of and the mean |log factor| applied. ``keep_scale``:
    the sweep corrects the prior's shape, not its scale (:func:`keeps_scale`). ``pending``:
    ``(slot, rgb [H, W, 3], T_cw)`` of a keyframe not yet in its buffer slot, to be used
    for that slot."""
    n = cfg.mvs_sources
    slots = list(slots)[:n]
    ok = np.array([j < len(slots) for j in range(n)])
    idx = np.array([slots[j] if j < len(slots) else (slots[0] if slots else 0) for j in range(n)])
    kfs = state.kfs
    src_rgb = kfs.rgb[idx].astype(jnp.float32) / 255.0
    poses = kfs.poses[idx]
    if pending is not None:
        sel = jnp.asarray(idx == pending[0])
        src_rgb = jnp.where(sel[:, None, None, None], jnp.asarray(pending[1], jnp.float32)[None], src_rgb)
        poses = jnp.where(sel[:, None, None], jnp.asarray(pending[2], jnp.float32)[None], poses)
    T_src_ref = poses @ jnp.linalg.inv(jnp.asarray(T_cw, jnp.float32))[None]
    sw = MV.sweep_depth_reduced(ref_rgb, src_rgb, T_src_ref, prior, valid, cam, cfg.mvs_reduce,
                                n_hyp=cfg.mvs_hypotheses, s_max=cfg.mvs_range, src_ok=jnp.asarray(ok))
    out, corr = MV.corrected_prior(prior, valid, sw, sigma=cfg.mvs_sigma * cam.width, keep_scale=keep_scale)
    v, conf, corr = jax.device_get((valid, sw.confident, corr))  # one wait on the device
    nv = max(int(v.sum()), 1)
    stats = {"mvs_confident": float((conf & v).sum() / nv), "mvs_correction": float(np.abs(corr)[v].sum() / nv)}
    return out, stats


def keeps_scale(reliability: float, cfg: SlamConfig) -> bool:
    """Whether the depth sweep keeps the prior's scale (``corrected_prior``'s ``keep_scale``)
    given the prior's reliability at this keyframe (``track_step``'s ``q``): at or above
    ``mvs_keep_scale_q``.

    The sweep's depths have the scale of the tracked poses it triangulates with, whose
    translation runs a few percent short; handed to every keyframe, that scale shrank the
    monocular map by 12 % over fr3_teddy with an exact prior (experiments/results/
    prior_study.md). A reliable prior keeps its own (aligned) scale; an unreliable one
    (FastDepth, whose frame-to-frame scale the damped alignment follows only in part) is
    better served by the sweep's, which agrees with the map around it."""
    return float(reliability) >= cfg.mvs_keep_scale_q


def multiview_depth(state: SlamState, n_keyframes: int, fd: FrameData, depth: jnp.ndarray, T_cw: np.ndarray,
                    cam: Camera, cfg: SlamConfig, keep_scale: bool = False) -> tuple[jnp.ndarray, dict]:
    """``kf_depth_mvs``: the depth a new keyframe takes (its target and seeds): the prior
    ``depth`` swept against the newest ``mvs_sources`` keyframes (:func:`sweep_sources`)."""
    slots = [n_keyframes - 1 - j for j in range(cfg.mvs_sources) if n_keyframes - 1 - j >= 0]
    return sweep_sources(state, fd.rgb, depth, fd.depth_valid, T_cw, slots, cam, cfg, keep_scale)


def resweep_keyframe(state: SlamState, n_keyframes: int, cam: Camera, cfg: SlamConfig,
                     keep_scale: bool = False, pending: Optional[tuple] = None) -> tuple[SlamState, dict]:
    """``kf_depth_mvs``: once two keyframes follow it, keyframe ``n_keyframes - 3`` has its
    depth target swept again, against those two and the one before it. A keyframe's first
    sweep sees only earlier views, and the first two keyframes have too few to be swept at
    all: they keep the prior's shape error, and being the map's scale anchor
    (``align_anchor_kfs``) they would hand it on to every later frame's alignment.
    ``pending``: the newest keyframe, not yet stored (:func:`sweep_sources`)."""
    j = n_keyframes - 3
    if j < 0:
        return state, {}
    kfs = state.kfs
    slots = [j + 1, j + 2] + ([j - 1] if j >= 1 else [])
    d, st = sweep_sources(state, kfs.rgb[j].astype(jnp.float32) / 255.0, kfs.depth[j], kfs.depth_valid[j],
                          kfs.poses[j], slots, cam, cfg, keep_scale, pending)
    if cfg.mvs_reseat and (cfg.mvs_reseat_all or not keep_scale):
        state, st["mvs_reseated"] = reseat_gaussians(state, j, kfs.depth[j], d, cam,
                                                     smooth=cfg.mvs_reseat_sigma * cam.width,
                                                     min_log=cfg.mvs_reseat_min)
    state = state.replace(kfs=state.kfs.replace(depth=state.kfs.depth.at[j].set(d)))
    return state, {f"resweep_{k[4:]}": v for k, v in st.items()}


def _pixels(means: np.ndarray, T_cw: np.ndarray, cam: Camera):
    """Gaussian centres [M, 3] in the camera ``T_cw`` (float64 [4, 4]): ``(pc [M, 3] float64
    camera coordinates, iu, iv [M] int64 nearest pixel (pixel centres at integers), clipped
    into the image, inside [M] bool: in front of the camera and in the image)``."""
    pc = means.astype(np.float64) @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    zs = np.where(z > 1e-6, z, 1.0)
    iu = np.rint(cam.fx * pc[:, 0] / zs + cam.cx).astype(np.int64)
    iv = np.rint(cam.fy * pc[:, 1] / zs + cam.cy).astype(np.int64)
    inside = (z > 1e-6) & (iu >= 0) & (iu < cam.width) & (iv >= 0) & (iv < cam.height)
    return pc, np.clip(iu, 0, cam.width - 1), np.clip(iv, 0, cam.height - 1), inside


def reseat_gaussians(state: SlamState, j: int, d_old: jnp.ndarray, d_new: jnp.ndarray, cam: Camera,
                     smooth: float = 0.0, min_log: float = 0.0, max_factor: float = 2.0) -> tuple[SlamState, int]:
    """The Gaussians keyframe ``j`` seeded follow its depth target from ``d_old`` to
    ``d_new`` (float32 [H, W], 0 where invalid): each centre moves along keyframe ``j``'s
    ray through it by the ratio of the two depths at its pixel, and its size with it, so
    that it covers the same pixels. The resweep corrects a keyframe's depth once later
    views exist; without this its Gaussians, seeded from the uncorrected prior, stay
    where the prior put them (mapping moves them only slowly, and seeding puts new ones in
    front of them), and the first keyframes, the map's scale anchor, keep the prior's
    shape error. ``smooth`` > 0: the log-ratio is first smoothed by normalised convolution
    with a Gaussian of that many pixels, so that the Gaussians follow the correction's low
    frequencies (a network's error is mostly of low frequency) and not the sweep's
    per-pixel noise. A Gaussian whose factor is within ``exp(+-min_log)`` of 1 stays: a
    correction that small is within the sweep's noise. Returns ``(state, number moved)``."""
    g = state.gmap
    active, kf_id, means, log_scales = jax.device_get((g.active, g.kf_id, g.means, g.log_scales))
    idx = np.flatnonzero(active & (kf_id == j))
    if len(idx) == 0:
        return state, 0
    T = np.asarray(state.kfs.poses[j], np.float64)
    pc, iu, iv, inside = _pixels(means[idx], T, cam)
    d0, d1 = np.asarray(d_old, np.float64), np.asarray(d_new, np.float64)
    both = (d0 > 0) & (d1 > 0)
    logr = np.where(both, np.log(np.where(both, d1, 1.0) / np.where(both, d0, 1.0)), 0.0)
    if smooth > 0:
        import cv2

        w = cv2.GaussianBlur(both.astype(np.float64), (0, 0), smooth)
        logr = np.where(both, cv2.GaussianBlur(logr, (0, 0), smooth) / np.maximum(w, 1e-6), 0.0)
    ok = inside & both[iv, iu]
    r = np.clip(np.exp(np.where(ok, logr[iv, iu], 0.0)), 1.0 / max_factor, max_factor)
    moved = ok & (np.abs(np.log(r)) > max(min_log, 1e-4))
    idx, r, pc = idx[moved], r[moved], pc[moved]
    if len(idx) == 0:
        return state, 0
    xw = (pc * r[:, None] - T[:3, 3]) @ T[:3, :3]
    means = means.copy()
    log_scales = log_scales.copy()
    means[idx] = xw.astype(np.float32)
    log_scales[idx] += np.log(r).astype(np.float32)[:, None]
    gmap = g.replace(means=jnp.asarray(means), log_scales=jnp.asarray(log_scales))
    return _edited(state, gmap, idx, False, None), int(len(idx))


def fuse_map_depth(state: SlamState, depth: np.ndarray, valid: np.ndarray, T_cw: np.ndarray, alpha: np.ndarray,
                   depth_render: np.ndarray, cam: Camera, gate: float,
                   front_tol: float = 0.05) -> tuple[SlamState, int]:
    """``map_depth_fuse``: the map's surface seen by a new keyframe (at ``T_cw``, float64
    [4, 4]; ``depth``, ``valid`` [H, W] its depth target; ``alpha``, ``depth_render`` [H, W]
    the map rendered there) takes that keyframe's depth into a running mean.

    A Gaussian counts where it projects inside the image onto a pixel with valid depth and
    an opaque render (alpha > 0.5), its camera depth ``z`` is within ``front_tol`` of the
    rendered depth (it is the visible surface there, not something hidden behind it) and
    the keyframe's depth ``D`` within ``gate`` of ``z`` (beyond it one of them is wrong about
    an edge or an occlusion). It moves along the keyframe's ray by ``exp(r / (n + 1))``,
    ``r = log(D / z)``, ``n`` its ``n_fused``, and its size with it, so
    that it keeps its footprint; ``n_fused`` then counts one more.

    Why: a Gaussian is seeded at one keyframe's prior and mapping moves it by millimetres
    per keyframe (Adam at lr_means), so the map keeps each seeding keyframe's shape error
    (a network's smooth warp of several percent) and the tracker follows it; averaged over
    the keyframes that see the surface, from different image positions and times, the
    errors partly cancel. Returns ``(state, number moved)``."""
    g = state.gmap
    active, means, log_scales, n_fused = jax.device_get((g.active, g.means, g.log_scales, g.n_fused))
    idx = np.flatnonzero(active)
    if len(idx) == 0:
        return state, 0
    T = np.asarray(T_cw, np.float64)
    pc, iu, iv, inside = _pixels(means[idx], T, cam)
    z = pc[:, 2]
    zs = np.where(inside, z, 1.0)
    a = np.asarray(alpha, np.float64)[iv, iu]
    d_map = np.asarray(depth_render, np.float64)[iv, iu] / np.maximum(a, 1e-6)
    d = np.asarray(depth, np.float64)[iv, iu]
    ok = inside & np.asarray(valid)[iv, iu] & (d > 0) & (a > 0.5) & (np.abs(z - d_map) < front_tol * d_map)
    r = np.log(np.where(ok, d, 1.0) / zs)
    ok &= np.abs(r) < np.log1p(gate)
    idx, r, pc = idx[ok], r[ok], pc[ok]
    if len(idx) == 0:
        return state, 0
    n = np.maximum(n_fused[idx], 1).astype(np.float64)
    step = r / (n + 1.0)
    xw = (pc * np.exp(step)[:, None] - T[:3, 3]) @ T[:3, :3]
    means, log_scales, n_fused = means.copy(), log_scales.copy(), n_fused.copy()
    means[idx] = xw.astype(np.float32)
    log_scales[idx] += step.astype(np.float32)[:, None]
    n_fused[idx] = np.maximum(n_fused[idx], 1) + 1
    gmap = g.replace(means=jnp.asarray(means), log_scales=jnp.asarray(log_scales), n_fused=jnp.asarray(n_fused))
    return _edited(state, gmap, idx, False, None), int(len(idx))


def store_keyframe(state: SlamState, slot: int, fd: FrameData, depth: jnp.ndarray, T_cw: np.ndarray, frame_idx: int,
                   cam: Camera, cfg: SlamConfig) -> tuple[SlamState, int]:
    """Write the keyframe into buffer ``slot`` (doubling the buffer when full); returns
    ``(state, 1 if the buffer grew else 0)``."""
    kfs = state.kfs
    grown = 0
    if slot >= kfs.capacity:
        old = kfs.capacity
        kfs = jax.tree.map(lambda a, b: jnp.concatenate([a, b], 0), kfs, empty_keyframes(old, cam))
        state = state.replace(kfs=kfs, kf_opt=grow_opt_state(kf_optimizer(cfg), state.kf_opt, kf_params(kfs)))
        log.info("keyframe buffer full: capacity %d -> %d", old, kfs.capacity)
        grown = 1
    kfs = kfs.replace(
        poses=kfs.poses.at[slot].set(jnp.asarray(T_cw, jnp.float32)),
        rgb=kfs.rgb.at[slot].set(jnp.round(fd.rgb * 255.0).astype(jnp.uint8)),
        depth=kfs.depth.at[slot].set(depth),
        depth_valid=kfs.depth_valid.at[slot].set(fd.depth_valid),
        rgb_valid=kfs.rgb_valid.at[slot].set(fd.rgb_valid),
        exposure=kfs.exposure.at[slot].set(state.exposure),
        used=kfs.used.at[slot].set(True),
        frame_index=kfs.frame_index.at[slot].set(frame_idx),
        motion=kfs.motion.at[slot].set(se3_log_jit(state.velocity)),
    )
    return state.replace(kfs=kfs, latest_kf=jnp.asarray(slot, jnp.int32)), grown


def _edited(state: SlamState, gmap: G.GaussianMap, slots: np.ndarray, grown: bool, cfg: SlamConfig) -> SlamState:
    """``state`` with an edited map: the optimiser state follows a capacity change and
    forgets the moments of the rewritten ``slots``."""
    gopt = state.gauss_opt
    if grown:
        gopt = grow_opt_state(gauss_optimizer(cfg), gopt, gmap.params())
    return state.replace(gmap=gmap, gauss_opt=reset_slots(gopt, gmap.capacity, slots))


def reset_slots(tree, capacity: int, slots: np.ndarray):
    """Zero the rows ``slots`` of the leaves of ``tree`` whose leading dim is ``capacity``.

    Through a [capacity] mask, not a scatter at ``slots``: an eager scatter compiles once
    per distinct number of indices, i.e. at nearly every keyframe (measured: ~1 s and
    +12.7 MB of resident memory per new length, so a long run's memory grew without bound;
    see experiments/results/reliability.md). The values are those of
    :func:`udgs_jax.gaussians.reset_rows`."""
    mask = np.zeros((capacity,), bool)
    mask[np.asarray(slots, np.int64)] = True
    m = jnp.asarray(mask)

    def f(x):
        if hasattr(x, "shape") and x.ndim >= 1 and x.shape[0] == capacity:
            return jnp.where(m.reshape((capacity,) + (1,) * (x.ndim - 1)), jnp.zeros((), x.dtype), x)
        return x

    return jax.tree.map(f, tree)


def densify_at_keyframe(state: SlamState, T_cw: np.ndarray, frame_idx: int, slot: int, cam: Camera,
                        cfg: SlamConfig) -> tuple[SlamState, int, int]:
    """3DGS clone/split on the gradient statistics accumulated since the previous keyframe
    (seeded by ``(seed, frame)``: deterministic and the same after a resume)."""
    gmap, dinfo, grown = densify(
        state.gmap, cam, T_cw, np.random.default_rng((cfg.seed, frame_idx)), grad_thresh=cfg.densify_grad,
        split_px=cfg.densify_split_px, max_new=cfg.densify_max_new, kf_id=slot, frame=frame_idx,
        growth=cfg.capacity_growth,
    )
    return _edited(state, gmap, dinfo.slots, grown, cfg), dinfo.cloned + dinfo.split, int(grown)


def keyframe_twist(state: SlamState, slot: int, cfg: SlamConfig) -> Optional[np.ndarray]:
    """The stored keyframe's rolling-shutter twist (``mapping.shutter_twist``) on the host."""
    tw = shutter_twist(state.kfs, slot, cfg)
    return None if tw is None else np.asarray(tw, np.float64)


def seed(state: SlamState, fd: FrameData, depth: jnp.ndarray, need: Optional[np.ndarray], T_cw: np.ndarray,
         frame_idx: int, slot: int, cam: Camera, cfg: SlamConfig) -> tuple[SlamState, np.ndarray, int]:
    """New Gaussians from the keyframe where ``need`` says the map does not explain it;
    returns ``(state, their slots, 1 if the map grew else 0)``."""
    new = seed_gaussians(
        np.asarray(fd.rgb), np.asarray(depth), np.asarray(fd.depth_valid), cam, T_cw, need=need,
        rgb_valid=np.asarray(fd.rgb_valid), cell_max=cfg.insert_cell_max, cell_min=cfg.insert_cell_min,
        color_tol=cfg.insert_color_tol, depth_tol=cfg.insert_depth_tol, scale_mult=cfg.init_scale_mult,
        opacity=cfg.init_opacity, fill_holes=cfg.insert_fill_holes, rs_twist=keyframe_twist(state, slot, cfg),
    )
    gmap, slots, grown = G.insert(state.gmap, new, slot, frame_idx, growth=cfg.capacity_growth)
    return _edited(state, gmap, slots, grown, cfg), slots, int(grown)


def prune(state: SlamState, frame_idx: int, median_depth: float, cfg: SlamConfig) -> tuple[SlamState, int]:
    """Remove unstable, transparent and huge Gaussians (:func:`udgs_jax.gaussians.prune_mask`)."""
    pm = G.prune_mask(state.gmap, frame_idx, min_obs=cfg.prune_min_obs, age=cfg.prune_age,
                      min_opacity=cfg.prune_opacity, max_scale=cfg.prune_max_scale * median_depth)
    return state.replace(gmap=G.remove(state.gmap, pm)), int(pm.sum())


def update_window(state: SlamState, host: HostState, slot: int, cfg: SlamConfig) -> tuple[SlamState, HostState]:
    """The new keyframe enters the local window (MonoGS's rule, :func:`keyframes.update_window`)."""
    window, _ = KF.update_window(list(host.window), slot, dict(enumerate(host.kf_visible)),
                                 dict(enumerate(host.kf_centre)), cfg.window_size, cfg.window_overlap_drop)
    win = np.full((cfg.window_size,), -1, np.int32)
    win[: len(window)] = window
    return state.replace(window=jnp.asarray(win)), host.replace(window=tuple(int(k) for k in window))
