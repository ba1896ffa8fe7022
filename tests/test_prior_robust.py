"""Robustness to a wrong depth prior (issue 10): confidence, robust kernels, anchored scale
alignment, keyframe depth fusion, the monocular overlay. Small synthetic inputs."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax.slam import SlamConfig, run
from udgs_jax.slam.config import MONOCULAR, config_from_dict, is_monocular_source, load_config
from udgs_jax.slam.losses import geo_cost, tracking_loss, tracking_residuals
from udgs_jax.slam.mapping import fused_depth
from udgs_jax.slam.tracking import measure_log_scale, measure_log_shape, prior_confidence, shape_basis, smooth_log_scale

sys.path.insert(0, str(Path(__file__).parent))
from test_slam import FAST, _ate, synthetic_frames  # noqa: E402


class Out(NamedTuple):  # the fields of a RenderOutput the functions read
    color: jnp.ndarray
    depth: jnp.ndarray
    alpha: jnp.ndarray


def _out(d_map, alpha):
    return Out(jnp.zeros((*d_map.shape, 3)), jnp.asarray(d_map * alpha, jnp.float32), jnp.asarray(alpha, jnp.float32))


def test_geo_cost_kernels():
    r = jnp.linspace(-1.0, 1.0, 201)
    k = jnp.asarray(0.1)
    np.testing.assert_allclose(geo_cost(r, k, "l1"), jnp.abs(r))
    h = geo_cost(r, k, "huber")
    inside = jnp.abs(r) <= k
    np.testing.assert_allclose(h[inside], (0.5 * r * r / k)[inside], rtol=1e-6)
    np.testing.assert_allclose(h[~inside], (jnp.abs(r) - 0.05)[~inside], rtol=1e-6)
    g = jax.vmap(jax.grad(lambda x, kind: geo_cost(x, k, kind), argnums=0), in_axes=(0, None))
    gc, gh = g(r, "cauchy"), g(r, "huber")
    # Huber: slope bounded by 1 (L1's); Cauchy: slope 1 at k, and a gross error pulls less than a small one
    assert float(jnp.max(jnp.abs(gh))) <= 1.0 + 1e-6
    assert abs(float(jax.grad(lambda x: geo_cost(x, k, "cauchy"))(0.1)) - 1.0) < 1e-5
    assert float(jax.grad(lambda x: geo_cost(x, k, "cauchy"))(1.0)) < 0.25
    assert float(jnp.max(jnp.abs(gc))) <= 1.0 + 1e-5
    with pytest.raises(ValueError, match="kernel"):
        geo_cost(r, k, "tukey")


def test_prior_confidence_from_map_agreement():
    H, W = 20, 30
    d_map = np.full((H, W), 2.0, np.float32)
    alpha = np.ones((H, W), np.float32)
    alpha[:, 25:] = 0.2  # map not confident here: no evidence against the prior
    prior = d_map.copy()
    prior[:, 10:20] = 2.6  # 30 % off where the map is opaque
    prior[:, 25:] = 5.0
    valid = jnp.ones((H, W), bool)
    w, q = prior_confidence(_out(d_map, alpha), jnp.asarray(prior), valid, tau=0.1)
    w = np.asarray(w)
    np.testing.assert_allclose(w[:, :10], 1.0, atol=1e-6)
    np.testing.assert_allclose(w[:, 10:20], 1.0 / (1.0 + 3.0 ** 2), rtol=1e-4)
    np.testing.assert_allclose(w[:, 25:], 1.0)
    assert abs(float(q) - (15 * 1.0 + 10 * 0.1) / 25) < 1e-4
    # too few opaque pixels: reliability 1 (unknown, not zero)
    _, q0 = prior_confidence(_out(d_map, np.zeros((H, W), np.float32)), jnp.asarray(prior), valid, tau=0.1)
    assert float(q0) == 1.0


def test_depth_weight_scales_the_geometric_term():
    H, W = 12, 16
    rng = np.random.default_rng(0)
    out = Out(jnp.asarray(rng.uniform(0, 1, (H, W, 3)), jnp.float32), jnp.full((H, W), 2.0), jnp.ones((H, W)))
    rgb = jnp.asarray(rng.uniform(0, 1, (H, W, 3)), jnp.float32)
    depth = jnp.full((H, W), 2.2)
    v = jnp.ones((H, W), bool)
    ex = jnp.zeros(2)
    full = tracking_loss(out, rgb, depth, v, v, ex, 0.5, 0.5)
    none = tracking_loss(out, rgb, depth, v, v, ex, 0.5, 0.5, depth_weight=jnp.zeros((H, W)))
    half = tracking_loss(out, rgb, depth, v, v, ex, 0.5, 0.5, depth_weight=jnp.full((H, W), 0.5))
    assert abs(float(full - none) - 0.5 * 0.2) < 1e-5  # (1 - lam) * |2.0 - 2.2|
    assert abs(float(half) - 0.5 * float(full + none)) < 1e-5
    # the GN residual weights carry the same weighting, and sum(c |r|) is the loss
    r, c = tracking_residuals(out.color, out.depth, out.alpha, rgb, depth, v, v, ex, 0.5, 0.5, jnp.full((H, W), 0.5))
    assert abs(float(jnp.sum(c * jnp.abs(r))) - float(half)) < 1e-5


def test_smooth_log_scale_cannot_run_away():
    rng = np.random.default_rng(1)
    prev = jnp.asarray(0.0)
    path = []
    for t in range(200):
        meas = jnp.asarray(0.3 * rng.standard_normal())  # a jittery network scale around the map's
        prev = smooth_log_scale(prev, meas, jnp.asarray(True), 0.3, 0.02)
        path.append(float(prev))
    path = np.asarray(path)
    assert np.max(np.abs(np.diff(path, prepend=0.0))) <= 0.02 + 1e-7
    assert np.max(np.abs(path)) < 0.15  # the unsmoothed measurement reaches 0.9
    # no measurement (map not visible): the running scale holds
    assert float(smooth_log_scale(jnp.asarray(0.1), jnp.asarray(jnp.nan), jnp.asarray(False), 0.3, 0.02)) == pytest.approx(0.1)
    # gain 1, unbounded: the measurement itself
    assert float(smooth_log_scale(jnp.asarray(0.1), jnp.asarray(0.5), jnp.asarray(True), 1.0, 0.0)) == pytest.approx(0.5)


def test_smooth_log_scale_leak_bounds_a_drifting_map():
    # the map's scale walks away steadily (each measurement 0.01 further): without the leak
    # the running scale follows it without bound; with it, it settles where the pull of the
    # measurements and the decay balance, and with no measurement it returns to the network's
    prev0 = prev1 = jnp.asarray(0.0)
    for t in range(300):
        meas = jnp.asarray(-0.01 * t)
        prev0 = smooth_log_scale(prev0, meas, jnp.asarray(True), 0.3, 0.02)
        prev1 = smooth_log_scale(prev1, meas, jnp.asarray(True), 0.3, 0.02, leak=0.05)
    assert float(prev0) < -2.5
    # the step is capped at 0.02, so it settles where (1 - leak)(prev - 0.02) = prev
    assert float(prev1) == pytest.approx(-0.02 * 0.95 / 0.05, rel=1e-3)
    back = prev1
    for _ in range(100):
        back = smooth_log_scale(back, jnp.asarray(jnp.nan), jnp.asarray(False), 0.3, 0.02, leak=0.05)
    assert abs(float(back)) < 0.01 * abs(float(prev1))
    # leak 0 is exactly the undecayed update
    a = smooth_log_scale(jnp.asarray(0.1), jnp.asarray(0.5), jnp.asarray(True), 0.3, 0.02)
    b = smooth_log_scale(jnp.asarray(0.1), jnp.asarray(0.5), jnp.asarray(True), 0.3, 0.02, leak=0.0)
    assert float(a) == float(b)


def test_measure_log_scale():
    d_map = np.full((20, 20), 3.0, np.float32)
    m, n = measure_log_scale(_out(d_map, np.ones((20, 20), np.float32)), jnp.full((20, 20), 2.0), jnp.ones((20, 20), bool))
    assert float(m) == pytest.approx(np.log(1.5), abs=1e-5) and int(n) == 400


def test_shape_basis_is_image_centred():
    B = np.asarray(shape_basis(24, 32, 2))
    assert B.shape == (5, 24, 32)  # u, v; u^2, uv, v^2 (as u^i v^(d-i))
    np.testing.assert_allclose(B.mean(axis=(1, 2)), 0.0, atol=1e-6)
    assert np.linalg.matrix_rank(B.reshape(5, -1)) == 5


@pytest.mark.parametrize("order", [1, 2])
def test_measure_log_shape_recovers_a_bend_past_outliers(order):
    """The map = the prior times a scale and a low-order bend, the prior with 10 % gross
    outliers and a region the map does not cover: the fit returns the bend (not the scale),
    and the outliers and the uncovered pixels do not move it."""
    H, W = 48, 64
    rng = np.random.default_rng(0)
    B = np.asarray(shape_basis(H, W, order))
    c_true = rng.normal(0.0, 0.3, B.shape[0]).astype(np.float32)
    field = np.tensordot(c_true, B, axes=1)
    prior = rng.uniform(1.0, 3.0, (H, W)).astype(np.float32)
    d_map = prior * 1.3 * np.exp(field)
    alpha = np.ones((H, W), np.float32)
    alpha[:, :8] = 0.2  # not opaque: these pixels do not count, whatever their depth
    d_map[:, :8] = 50.0
    bad = rng.random((H, W)) < 0.1
    noisy = np.where(bad, prior * rng.uniform(0.3, 3.0, (H, W)), prior).astype(np.float32)
    c, f, n = measure_log_shape(_out(d_map, alpha), jnp.asarray(noisy), jnp.ones((H, W), bool), order)
    assert int(n) == H * (W - 8)
    np.testing.assert_allclose(np.asarray(c), c_true, atol=0.02)
    np.testing.assert_allclose(np.asarray(f), field, atol=0.01)
    # too few opaque pixels: no correction
    c0, f0, _ = measure_log_shape(_out(d_map, np.zeros((H, W), np.float32)), jnp.asarray(prior), jnp.ones((H, W), bool), order)
    assert not np.any(np.asarray(c0)) and not np.any(np.asarray(f0))


def test_fused_depth_weights_other_views():
    H, W = 10, 20
    truth = np.full((H, W), 2.0, np.float32)
    prior = truth * 1.1
    prior[:, 15:] = 3.0  # disagrees beyond the gate: the prior keeps its pixels
    a_other = np.zeros((H, W), np.float32)
    a_other[:, :10] = 1.0  # left half: the map there comes from other keyframes
    out_all = _out(truth, np.ones((H, W), np.float32))
    out_other = Out(None, None, jnp.asarray(a_other))
    valid = jnp.ones((H, W), bool)
    d, w = fused_depth(out_all, out_other, jnp.asarray(prior), valid, 1.0, 0.2)
    d = np.asarray(d)
    np.testing.assert_allclose(d[:, :10], 2.1, rtol=1e-5)  # halfway: equal weights
    np.testing.assert_allclose(d[:, 10:15], 2.2, rtol=1e-5)  # only its own Gaussians: no new evidence
    np.testing.assert_allclose(d[:, 15:], 3.0)
    d3, _ = fused_depth(out_all, out_other, jnp.asarray(prior), valid, 3.0, 0.2)
    np.testing.assert_allclose(np.asarray(d3)[:, :10], (2.2 + 3 * 2.0) / 4, rtol=1e-5)


def test_monocular_overlay():
    assert is_monocular_source("fastdepth") and is_monocular_source("sim:absrel=0.08") and is_monocular_source("unidepth:x.onnx")
    assert not is_monocular_source("sensor")
    cfg = load_config(None, {"align_gain": 1.0}, monocular=True)
    for k, v in MONOCULAR.items():
        if k != "align_gain":
            assert getattr(cfg, k) == v, k
    assert cfg.align_gain == 1.0  # --set wins over the overlay
    assert load_config(None) == SlamConfig()
    config_from_dict(MONOCULAR)  # every overlay key is a config key with a valid value
    with pytest.raises(ValueError, match="lambda_adapt"):
        SlamConfig(lambda_adapt=True)


@pytest.fixture(scope="module")
def frames():
    return synthetic_frames(8)


def test_anchored_alignment_absorbs_a_jittering_prior_scale(frames):
    """Synthetic run whose prior's scale jumps by +-12 % from frame to frame: tracked on the raw
    prior the trajectory is off; with the anchored alignment, the map-agreement confidence,
    the Cauchy kernel and the keyframe fusion it is as good as with exact depth."""
    factor = {f.index: (1.0 if f.index == 0 else (1.12 if f.index % 2 else 0.88)) for f in frames}
    depth_fn = lambda fr: fr.depth * factor[fr.index]  # noqa: E731
    base = SlamConfig(**{**FAST, "track_method": "adam"})  # as the monocular overlay: the Cauchy kernel is Adam's
    raw = run(frames, base, depth_fn)
    # unbounded step: the jumps here (0.24 in log scale) are the test's, not a network's drift
    robust = base.replace(align_depth="scale", align_anchor_kfs=2, align_gain=1.0, align_max_step=0.0,
                          prior_conf="map", geo_kernel="cauchy", kf_depth_fuse=True)
    res = run(frames, robust, depth_fn)
    assert not res.diverged
    # measured: raw 15.4 cm, robust 0.85 cm (before the closing bundle adjustment and lambda
    # 0.7 became the default: 66 and 0.6 cm; exact depth: 0.7 cm)
    assert _ate(res, frames) < 0.1 * _ate(raw, frames), (_ate(res, frames), _ate(raw, frames))
    assert _ate(res, frames) < 0.01
    assert bool(np.asarray(res.state.kfs.fused).sum() >= 1)


def _plane_gaussians(z, x0, x1, cam, n=60):
    """Small opaque Gaussians filling the view's columns [x0, x1) (fractions) at depth z."""
    u, v = np.meshgrid(np.linspace(x0 * cam.width, x1 * cam.width, n), np.linspace(-2, cam.height + 2, n))
    pts = np.stack([(u.ravel() - cam.cx) / cam.fx * z, (v.ravel() - cam.cy) / cam.fy * z, np.full(u.size, z)], -1)
    m = len(pts)
    return dict(means=pts.astype(np.float32), log_scales=np.full((m, 3), np.log(0.04 * z), np.float32),
                quats=np.tile(np.float32([1, 0, 0, 0]), (m, 1)), colors=np.full((m, 3), 0.5, np.float32),
                opacity_logits=np.full((m,), 5.0, np.float32))


@pytest.mark.parametrize("visible", [True, False])
def test_anchor_scale_measured_where_the_anchor_is_visible(visible):
    """The first keyframe's wall (3 m) with a later keyframe's board (1.5 m) in front of 60 %
    of it; the prior is exact. Rendered alone, the wall shows through the board, and the
    anchored scale is measured as 2; measured where the wall is the visible surface, 1."""
    from udgs_jax import gaussians as G
    from udgs_jax.geometry import Camera
    from udgs_jax.slam.state import FrameData, init_state
    from udgs_jax.slam.tracking import track_step

    cam = Camera(70.0, 70.0, 39.5, 29.5, 80, 60)
    g, _, _ = G.insert(G.empty_map(16384), _plane_gaussians(3.0, -0.05, 1.05, cam), 0, 0)
    g, _, _ = G.insert(g, _plane_gaussians(1.5, -0.05, 0.6, cam), 5, 10)
    cfg = SlamConfig(progress=False, depth_filter=False, track_method="adam", track_iters=0, const_velocity=False,
                     align_depth="scale", align_anchor_kfs=3, align_gain=1.0, align_max_step=0.0,
                     align_anchor_visible=visible)
    depth = np.where(np.arange(cam.width)[None, :] < 0.6 * cam.width, 1.5, 3.0) * np.ones((cam.height, 1))
    fd = FrameData(jnp.full((cam.height, cam.width, 3), 0.5), jnp.asarray(depth, jnp.float32),
                   jnp.ones((cam.height, cam.width), bool), jnp.ones((cam.height, cam.width), bool))
    _, info = track_step(init_state(cam, cfg).replace(gmap=g), fd, cam, cfg)
    assert float(info.depth_scale) == pytest.approx(1.0 if visible else 2.0, rel=0.03)


@pytest.mark.parametrize("mode", ["map", "hold"])
def test_unanchored_scale_follows_the_map_or_holds(mode):
    """No anchor keyframe's Gaussian in view (the map is a later keyframe's wall at 3 m) and a
    prior that reads half the map's depth: measured against the whole map the scale becomes
    2; held (``align_unanchored='hold'``) it stays at the running value, 1."""
    from udgs_jax import gaussians as G
    from udgs_jax.geometry import Camera
    from udgs_jax.slam.state import FrameData, init_state
    from udgs_jax.slam.tracking import track_step

    cam = Camera(70.0, 70.0, 39.5, 29.5, 80, 60)
    g, _, _ = G.insert(G.empty_map(16384), _plane_gaussians(3.0, -0.05, 1.05, cam), 7, 30)
    cfg = SlamConfig(progress=False, depth_filter=False, track_method="adam", track_iters=0, const_velocity=False,
                     align_depth="scale", align_anchor_kfs=3, align_gain=1.0, align_max_step=0.0,
                     align_unanchored=mode)
    fd = FrameData(jnp.full((cam.height, cam.width, 3), 0.5), jnp.full((cam.height, cam.width), 1.5, jnp.float32),
                   jnp.ones((cam.height, cam.width), bool), jnp.ones((cam.height, cam.width), bool))
    _, info = track_step(init_state(cam, cfg).replace(gmap=g), fd, cam, cfg)
    assert float(info.depth_scale) == pytest.approx(2.0 if mode == "map" else 1.0, rel=0.03)


def test_fuse_map_depth_takes_the_running_mean_of_the_keyframes():
    """A wall at 2 m (seeded once) and a board at 1 m in front of its left half. A keyframe
    at the same pose whose depth reads the wall 10 % far moves the visible wall halfway in
    log depth (n = 1 -> 2), its sizes with it; a second such keyframe a third of the way
    (n = 2 -> 3): the wall ends at the mean of the three observations. The hidden part of
    the wall (behind the board) and the board itself, whose target disagrees beyond the
    gate, stay."""
    from udgs_jax import gaussians as G
    from udgs_jax.geometry import Camera
    from udgs_jax.slam.new_keyframe import fuse_map_depth
    from udgs_jax.slam.state import init_state
    from udgs_jax.splatting import render

    cam = Camera(70.0, 70.0, 39.5, 29.5, 80, 60)
    cfg = SlamConfig(progress=False)
    g, wall, _ = G.insert(G.empty_map(16384), _plane_gaussians(2.0, -0.05, 1.05, cam), 0, 0)
    g, board, _ = G.insert(g, _plane_gaussians(1.0, -0.05, 0.45, cam), 1, 5)
    st = init_state(cam, cfg).replace(gmap=g)
    T = np.eye(4)
    left = np.arange(cam.width)[None, :] < 0.5 * cam.width
    target = np.where(left, 1.5, 2.2) * np.ones((cam.height, 1), np.float32)  # board's target off by 50 %
    valid = np.ones((cam.height, cam.width), bool)
    z0 = np.asarray(g.means)[:, 2].copy()
    s0 = np.asarray(g.log_scales).copy()
    for n, expect in ((1, 2.0 * 1.1 ** (1 / 2)), (2, 2.0 * 1.1 ** (2 / 3))):
        out = render(*G.activate(st.gmap), cam, jnp.asarray(T, jnp.float32))
        st, moved = fuse_map_depth(st, target, valid, T, np.asarray(out.alpha), np.asarray(out.depth), cam, 0.2)
        gm = st.gmap
        z = np.asarray(gm.means)[:, 2]
        zs = np.where(z > 0, z, 1.0)  # free slots sit at the origin
        u = cam.fx * np.asarray(gm.means)[:, 0] / zs + cam.cx
        v = cam.fy * np.asarray(gm.means)[:, 1] / zs + cam.cy
        inside = (v > 0) & (v < cam.height - 1)
        seen = wall[(u[wall] > 0.6 * cam.width) & (u[wall] < cam.width - 1) & inside[wall]]
        hidden = wall[(u[wall] > 1) & (u[wall] < 0.35 * cam.width) & inside[wall]]
        assert len(seen) > 100 and len(hidden) > 100 and moved >= len(seen)
        np.testing.assert_allclose(z[seen], expect, rtol=1e-4)
        np.testing.assert_allclose(np.asarray(gm.log_scales)[seen] - s0[seen], np.log(expect / 2.0), atol=1e-5)
        assert np.all(np.asarray(gm.n_fused)[seen] == n + 1)
        np.testing.assert_array_equal(z[hidden], z0[hidden])
        np.testing.assert_array_equal(z[board], z0[board])
        assert np.all(np.asarray(gm.n_fused)[board] == 1)


def test_map_depth_fuse_averages_the_keyframes_shape_errors(frames):
    """Synthetic run whose prior tilts by +-8 % across the image, the sign alternating from
    frame to frame (a network's shape error that changes with the view). Without the fusion
    each Gaussian keeps the tilt of the keyframe that seeded it; with it (``map_depth_fuse``)
    the Gaussians that several keyframes see take the mean, and the map's depth, rendered at
    every frame's true pose, is closer to the true depth (measured: mean |log| error 0.044
    without, 0.027 with)."""
    from udgs_jax.gaussians import activate
    from udgs_jax.splatting import render

    H, W = frames[0].depth.shape
    tilt = np.exp(0.16 * ((np.arange(W) + 0.5) / W - 0.5))[None, :].astype(np.float32)
    depth_fn = lambda fr: fr.depth * (tilt if fr.index % 2 else 1.0 / tilt)  # noqa: E731
    base = SlamConfig(**FAST)
    errs = {}
    for fuse in (False, True):
        res = run(frames, base.replace(map_depth_fuse=fuse), depth_fn)
        assert not res.diverged
        g = res.state.gmap
        e = []
        for f in frames:
            out = render(*activate(g), f.camera, jnp.asarray(np.linalg.inv(f.pose_c2w), jnp.float32))
            a = np.asarray(out.alpha)
            m = (a > 0.9) & (f.depth > 0)
            e.append(np.abs(np.log(np.asarray(out.depth)[m] / a[m] / f.depth[m])))
        errs[fuse] = float(np.mean(np.concatenate(e)))
        n_fused = np.asarray(g.n_fused)[np.asarray(g.active)]
        assert (n_fused.max() > 1) == fuse
    assert errs[True] < 0.8 * errs[False], errs


@pytest.mark.parametrize("first", [False, True])
def test_align_shape_takes_a_tilt_out_against_the_map(first):
    """A wall at 3 m and a prior that reads it with a 10 % left-right tilt (and 1.2x its
    scale): track_step's aligned depth (``align_shape_order`` 1, after or before the scale)
    is the wall again, to the IRLS fit's precision."""
    from udgs_jax import gaussians as G
    from udgs_jax.geometry import Camera
    from udgs_jax.slam.state import FrameData, init_state
    from udgs_jax.slam.tracking import track_step

    cam = Camera(70.0, 70.0, 39.5, 29.5, 80, 60)
    g, _, _ = G.insert(G.empty_map(16384), _plane_gaussians(3.0, -0.05, 1.05, cam), 0, 0)
    cfg = SlamConfig(progress=False, depth_filter=False, track_method="adam", track_iters=0, const_velocity=False,
                     align_depth="scale", align_gain=1.0, align_max_step=0.0, align_shape_order=1,
                     align_shape_first=first)
    u = (np.arange(cam.width) + 0.5) / cam.width - 0.5
    prior = 1.2 * 3.0 * np.exp(0.2 * u)[None, :] * np.ones((cam.height, 1))
    fd = FrameData(jnp.full((cam.height, cam.width, 3), 0.5), jnp.asarray(prior, jnp.float32),
                   jnp.ones((cam.height, cam.width), bool), jnp.ones((cam.height, cam.width), bool))
    _, info = track_step(init_state(cam, cfg).replace(gmap=g), fd, cam, cfg)
    d = np.asarray(info.depth)[2:-2, 2:-2]  # the wall's Gaussians thin out at the border
    np.testing.assert_allclose(d, 3.0, rtol=0.01)
    _, raw = track_step(init_state(cam, cfg).replace(gmap=g), fd, cam, cfg.replace(align_shape_order=0))
    assert np.abs(np.asarray(raw.depth)[2:-2, 2:-2] / 3.0 - 1.0).max() > 0.08  # the scale alone leaves the tilt
