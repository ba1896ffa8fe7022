"""Gauss-Newton / Levenberg-Marquardt tracking (udgs_jax.slam.tracking, track_method 'gn').

The box room of tests/test_slam.py is rendered from a known pose and tracked against the
exact map (the scene's own Gaussians) from perturbed starts. The normal equations are held
to a dense ``jacrev`` Jacobian of the residual function on a tiny float64 scene, the
written-out projection tangents to autodiff through ``project``. One tracking
configuration (one compilation of ``track_step``) serves the convergence, exposure and
compile-once tests; plain least squares (a huge Huber threshold) is the second.
"""
from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax import gaussians as G
from udgs_jax.geometry import retract, se3_exp, so3_log
from udgs_jax.slam import SlamConfig, init_state, prepare_frame, track_step
from udgs_jax.slam.losses import (cauchy_cost, huber_cost, rgb_gradient_mask, robust_cost, robust_weights,
                                  tracking_loss, tracking_residuals)
from udgs_jax.slam.tracking import gn_system, huber_thresholds, linearize_pose, lm_step
from udgs_jax.splatting import render
from udgs_jax.splatting.projection import project, project_pose_tangents

sys.path.insert(0, str(Path(__file__).parent))
from test_render_jvp import CAM as TINY_CAM  # noqa: E402
from test_render_jvp import pose as tiny_pose  # noqa: E402
from test_render_jvp import random_scene  # noqa: E402
from test_slam import CAM, _scene, synthetic_frames  # noqa: E402

GN = SlamConfig(progress=False, depth_filter=False, lambda_color=0.3, track_method="gn", const_velocity=False,
                track_scale=1.0)
LSQ = GN.replace(track_huber=1e6)  # thresholds far beyond every residual: plain least squares


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def room():
    """(exact map, frame 1 of the synthetic sequence, its true T_cw)."""
    sc = _scene(0)
    o = sc["opacities"]
    new = dict(means=sc["means"], log_scales=np.log(sc["scales"]), quats=sc["quats"], colors=sc["colors"],
               opacity_logits=np.log(o / (1 - o)).astype(np.float32))
    gmap, _, _ = G.insert(G.empty_map(16384), new, 0, 0)
    frame = synthetic_frames(2)[1]
    return gmap, frame, np.linalg.inv(frame.pose_c2w)


def _perturb(T, tau):
    return np.asarray(se3_exp(jnp.asarray(tau, jnp.float32)), np.float64) @ T


def _track(room, tau0, cfg=GN, frame=None, exposure0=(0.0, 0.0)):
    gmap, f, T_true = room
    f = f if frame is None else frame
    st = init_state(CAM, cfg, _perturb(T_true, tau0)).replace(gmap=gmap, exposure=jnp.asarray(exposure0, jnp.float32))
    st2, info = track_step(st, prepare_frame(f, f.depth, cfg), CAM, cfg)
    E = np.asarray(info.pose, np.float64) @ np.linalg.inv(T_true)  # T_est = E T_true
    # camera-centre error (m) and rotation error (rad)
    c_err = np.linalg.norm(np.linalg.inv(np.asarray(info.pose, np.float64))[:3, 3] - f.pose_c2w[:3, 3])
    r_err = float(np.linalg.norm(so3_log(jnp.asarray(E[:3, :3]))))
    return c_err, r_err, info, st2


SMALL = [0.003, -0.002, 0.004, 0.002, -0.003, 0.001]  # 5 mm, 0.2 deg
LARGE = [0.03, -0.02, 0.02, 0.01, -0.015, 0.01]  # 4 cm, 1.2 deg


@pytest.mark.parametrize("tau0", [SMALL, LARGE], ids=["small", "large"])
def test_gn_converges_to_true_pose(room, tau0):
    c_err, r_err, info, _ = _track(room, tau0)
    assert int(info.iters) <= GN.track_gn_iters
    assert c_err < 5e-4, f"{c_err * 1e3:.3f} mm after {int(info.iters)} linearisations"
    assert r_err < np.radians(0.02)
    assert bool(info.ok)


def test_exposure_recovered(room):
    gmap, f, T_true = room
    a, b = 0.1, -0.03
    rgb = np.clip(np.exp(a) * f.rgb / 255.0 + b, 0, 1)
    f2 = type(f)(f.index, f.timestamp, (rgb * 255).round().astype(np.uint8), f.depth, f.pose_c2w, f.valid_mask,
                 f.camera)
    c_err, r_err, info, st = _track(room, SMALL, frame=f2, cfg=GN.replace(track_gn_exposure=True))
    np.testing.assert_allclose(np.asarray(st.exposure), [a, b], atol=5e-3)
    assert c_err < 5e-4
    # held (the default), it stays where it was
    _, _, _, st = _track(room, SMALL, frame=f2, exposure0=(0.02, -0.01))
    np.testing.assert_array_equal(np.asarray(st.exposure), np.asarray([0.02, -0.01], np.float32))


def test_compiles_once(room):
    _track(room, SMALL)
    n = track_step._cache_size()
    frames = synthetic_frames(3)
    _track((room[0], frames[2], np.linalg.inv(frames[2].pose_c2w)), LARGE)
    _track(room, [0.0] * 6)
    assert track_step._cache_size() == n


def test_huber_resists_an_outlier_patch(room):
    """An occluder that the map does not have (a bright patch 0.5 m in front of the wall)
    barely moves the robust solution; least squares follows it."""
    gmap, f, T_true = room
    rgb, depth = f.rgb.copy(), f.depth.copy()
    rgb[8:26, 50:70] = 250
    depth[8:26, 50:70] = np.maximum(depth[8:26, 50:70] - 0.5, 0.3)
    f2 = type(f)(f.index, f.timestamp, rgb, depth, f.pose_c2w, f.valid_mask, f.camera)
    c_rob, r_rob, _, _ = _track(room, SMALL, frame=f2)
    c_lsq, r_lsq, _, _ = _track(room, SMALL, frame=f2, cfg=LSQ)
    c_clean, _, _, _ = _track(room, SMALL, cfg=LSQ)
    assert c_clean < 5e-4  # least squares itself converges on clean data
    assert c_rob < 1e-3, f"robust {c_rob * 1e3:.2f} mm"
    assert c_lsq > 3 * c_rob and c_lsq > 2e-3, f"least squares {c_lsq * 1e3:.2f} mm vs robust {c_rob * 1e3:.2f} mm"


@pytest.mark.parametrize("method", ["gn", "adam"])
def test_track_lambda_color_one_ignores_depth(room, method):
    """track_lambda_color 1: the pose comes from colour alone (a depth prior scaled by 1.3
    gives the same pose), while with the shared lambda the wrong scale moves it."""
    gmap, f, T_true = room
    f2 = type(f)(f.index, f.timestamp, f.rgb, f.depth * 1.3, f.pose_c2w, f.valid_mask, f.camera)
    cfg = GN.replace(track_method=method, track_iters=15)
    colour_only = cfg.replace(track_lambda_color=1.0)
    assert colour_only.lambda_track == 1.0 and cfg.lambda_track == cfg.lambda_color
    poses = {(c is colour_only, d): np.asarray(_track(room, SMALL, cfg=c, frame=fr)[2].pose)
             for c in (cfg, colour_only) for d, fr in (("true", f), ("scaled", f2))}
    np.testing.assert_allclose(poses[(True, "true")], poses[(True, "scaled")], atol=1e-6)
    assert np.abs(poses[(False, "true")] - poses[(False, "scaled")]).max() > 1e-3
    with pytest.raises(ValueError, match="track_lambda_color"):
        SlamConfig(track_lambda_color=1.5)


def test_half_resolution_bias_and_coarse_to_fine(room):
    """A cause of pose bias that tracking can remove: at ``track_scale`` 0.5 a map whose
    Gaussians are smaller than a tracking pixel renders blurrier than the block-averaged
    frame (the 0.3 px^2 low-pass of the EWA splat is added in coarse pixels, 4x the area),
    so the coarse optimum lies a centimetre from the true pose even on the exact map; the
    full-resolution refinement (``track_gn_fine_iters``) brings it back."""
    half = GN.replace(track_scale=0.5, track_gn_iters=6)
    c_half, _, _, _ = _track(room, [0.0] * 6, cfg=half)
    c_c2f, _, info, _ = _track(room, [0.0] * 6, cfg=half.replace(track_gn_fine_iters=2))
    assert c_half > 8e-3, f"half resolution {c_half * 1e3:.2f} mm"
    assert c_c2f < 3e-3 and int(info.iters) <= 8, f"coarse to fine {c_c2f * 1e3:.2f} mm"
    # ... or the coarse render blurred as the block-averaged frame is (no full-resolution render)
    c_blp, _, _, _ = _track(room, [0.0] * 6, cfg=half.replace(track_block_low_pass=True))
    print(f"half {c_half * 1e3:.2f} mm, coarse to fine {c_c2f * 1e3:.2f} mm, matched low-pass {c_blp * 1e3:.2f} mm")
    assert c_blp < 0.5 * c_half, f"half resolution with the block low-pass {c_blp * 1e3:.2f} mm"
    for tau0 in (SMALL, LARGE):
        c_adam, _, _, _ = _track(room, tau0, cfg=half.replace(track_method="adam", track_iters=60, track_min_iters=60))
        c_adam_blp, _, _, _ = _track(room, tau0, cfg=half.replace(track_method="adam", track_iters=60, track_min_iters=60,
                                                                 track_block_low_pass=True))
        print(f"adam half {c_adam * 1e3:.2f} mm, with the block low-pass {c_adam_blp * 1e3:.2f} mm")
        assert c_adam_blp < 0.7 * c_adam, f"Adam: block low-pass {c_adam_blp * 1e3:.2f} mm vs {c_adam * 1e3:.2f} mm"


# ---------------------------------------------------------------------------------------
# the pieces, in float64 on a tiny scene


def test_project_pose_tangents_match_autodiff(x64):
    sc = random_scene(3, n=100, spread=3.0)  # many outside the field of view (clamped J)
    sc[0][:5, 2] = -1.0  # behind the camera: culled
    sc[4][5] = np.nan  # non-finite opacity: culled
    T0 = jnp.asarray(tiny_pose(3))
    dirs = jnp.asarray(np.r_[np.eye(6), np.random.default_rng(0).normal(size=(3, 6))])

    def f(tau):
        p = project(sc[0], sc[1], sc[2], sc[4], TINY_CAM, retract(tau, T0))
        return p.means2d, p.conics, p.depths

    _, ref = jax.jit(jax.vmap(lambda v: jax.jvp(f, (jnp.zeros(6),), (v,)), out_axes=(None, 0)))(dirs)
    proj, got = jax.jit(project_pose_tangents, static_argnums=4)(*[jnp.asarray(a) for a in (sc[0], sc[1], sc[2], sc[4])],
                                                                 TINY_CAM, T0, dirs)
    p_ref = project(sc[0], sc[1], sc[2], sc[4], TINY_CAM, T0)
    for a, b in zip(jax.tree.leaves(proj), jax.tree.leaves(p_ref)):  # the primal is project's (up to fusion)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12 * float(jnp.abs(b).max()))


def test_linearize_pose_matches_render_jvp(x64):
    sc = [jnp.asarray(a) for a in random_scene(4, n=60, spread=1.5)]
    T0 = jnp.asarray(tiny_pose(4))

    def images(tau):
        o = render(*sc, TINY_CAM, retract(tau, T0))
        return o.color, o.depth, o.alpha

    ref = jax.jit(jax.vmap(lambda v: jax.jvp(images, (jnp.zeros(6),), (v,)), out_axes=(None, 0)))(jnp.eye(6))
    got = jax.jit(linearize_pose, static_argnums=1)(sc, TINY_CAM, T0)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-11 * float(jnp.abs(b).max()))


MICRO_CAM = TINY_CAM.resized(20, 16)  # 1280 residuals: jacrev runs one backward pass per residual


def _tiny_problem(seed=5, cam=TINY_CAM):
    """A tiny scene, a target rendered at a nearby pose with an exposure change, a start."""
    sc = [jnp.asarray(a) for a in random_scene(seed, n=60, spread=1.2)]
    sc[4] = jnp.clip(sc[4] + 0.3, 0, 0.99)  # opaque enough for the alpha > 0.95 depth mask
    T_t = jnp.asarray(tiny_pose(seed))
    o = render(*sc, cam, T_t)
    a = np.asarray(o.alpha)
    depth = jnp.asarray(np.where(a > 0.5, np.asarray(o.depth) / np.maximum(a, 1e-6), 0.0))
    rgb = jnp.clip(1.05 * o.color + 0.01, 0, 1)
    from udgs_jax.slam.state import FrameData
    fr = FrameData(rgb=rgb, depth=depth, depth_valid=depth > 0, rgb_valid=jnp.ones(a.shape, bool))
    mask = rgb_gradient_mask(fr.rgb, fr.rgb_valid, 0.5)
    T0 = retract(jnp.asarray([0.01, -0.005, 0.008, 0.01, -0.02, 0.005]), T_t)
    return sc, fr, mask, T0


@pytest.mark.parametrize("form", ["expected", "mapping"])
def test_residuals_sum_to_tracking_loss(x64, form):
    sc, fr, mask, T0 = _tiny_problem()
    ex = jnp.asarray([0.02, -0.01])

    @jax.jit
    def both(T0):
        o = render(*sc, TINY_CAM, T0)
        r, c = tracking_residuals(o.color, o.depth, o.alpha, fr.rgb, fr.depth, fr.depth_valid, mask, ex, 0.4, 0.95,
                                  geo_form=form)
        return r, c, tracking_loss(o, fr.rgb, fr.depth, fr.depth_valid, mask, ex, 0.4, 0.95, geo_form=form)

    r, c, loss = both(T0)
    assert float(jnp.sum(c[..., :3] > 0)) > 100 and float(jnp.sum(c[..., 3] > 0)) > 100
    np.testing.assert_allclose(float(jnp.sum(c * jnp.abs(r))), float(loss), rtol=1e-12)
    # the Huber cost tends to the L1 loss as its threshold vanishes
    np.testing.assert_allclose(float(huber_cost(r, c, 1e-9)), float(loss), rtol=1e-6)


@pytest.mark.parametrize("kernel", ["l1", "cauchy"])
@pytest.mark.parametrize("form", ["expected", "mapping"])
def test_gn_step_equals_dense_normal_equations(x64, kernel, form):
    """The 8x8 system from forward mode + analytic exposure columns equals the one built from
    a dense reverse-mode Jacobian of the residual function w.r.t. [tau, a, b] (Huber on every
    channel, or with geo_kernel 'cauchy' a Cauchy depth channel; either geometric residual)."""
    sc, fr, mask, T0 = _tiny_problem(cam=MICRO_CAM)
    cfg = SlamConfig(lambda_color=0.4, track_huber=2.0, geo_kernel=kernel, track_geo_form=form)
    cauchy = kernel == "cauchy"
    ex0 = jnp.asarray([0.01, 0.0])
    sys_ = jax.jit(gn_system, static_argnums=(1, 6))(sc, MICRO_CAM, T0, ex0, fr, mask, cfg)

    def residuals(p):
        o = render(*sc, MICRO_CAM, retract(p[:6], T0))
        r, c = tracking_residuals(o.color, o.depth, o.alpha, fr.rgb, fr.depth, fr.depth_valid, mask, ex0 + p[6:],
                                  cfg.lambda_color, cfg.track_alpha_depth, geo_form=form)
        return r, c

    p0 = jnp.zeros(8)
    r, c = residuals(p0)
    assert int(jnp.sum(c[..., 0] > 0)) > 20 and int(jnp.sum(c[..., 3] > 0)) > 30
    J = jax.jit(jax.jacrev(lambda p: residuals(p)[0]))(p0)  # [H, W, 4, 8]
    k = huber_thresholds(r, c, cfg)
    np.testing.assert_allclose(np.asarray(sys_.k), np.asarray(k), rtol=1e-12)
    w = robust_weights(r, c, k, cauchy)
    Jf = J.reshape(-1, 8)
    H = Jf.T @ (w.reshape(-1, 1) * Jf)
    g = Jf.T @ (w * r).reshape(-1)
    scale = float(jnp.abs(H).max())
    np.testing.assert_allclose(np.asarray(sys_.H), np.asarray(H), rtol=1e-8, atol=1e-11 * scale)
    np.testing.assert_allclose(np.asarray(sys_.g), np.asarray(g), rtol=1e-8, atol=1e-11 * float(jnp.abs(g).max()))
    np.testing.assert_allclose(float(sys_.cost), float(robust_cost(r, c, k, cauchy)), rtol=1e-12)
    for mu in (0.0, 1e-2):
        d = jnp.diag(H)
        d = jnp.maximum(d, 1e-6 * d.max())
        step = jnp.linalg.solve(H + mu * jnp.diag(d) + jnp.diag(1e-7 * d), -g)
        np.testing.assert_allclose(np.asarray(lm_step(sys_.H, sys_.g, mu)), np.asarray(step), rtol=1e-6,
                                   atol=1e-9 * float(jnp.abs(step).max()))
    # and the undamped step lowers the cost it models
    step = lm_step(sys_.H, sys_.g, 0.0)
    r1, c1 = residuals(step)
    assert float(robust_cost(r1, c1, k, cauchy)) < float(sys_.cost)


@pytest.mark.parametrize("cauchy", [False, True])
def test_robust_weights_are_the_cost_gradient_over_r(x64, cauchy):
    """IRLS: ``weights * r`` is the gradient of the robust cost w.r.t. ``r`` (Huber, and the
    Cauchy depth channel); Cauchy has Huber's quadratic core near 0 and a falling influence."""
    rng = np.random.default_rng(3)
    r = jnp.asarray(rng.normal(0, 0.2, (7, 5, 4)))
    c = jnp.asarray(rng.uniform(0, 1, (7, 5, 4)))
    k = jnp.asarray([0.05, 0.07, 0.06, 0.1])
    g = jax.grad(lambda x: robust_cost(x, c, k, cauchy))(r)
    np.testing.assert_allclose(np.asarray(g), np.asarray(robust_weights(r, c, k, cauchy) * r), rtol=1e-10, atol=1e-14)
    small = jnp.full((1, 4), 1e-4)
    one = jnp.ones((1, 4))
    np.testing.assert_allclose(float(cauchy_cost(small[..., 3], one[..., 3], k[3])),
                               float(huber_cost(small[..., 3], one[..., 3], k[3])), rtol=1e-6)
    far = jnp.asarray([10.0, 100.0])  # 100 and 1000 thresholds away
    infl = jax.vmap(jax.grad(lambda x: cauchy_cost(x, 1.0, 0.1)))(far)
    assert float(infl[1]) < float(infl[0]) < 0.02
