"""The closing refinement with ``final_refine_poses``: a photometric bundle adjustment.

On the synthetic box room with its exact map, three keyframes at their true poses but the
last one displaced by a few millimetres: the refinement must pull that keyframe back toward
its true pose and leave the first (the gauge) where it is; without the option no pose moves.
"""
from __future__ import annotations

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.geometry import se3_exp
from udgs_jax.slam import SlamConfig, init_state, prepare_frame
from udgs_jax.slam.mapping import refine_step
from udgs_jax.slam.new_keyframe import store_keyframe

sys.path.insert(0, str(Path(__file__).parent))
from test_slam import CAM, _scene, synthetic_frames  # noqa: E402

CFG = SlamConfig(progress=False, depth_filter=False, final_refine_iters=60, final_refine_poses=True,
                 track_lr_trans=0.002, track_lr_rot=0.003, lr_kf_pose_mult=0.5,
                 lr_means=0.0, lr_scales=0.0, lr_quats=0.0, lr_colors=0.0, lr_opacity=0.0,
                 isotropy_weight=0.0, map_views_per_iter=2)


def _state(cfg, offset):
    sc = _scene(0)
    o = sc["opacities"]
    new = dict(means=sc["means"], log_scales=np.log(sc["scales"]), quats=sc["quats"], colors=sc["colors"],
               opacity_logits=np.log(o / (1 - o)).astype(np.float32))
    frames = synthetic_frames(5)[::2]
    st = init_state(CAM, cfg)
    gmap, _, _ = G.insert(G.empty_map(st.gmap.capacity), new, 0, 0)
    st = st.replace(gmap=gmap)
    true = []
    for slot, f in enumerate(frames):
        T = np.linalg.inv(f.pose_c2w)
        true.append(T)
        if slot == len(frames) - 1:
            T = np.asarray(se3_exp(jnp.asarray(offset, jnp.float32)), np.float64) @ T
        fd = prepare_frame(f, f.depth, cfg)
        st, _ = store_keyframe(st, slot, fd, fd.depth, T, 2 * slot, CAM, cfg)
    return st, np.stack(true)


def _centre_err(T_est, T_true):
    c = lambda T: -T[:3, :3].T @ T[:3, 3]
    return float(np.linalg.norm(c(np.asarray(T_est, np.float64)) - c(T_true)))


def test_closing_refinement_pulls_a_displaced_keyframe_back():
    st, true = _state(CFG, [0.006, -0.004, 0.004, 0.0, 0.0, 0.0])
    before = _centre_err(st.kfs.poses[2], true[2])
    out, _ = refine_step(st, CFG.final_refine_iters, CAM, CFG)
    after = _centre_err(out.kfs.poses[2], true[2])
    assert before > 0.007
    assert after < 0.5 * before, (before, after)
    np.testing.assert_array_equal(np.asarray(out.kfs.poses[0]), np.asarray(st.kfs.poses[0]))  # gauge
    assert _centre_err(out.kfs.poses[1], true[1]) < 0.002


def test_without_the_option_no_pose_moves():
    cfg = CFG.replace(final_refine_poses=False, final_refine_iters=5)
    st, _ = _state(cfg, [0.006, -0.004, 0.004, 0.0, 0.0, 0.0])
    out, _ = refine_step(st, cfg.final_refine_iters, CAM, cfg)
    np.testing.assert_allclose(np.asarray(out.kfs.poses), np.asarray(st.kfs.poses), atol=1e-6)


def test_the_decaying_rate_is_optax_linear_schedule():
    # the closing bundle adjustment scales plain Adam's steps by kf_rate: the same numbers as
    # Adam with optax.linear_schedule, which the refinement used before it shared map_step
    import optax

    from udgs_jax.slam.mapping import kf_rate

    n = 60
    sched = optax.linear_schedule(1.0, 0.0, n)
    for i in [0, 1, 7, 30, 59, 60, 61, 100]:
        np.testing.assert_allclose(float(kf_rate(jnp.asarray(i), jnp.asarray(n))), float(sched(i)), atol=1e-6)
        assert float(kf_rate(jnp.asarray(i), jnp.asarray(0))) == 1.0  # mapping: no decay
    rng = np.random.default_rng(0)
    grads = [jnp.asarray(rng.standard_normal(3), jnp.float32) for _ in range(n + 3)]
    a, b = optax.adam(optax.linear_schedule(0.01, 0.0, n)), optax.adam(0.01)
    sa, sb = a.init(grads[0]), b.init(grads[0])
    for i, g in enumerate(grads):
        ua, sa = a.update(g, sa)
        ub, sb = b.update(g, sb)
        np.testing.assert_allclose(ua, ub * kf_rate(jnp.asarray(i), jnp.asarray(n)), rtol=1e-5, atol=1e-9)


def test_retrack_pulls_a_displaced_keyframe_to_the_map():
    # final_retrack: each keyframe but the first tracked again against the (here exact) map
    from udgs_jax.slam.tracking import retrack_keyframes

    # the run tracks at half resolution (track_scale 0.5), whose objective at 80x60 has its
    # optimum 13 mm off the true pose on this map of 2 cm Gaussians: the re-tracking runs at
    # full resolution, the map's own
    cfg = SlamConfig(progress=False, depth_filter=False)
    assert cfg.track_scale == 0.5
    st, true = _state(cfg, [0.006, -0.004, 0.004, 0.01, 0.0, -0.01])
    before = _centre_err(st.kfs.poses[2], true[2])
    out, n = retrack_keyframes(st, CAM, cfg)
    assert n == 2
    assert before > 0.007
    assert _centre_err(out.kfs.poses[2], true[2]) < 0.05 * before
    assert _centre_err(out.kfs.poses[1], true[1]) < 0.0005  # at its true pose already: stays there
    np.testing.assert_array_equal(np.asarray(out.kfs.poses[0]), np.asarray(st.kfs.poses[0]))  # gauge
    # only poses change
    np.testing.assert_array_equal(np.asarray(out.kfs.exposure), np.asarray(st.kfs.exposure))
    np.testing.assert_array_equal(np.asarray(out.gmap.n_obs), np.asarray(st.gmap.n_obs))


def test_retrack_keeps_the_pose_of_a_keyframe_whose_tracking_fails():
    from udgs_jax.slam.tracking import retrack_keyframes

    cfg = SlamConfig(progress=False, depth_filter=False, max_track_loss=1e-9)  # every frame fails its check
    st, _ = _state(cfg, [0.006, -0.004, 0.004, 0.0, 0.0, 0.0])
    out, n = retrack_keyframes(st, CAM, cfg)
    assert n == 2
    np.testing.assert_array_equal(np.asarray(out.kfs.poses), np.asarray(st.kfs.poses))


def test_retrack_needs_gauss_newton():
    # Adam's fixed steps would leave each re-tracked pose about a step from the optimum
    from udgs_jax.slam.tracking import retrack_keyframes

    cfg = SlamConfig(progress=False, depth_filter=False, track_method="adam")
    st, _ = _state(cfg, [0.006, -0.004, 0.004, 0.0, 0.0, 0.0])
    out, n = retrack_keyframes(st, CAM, cfg)
    assert n == 0 and out is st
