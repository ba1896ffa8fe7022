"""``track_step``: the whole per-frame pose optimisation in one compiled call.

Adam on the pose tangent ``tau = [rho, theta]`` (``T_cw = Exp(tau) T_init``) and on the
per-frame affine exposure, inside a ``lax.while_loop`` that stops early when the tangent
update is small; started from the constant-velocity prediction. Optionally (``track_scale``
< 1) the renders of the loop are made at a reduced resolution (block-averaged targets, a
matching camera); the final render that decides visibility is always at full resolution.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from udgs_jax.gaussians import activate
from udgs_jax.geometry import Camera, make_pose, pose_inverse, quat_to_rotmat, retract, rotmat_to_quat
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.losses import rgb_gradient_mask, tracking_loss
from udgs_jax.slam.state import FrameData, SlamState
from udgs_jax.splatting import render


class TrackInfo(NamedTuple):
    """What ``track_step`` reports (device arrays).

    pose: [4, 4] tracked T_cw; loss: final tracking loss; iters: iterations run;
    ok: pose and loss finite and loss below ``max_track_loss``; visible: [C] bool
    Gaussians blended into the frame at the tracked pose; alpha, depth_render: [H, W]
    full-resolution render at the tracked pose; depth: [H, W] the depth used (after the
    optional alignment); depth_scale, depth_shift: the alignment applied (1, 0 if none).
    """

    pose: jnp.ndarray
    loss: jnp.ndarray
    iters: jnp.ndarray
    ok: jnp.ndarray
    visible: jnp.ndarray
    alpha: jnp.ndarray
    depth_render: jnp.ndarray
    color_render: jnp.ndarray
    depth: jnp.ndarray
    depth_scale: jnp.ndarray
    depth_shift: jnp.ndarray


def block_camera(cam: Camera, f: int) -> Camera:
    """Intrinsics of the image block-averaged by an integer factor ``f`` (pixel centres)."""
    if f == 1:
        return cam
    return cam.resized(cam.width // f, cam.height // f)


def _blocks(x: jnp.ndarray, f: int) -> jnp.ndarray:
    H, W = x.shape[0] // f * f, x.shape[1] // f * f
    x = x[:H, :W]
    return x.reshape(H // f, f, W // f, f, *x.shape[2:]).mean(axis=(1, 3))


def downsample(frame: FrameData, f: int) -> FrameData:
    """Block-average by ``f``: colour averaged, depth averaged over fully valid blocks."""
    if f == 1:
        return frame
    rv = _blocks(frame.rgb_valid.astype(jnp.float32), f) > 0.999
    dv = _blocks(frame.depth_valid.astype(jnp.float32), f) > 0.999
    d = _blocks(jnp.where(frame.depth_valid, frame.depth, 0.0), f)
    return FrameData(rgb=_blocks(frame.rgb, f), depth=d, depth_valid=dv, rgb_valid=rv)


def align_depth(out, depth, valid, mode: str, alpha_min: float = 0.95):
    """Robust scale (and shift) mapping ``depth`` onto the map's expected depth.

    scale: median of ``D_map / D`` over pixels with opacity > ``alpha_min``; scale_shift:
    then a least-squares affine fit on the pixels within 10 % of the scaled depth. Falls
    back to (1, 0) with fewer than 100 usable pixels.
    """
    d_map = out.depth / jnp.maximum(out.alpha, 1e-6)
    m = valid & (out.alpha > alpha_min) & (depth > 0)
    n = m.sum()
    ratio = jnp.where(m, d_map / jnp.maximum(depth, 1e-6), jnp.nan)
    s = jnp.nanmedian(ratio)
    s = jnp.where((n >= 100) & jnp.isfinite(s), s, 1.0)
    sh = jnp.asarray(0.0, depth.dtype)
    if mode == "scale_shift":
        inl = m & (jnp.abs(s * depth - d_map) < 0.1 * d_map)
        w = inl.astype(depth.dtype)
        nw = jnp.maximum(w.sum(), 1.0)
        mx, my = (w * depth).sum() / nw, (w * d_map).sum() / nw
        cov = (w * (depth - mx) * (d_map - my)).sum()
        var = (w * (depth - mx) ** 2).sum()
        a = cov / jnp.maximum(var, 1e-12)
        good = (w.sum() >= 100) & (a > 0.5 * s) & (a < 2.0 * s)
        s2, sh2 = a, my - a * mx
        s, sh = jnp.where(good, s2, s), jnp.where(good, sh2, 0.0)
    return s, sh


def orthonormalize(T: jnp.ndarray) -> jnp.ndarray:
    """Project the rotation of ``T`` back onto SO(3) (float32 products drift off it)."""
    return make_pose(quat_to_rotmat(rotmat_to_quat(T[..., :3, :3])), T[..., :3, 3])


@functools.partial(jax.jit, static_argnames=("cam", "cfg"))
def track_step(state: SlamState, frame: FrameData, cam: Camera, cfg: SlamConfig) -> tuple[SlamState, TrackInfo]:
    """Track one frame against the map; returns the new state and :class:`TrackInfo`.

    Updates the pose, velocity, exposure, the frame counter and the Gaussians'
    observation counts (``n_obs += visible``).
    """
    g = state.gmap
    gs = activate(g)
    T_prev = state.pose
    T_init = state.velocity @ T_prev if cfg.const_velocity else T_prev

    depth = frame.depth
    s = jnp.asarray(1.0, jnp.float32)
    sh = jnp.asarray(0.0, jnp.float32)
    if cfg.align_depth != "none":
        out0 = render(*gs, cam, T_init)
        s, sh = align_depth(out0, depth, frame.depth_valid, cfg.align_depth)
        depth = jnp.where(frame.depth_valid, s * depth + sh, 0.0)
    frame = frame.replace(depth=depth)

    f = int(round(1.0 / cfg.track_scale))
    cam_t = block_camera(cam, f)
    fr = downsample(frame, f)
    rgb_mask = rgb_gradient_mask(fr.rgb, fr.rgb_valid, cfg.rgb_grad_mult)

    def loss_fn(p):
        T = retract(p["tau"], T_init)
        out = render(*gs, cam_t, T)
        return tracking_loss(out, fr.rgb, fr.depth, fr.depth_valid, rgb_mask, p["exposure"],
                             cfg.lambda_color, cfg.track_alpha_depth)

    lr = {"tau": jnp.array([cfg.track_lr_trans] * 3 + [cfg.track_lr_rot] * 3, jnp.float32),
          "exposure": jnp.full((2,), cfg.track_lr_exposure, jnp.float32)}
    opt = optax.scale_by_adam()
    p0 = {"tau": jnp.zeros((6,), jnp.float32), "exposure": state.exposure}
    grad_fn = jax.value_and_grad(loss_fn)

    def cond(c):
        i, _, _, unorm, _ = c
        return (i < cfg.track_iters) & ((i < cfg.track_min_iters) | (unorm >= cfg.track_stop_eps))

    def body(c):
        i, p, o, _, _ = c
        loss, gr = grad_fn(p)
        gr = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), gr)
        u, o = opt.update(gr, o, p)
        u = jax.tree.map(lambda a, b: -a * b, u, lr)
        p = optax.apply_updates(p, u)
        return i + 1, p, o, jnp.linalg.norm(u["tau"]), loss

    c0 = (jnp.asarray(0, jnp.int32), p0, opt.init(p0), jnp.asarray(jnp.inf, jnp.float32), jnp.asarray(0.0, jnp.float32))
    iters, p, _, _, loss = jax.lax.while_loop(cond, body, c0)

    T = orthonormalize(retract(p["tau"], T_init))
    out = render(*gs, cam, T)
    visible = out.visible & g.active
    ok = jnp.all(jnp.isfinite(T)) & jnp.isfinite(loss) & (loss < cfg.max_track_loss)
    new_state = state.replace(
        gmap=g.replace(n_obs=g.n_obs + visible.astype(jnp.int32)),
        pose=T,
        velocity=orthonormalize(T @ pose_inverse(orthonormalize(T_prev))),
        exposure=p["exposure"],
        frame=state.frame + 1,
    )
    info = TrackInfo(T, loss, iters, ok, visible, out.alpha, out.depth, out.color, depth, s, sh)
    return new_state, info


@functools.partial(jax.jit, static_argnames=("cam",))
def render_view(gmap, T_cw, cam: Camera):
    """Full render of the map at ``T_cw`` (for evaluation, insertion and debugging)."""
    return render(*activate(gmap), cam, T_cw)
