"""``map_step``: jitted mapping iterations over the keyframe window (paper Eq. 11).

Each call runs ``n_iters`` (traced: one compilation for every count) Adam iterations. The
optimisation window is ``W = W_k u W_r``: the local window plus ``n_random_past`` random
past keyframes drawn once per call. Each iteration renders ``map_views_per_iter`` views of
``W`` (the newest keyframe always, with ``map_latest_view``, the rest sampled uniformly with
replacement), a stochastic estimate of the sum of Eq. 11 that keeps the per-iteration cost
fixed on a CPU. The loss is Eq. 10 plus the isotropy regulariser. Gaussians get
per-group learning rates (``optax.partition``); the window's keyframe poses (except the
oldest, fixed for gauge) and exposures are refined too, as tangents folded into the poses
at the end of the call. With ``map_rolling_shutter`` each keyframe is rendered as its
rolling-shutter camera saw it (:func:`shutter_twist`: every Gaussian at the pose of its row).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import optax

from udgs_jax.gaussians import activate
from udgs_jax.geometry import Camera, se3_exp
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.losses import isotropy_loss, mapping_loss
from udgs_jax.slam.state import SlamState, gauss_optimizer, kf_optimizer, kf_params
from udgs_jax.splatting import render


def shutter_twist(kfs, k, cfg: SlamConfig):
    """``render``'s ``rs_twist`` for keyframe ``k`` ([6]: the readout times its motion), or
    None for a global-shutter map (``map_rolling_shutter`` off or no readout)."""
    return None if cfg.map_readout == 0 else cfg.map_readout * kfs.motion[k]


def window_sets(state: SlamState, key, n_random_past: int):
    """``(views [W + R] int32 (-1 empty), pose_mask [K] bool)`` for one mapping call."""
    kfs = state.kfs
    K = kfs.capacity
    win = state.window
    in_win = jnp.zeros((K,), bool).at[jnp.where(win >= 0, win, K)].set(True, mode="drop")
    views = win
    if n_random_past > 0:
        past = kfs.used & ~in_win
        gumbel = jax.random.gumbel(key, (K,))
        score = jnp.where(past, gumbel, -jnp.inf)
        top_s, top_i = jax.lax.top_k(score, min(n_random_past, K))
        views = jnp.concatenate([win, jnp.where(jnp.isfinite(top_s), top_i, -1).astype(jnp.int32)])
    # gauge: the oldest keyframe of the window stays fixed
    fi = jnp.where(in_win, kfs.frame_index, jnp.iinfo(jnp.int32).max)
    oldest = jnp.argmin(fi)
    pose_mask = in_win & (jnp.arange(K) != oldest)
    return views, pose_mask, in_win


@functools.partial(jax.jit, static_argnames=("cam", "cfg"))
def map_step(state: SlamState, n_iters, cam: Camera, cfg: SlamConfig, closing=False) -> tuple[SlamState, jnp.ndarray]:
    """Run ``n_iters`` mapping iterations; returns ``(state, last loss)``.

    ``closing`` (traced bool): the closing refinement instead (:func:`refine_step`). Both
    are one compiled program, the differences (which views, which poses move, the
    keyframe optimiser's fresh state and decaying rate) selected at run time: a second
    program cost about 4 s of compilation per run (experiments/results/speed.md).
    """
    closing = jnp.asarray(closing, bool)
    key, k_win, k_it = jax.random.split(state.key, 3)
    kfs = state.kfs
    K = kfs.capacity
    views, pose_mask, in_win = window_sets(state, k_win, cfg.n_random_past)
    if not cfg.optimize_kf_poses:
        pose_mask = jnp.zeros_like(pose_mask)
    # the closing refinement: views drawn from all keyframes; with final_refine_poses every
    # pose but the first (gauge) moves, from a fresh optimiser state at a decaying rate
    L = max(K, views.shape[0])
    pad = lambda v: jnp.full((L,), -1, jnp.int32).at[:v.shape[0]].set(v)  # noqa: E731  (-1: no view)
    all_views = jnp.where(kfs.used, jnp.arange(K, dtype=jnp.int32), -1)
    first = jnp.argmin(jnp.where(kfs.used, kfs.frame_index, jnp.iinfo(jnp.int32).max))
    bundle = kfs.used & (jnp.arange(K) != first) if cfg.final_refine_poses else jnp.zeros((K,), bool)
    views = jnp.where(closing, pad(all_views), pad(views))
    pose_mask = jnp.where(closing, bundle, pose_mask)
    in_win = in_win & ~closing
    kf_decay = jnp.where(closing & cfg.final_refine_poses, cfg.final_refine_iters, 0)
    if cfg.final_refine_poses:
        fresh = kf_optimizer(cfg).init(kf_params(kfs))
        state = state.replace(kf_opt=jax.tree.map(lambda a, b: jnp.where(closing, a, b), fresh, state.kf_opt))
    state, loss = _iterate(state, n_iters, cam, cfg, key, k_it, views, pose_mask, in_win,
                           cfg.map_latest_view & ~closing, kf_decay)
    if cfg.kf_depth_fuse:
        state = fuse_previous_keyframe(state, cam, cfg, ~closing)
    return state, loss


def fused_depth(out_all, out_other, depth, valid, weight: float, gate: float):
    """The prior ``depth`` [H, W] fused with the map's expected depth.

    ``out_all``: the render of the whole map at the keyframe; ``out_other``: of the
    Gaussians that other keyframes created (its ``alpha`` is their opacity here: how much
    of the map's depth at a pixel rests on other views rather than on this keyframe's own
    prediction). ``w = weight * alpha_other`` where the map is opaque (> 0.5) and the two
    depths agree within ``gate`` (relative; beyond it one of them is wrong about an edge or
    an occlusion, and the prior keeps its pixel); fused ``(D + w D_map) / (1 + w)``.
    Returns ``(fused [H, W], w [H, W])``.
    """
    d_map = out_all.depth / jnp.maximum(out_all.alpha, 1e-6)
    agree = jnp.abs(d_map - depth) < gate * jnp.maximum(depth, 1e-6)
    w = jnp.where(valid & (out_all.alpha > 0.5) & agree, weight * jnp.clip(out_other.alpha, 0.0, 1.0), 0.0)
    return jnp.where(valid, (depth + w * d_map) / (1.0 + w), depth), w


def fuse_previous_keyframe(state: SlamState, cam: Camera, cfg: SlamConfig, enabled=True) -> SlamState:
    """``kf_depth_fuse``: once the keyframe after it has been mapped, keyframe ``latest - 1``
    gets :func:`fused_depth` as its depth target (once; ``kfs.fused`` marks it). By then
    the map around it has been fitted to both keyframes and their window, so its depth
    there is a multi-view estimate, while the raw prediction carries this frame's own
    shape error into every later mapping iteration."""
    kfs = state.kfs
    j = state.latest_kf - 1
    jj = jnp.maximum(j, 0)
    todo = (j >= 0) & ~kfs.fused[jj] & enabled

    def fuse(kfs):
        gs = activate(state.gmap)
        tw = shutter_twist(kfs, jj, cfg)
        out_all = render(*gs, cam, kfs.poses[jj], rs_twist=tw)
        other = state.gmap.active & (state.gmap.kf_id != jj)
        out_other = render(*gs[:4], jnp.where(other, gs[4], jnp.nan), cam, kfs.poses[jj], rs_twist=tw)
        d, _ = fused_depth(out_all, out_other, kfs.depth[jj], kfs.depth_valid[jj], cfg.kf_fuse_weight, cfg.kf_fuse_gate)
        return kfs.replace(depth=kfs.depth.at[jj].set(d), fused=kfs.fused.at[jj].set(True))

    return state.replace(kfs=jax.lax.cond(todo, fuse, lambda k: k, kfs))


def refine_step(state: SlamState, n_iters, cam: Camera, cfg: SlamConfig) -> tuple[SlamState, jnp.ndarray]:
    """Final map refinement: ``n_iters`` iterations over views drawn from *all* keyframes
    (:func:`map_step` with ``closing``: the same compiled program).

    By default only the Gaussians move (poses and exposures stay as mapped), as in MonoGS's
    closing colour refinement; it sharpens the map for rendering after tracking has
    finished. With ``final_refine_poses`` every keyframe pose but the first (gauge) is
    refined with it, from a fresh optimiser state whose rates fall linearly to zero over
    ``final_refine_iters``: a photometric bundle adjustment over the whole map, which can
    take out drift that the local window could not.
    """
    return map_step(state, n_iters, cam, cfg, True)  # positional, as the session passes False: one cache entry


def kf_rate(i, kf_decay):
    """The keyframe optimiser's rate at iteration ``i`` (0-based) as a fraction of its own:
    1, or with ``kf_decay > 0`` falling linearly to 0 over ``kf_decay`` iterations, the
    numbers of ``optax.linear_schedule(1, 0, kf_decay)`` at Adam's step count ``i`` (the
    closing refinement starts from a fresh optimiser state)."""
    return jnp.where(kf_decay > 0, jnp.clip(1.0 - i / jnp.maximum(kf_decay, 1), 0.0, 1.0), 1.0)


def _iterate(state, n_iters, cam, cfg, key, k_it, views, pose_mask, in_win, force_latest, kf_decay):
    """``views [L]`` (-1: none) to draw from; ``pose_mask [K]``: the poses that move;
    ``in_win [K]``: the window (its exposures move, but the oldest's); ``force_latest``
    (bool): the newest keyframe is always the first view; ``kf_decay`` (int): > 0, the
    keyframe optimiser's rates fall linearly to zero over that many iterations (from a
    fresh state, ``optax.linear_schedule``'s numbers; Adam's step is linear in its rate)."""
    view_ok = views >= 0
    kfs = state.kfs
    g = state.gmap
    active = g.active
    gopt, kopt = gauss_optimizer(cfg), kf_optimizer(cfg)
    V = max(1, cfg.map_views_per_iter)

    def loss_fn(gp, kp, picks, offsets):
        gm = activate(g.with_params(gp))
        total = 0.0
        seen = []
        for v in range(V):
            k = picks[v]
            tau = jnp.concatenate([kp["rho"][k], kp["theta"][k]])
            T = se3_exp(tau) @ kfs.poses[k]
            out = render(*gm, cam, T, means2d_offset=offsets[v], rs_twist=shutter_twist(kfs, k, cfg))
            rgb = kfs.rgb[k].astype(jnp.float32) / 255.0
            total = total + mapping_loss(out, rgb, kfs.depth[k], kfs.depth_valid[k], kfs.rgb_valid[k],
                                         kp["exposure"][k], cfg.lambda_color, cfg.map_alpha_depth,
                                         cfg.map_coverage_weight, cfg.map_ssim_weight, cfg.geo_kernel,
                                         cfg.geo_kernel_scale)
            seen.append(out.visible)
        iso = isotropy_loss(gp["log_scales"], active)
        return total / V + cfg.isotropy_weight * iso, jnp.stack(seen)

    grad_fn = jax.value_and_grad(loss_fn, argnums=(0, 1, 3), has_aux=True)
    C = g.capacity
    # 3DGS measures the view-space gradient w.r.t. NDC coordinates: pixels times (W/2, H/2)
    ndc = jnp.array([0.5 * cam.width, 0.5 * cam.height], jnp.float32)
    logits = jnp.where(view_ok, 0.0, -jnp.inf)
    latest = jnp.where(state.latest_kf >= 0, state.latest_kf, 0)
    m_act = active.astype(jnp.float32)
    m_pose = pose_mask.astype(jnp.float32)[:, None]
    m_exp = (in_win & (jnp.arange(in_win.shape[0]) != jnp.argmin(jnp.where(in_win, kfs.frame_index, jnp.iinfo(jnp.int32).max)))).astype(jnp.float32)[:, None]

    def body(i, c):
        gp, kp, go, ko, _, gsum, gcnt = c
        ki = jax.random.fold_in(k_it, i)
        picks = views[jax.random.categorical(ki, logits, shape=(V,))]
        picks = picks.at[0].set(jnp.where(force_latest, latest, picks[0]))
        (loss, seen), (gg, kg, go2d) = grad_fn(gp, kp, picks, jnp.zeros((V, C, 2), jnp.float32))
        # per-view gradient of that view's own loss (the total averages V views)
        g2d = jnp.linalg.norm(jnp.where(jnp.isfinite(go2d), go2d, 0.0) * (V * ndc), axis=-1)  # [V, C]
        gsum = gsum + jnp.sum(jnp.where(seen, g2d, 0.0), 0)
        gcnt = gcnt + jnp.sum(seen, 0).astype(jnp.float32)
        # a degenerate Gaussian (e.g. at the camera centre) can give a non-finite gradient:
        # zero it rather than let one NaN poison the map and every later pose
        finite = lambda t: jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), t)
        gg, kg = finite(gg), finite(kg)
        gu, go = gopt.update(gg, go, gp)
        gu = {k: u * (m_act if u.ndim == 1 else m_act[:, None]) for k, u in gu.items()}
        ku, ko = kopt.update(kg, ko, kp)
        rate = kf_rate(i, kf_decay)
        ku = {"rho": ku["rho"] * (rate * m_pose), "theta": ku["theta"] * (rate * m_pose),
              "exposure": ku["exposure"] * (rate * m_exp)}
        gp = optax.apply_updates(gp, gu)
        if cfg.map_project_colors:
            # projected gradient: a colour pushed past [0, 1] would sit where the activation's
            # clip has no gradient and never come back (a stuck white or black sparkle)
            gp = dict(gp, colors=jnp.clip(gp["colors"], 0.0, 1.0))
        return gp, optax.apply_updates(kp, ku), go, ko, loss, gsum, gcnt

    c0 = (g.params(), kf_params(kfs), state.gauss_opt, state.kf_opt, jnp.asarray(0.0, jnp.float32),
          g.grad2d_sum, g.grad2d_count)
    gp, kp, go, ko, loss, gsum, gcnt = jax.lax.fori_loop(0, n_iters, body, c0)
    tau = jnp.concatenate([kp["rho"], kp["theta"]], -1)
    from udgs_jax.slam.tracking import orthonormalize

    poses = orthonormalize(se3_exp(tau) @ kfs.poses)
    new_state = state.replace(
        gmap=g.with_params(gp).replace(grad2d_sum=gsum, grad2d_count=gcnt),
        kfs=kfs.replace(poses=poses, exposure=kp["exposure"]),
        gauss_opt=go,
        kf_opt=ko,
        key=key,
    )
    return new_state, loss
