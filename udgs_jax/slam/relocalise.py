"""Tracking health and relocalisation against the keyframes.

A frame's tracking is checked twice: the optimiser's own test (finite pose, loss below
``max_track_loss``, orthonormal rotation) and the *agreement* of the map rendered at the
tracked pose with the frame: the fraction of the frame's valid pixels that the render
covers (opacity > 0.5) with a colour within ``agree_color`` (mean absolute error per
channel, after the exposure) and, where the frame has depth, an expected depth within
``agree_depth`` of it (relative). A camera that is somewhere else (a cut in the video, a
segment of another scene, a kidnapped camera) fails the second test even when the
optimiser converged to some pose with a moderate loss.

When a frame fails, it is relocalised (ORB-SLAM's idea, with renders instead of
features): the map is rendered at every keyframe's pose and at the last good pose, the
``reloc_candidates`` best by agreement are tracked again from there (zero velocity), and
the best re-tracked pose that passes both tests is taken ('relocalised'). If none passes,
the frame is 'lost': it gets no pose, the map is not touched, and the next frame starts
from the last good pose.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax.geometry import Camera
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.state import FrameData, SlamState
from udgs_jax.slam.tracking import TrackInfo, render_view, track_step


def agreement(color: np.ndarray, alpha: np.ndarray, depth_render: np.ndarray, fd: FrameData, exposure,
              cfg: SlamConfig) -> float:
    """Fraction of ``fd``'s valid pixels that a render (``color [H, W, 3]``, ``alpha [H, W]``,
    ``depth_render [H, W]`` = D_hat) explains: covered, colour and (where known) depth close."""
    a = np.asarray(alpha, np.float32)
    ex = np.asarray(exposure, np.float32)
    img = np.exp(ex[0]) * np.asarray(color, np.float32) + ex[1]
    rgb = np.asarray(fd.rgb, np.float32)
    valid = np.asarray(fd.rgb_valid, bool)
    ok = valid & (a > 0.5) & (np.abs(img - rgb).mean(-1) < cfg.agree_color)
    dv = np.asarray(fd.depth_valid, bool)
    d = np.asarray(fd.depth, np.float32)
    d_exp = np.asarray(depth_render, np.float32) / np.maximum(a, 1e-6)
    ok &= ~dv | (np.abs(d_exp - d) < cfg.agree_depth * np.maximum(d, 1e-6))
    return float(ok.sum() / max(valid.sum(), 1))


def tracked_agreement(info: TrackInfo, fd: FrameData, exposure, cfg: SlamConfig) -> float:
    """:func:`agreement` of the render that tracking made at its pose (with the depth it used)."""
    return agreement(info.color_render, info.alpha, info.depth_render, fd.replace(depth=info.depth), exposure, cfg)


class Relocalisation(NamedTuple):
    """ok: a candidate passed; state / info: its re-tracked state and TrackInfo (host
    arrays); agreement: its agreement; candidates: ``[(source, agreement before
    re-tracking, after)]`` of the candidates tried (source: keyframe slot, or -1 for the
    last good pose)."""

    ok: bool
    state: SlamState
    info: TrackInfo
    agreement: float
    candidates: list


def relocalise(prev: SlamState, fd: FrameData, cam: Camera, cfg: SlamConfig, n_keyframes: int,
               passes) -> Relocalisation:
    """Relocalise the frame ``fd`` from the state before it (``prev``). ``passes(info) ->
    (ok, agreement)`` is the session's tracking check."""
    if cfg.reloc_candidates <= 0:
        return Relocalisation(False, prev, None, 0.0, [])
    poses = [np.asarray(prev.pose)] + [np.asarray(p) for p in np.asarray(prev.kfs.poses[:n_keyframes])]
    sources = [-1] + list(range(n_keyframes))
    scores = []
    for T in poses:
        o = render_view(prev.gmap, jnp.asarray(T, jnp.float32), cam)
        scores.append(agreement(o.color, o.alpha, o.depth, fd, prev.exposure, cfg))
    order = np.argsort(-np.asarray(scores), kind="stable")[: max(cfg.reloc_candidates, 0)]
    best = None
    tried = []
    for j in order:
        start = prev.replace(pose=jnp.asarray(poses[j], jnp.float32), velocity=jnp.eye(4, dtype=jnp.float32))
        st, info = track_step(start, fd, cam, cfg)
        info = jax.device_get(info)
        ok, agree = passes(info, st)
        tried.append([int(sources[j]), float(scores[j]), float(agree)])
        if ok and (best is None or agree > best[2]):
            best = (st, info, agree)
    if best is None:
        return Relocalisation(False, prev, None, 0.0, tried)
    st, info, agree = best
    # the motion before the cut says nothing about the motion after it
    return Relocalisation(True, st.replace(velocity=jnp.eye(4, dtype=jnp.float32)), info, agree, tried)
