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


def test_anchored_gaussians_are_fixed_in_their_keyframes_camera_frame():
    # final_refine_anchor: a Gaussian of keyframe k, moved by M_k = P_k^-1 Exp(-tau_k) P_k,
    # sits where it sat in keyframe k's camera frame once the pose is Exp(tau_k) P_k, with
    # its rotation carried along; the others (first keyframe, free slots, keyframes that do
    # not move) are left as they are (float64)
    from types import SimpleNamespace

    import jax

    from udgs_jax.geometry import quat_to_rotmat
    from udgs_jax.slam.mapping import anchored_params

    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        K, C = 4, 64
        poses = se3_exp(jnp.asarray(rng.normal(size=(K, 6)) * 0.3))
        kf_id = rng.integers(-1, K, C)
        active = rng.random(C) > 0.1
        q = rng.normal(size=(C, 4))
        gp = {"means": jnp.asarray(rng.normal(size=(C, 3))), "quats": jnp.asarray(q / np.linalg.norm(q, axis=1)[:, None])}
        tau = rng.normal(size=(K, 6)) * 0.1
        moving = np.array([False, True, True, False])
        out = anchored_params(gp, {"rho": jnp.asarray(tau[:, :3]), "theta": jnp.asarray(tau[:, 3:])},
                              SimpleNamespace(capacity=K, poses=poses),
                              SimpleNamespace(kf_id=jnp.asarray(kf_id), active=jnp.asarray(active)), jnp.asarray(moving))
        new = np.asarray(se3_exp(jnp.asarray(tau)) @ poses)
        poses = np.asarray(poses)
        R_out, R_in = np.asarray(quat_to_rotmat(out["quats"])), np.asarray(quat_to_rotmat(gp["quats"]))
        rides = active & (kf_id >= 0) & moving[np.clip(kf_id, 0, K - 1)]
        assert 10 < rides.sum() < C
        for c in range(C):
            if rides[c]:
                k = kf_id[c]
                np.testing.assert_allclose(new[k, :3, :3] @ np.asarray(out["means"][c]) + new[k, :3, 3],
                                           poses[k, :3, :3] @ np.asarray(gp["means"][c]) + poses[k, :3, 3], atol=1e-12)
                np.testing.assert_allclose(new[k, :3, :3] @ R_out[c], poses[k, :3, :3] @ R_in[c], atol=1e-12)
            else:
                np.testing.assert_array_equal(np.asarray(out["means"][c]), np.asarray(gp["means"][c]))
                np.testing.assert_array_equal(np.asarray(out["quats"][c]), np.asarray(gp["quats"][c]))


def test_anchored_refinement_takes_a_keyframes_own_geometry_along():
    # keyframe 2 displaced, and the two boxes seeded from its depth at that pose (displaced
    # with it, kf_id 2): with final_refine_anchor the closing bundle adjustment moves the
    # keyframe and its boxes back together; without it (the Gaussians' rates are 0 here) the
    # boxes stay where they were seeded and hold the keyframe's pose near the wrong one
    offset = [0.006, -0.004, 0.004, 0.0, 0.0, 0.0]
    box = slice(-(16 * 20 + 18 * 15), None)  # the last two planes of _scene: the boxes

    def state(cfg):
        st, true = _state(cfg, offset)
        T_wrong = np.asarray(st.kfs.poses[2], np.float64)
        M = np.linalg.inv(T_wrong) @ true[2]  # true world point -> where keyframe 2 seeded it
        g = st.gmap
        n = int(np.asarray(g.active).sum())
        means = np.asarray(g.means).copy()
        means[:n][box] = means[:n][box] @ M[:3, :3].T + M[:3, 3]
        kf_id = np.asarray(g.kf_id).copy()
        kf_id[:n][box] = 2
        return st.replace(gmap=g.replace(means=jnp.asarray(means, jnp.float32), kf_id=jnp.asarray(kf_id))), true, n

    cfg = CFG.replace(final_refine_anchor=True)
    st, true, n = state(cfg)
    truth = np.asarray(_scene(0)["means"])[box]
    before = _centre_err(st.kfs.poses[2], true[2])
    box_before = np.abs(np.asarray(st.gmap.means)[:n][box] - truth).max()
    out, _ = refine_step(st, cfg.final_refine_iters, CAM, cfg)
    after = _centre_err(out.kfs.poses[2], true[2])
    box_after = np.abs(np.asarray(out.gmap.means)[:n][box] - truth).max()
    off, _ = refine_step(*state(CFG)[:1], CFG.final_refine_iters, CAM, CFG)
    after_off = _centre_err(off.kfs.poses[2], true[2])
    assert before > 0.007 and box_before > 0.004
    assert after < 0.4 * before, (before, after)
    assert box_after < 0.5 * box_before, (box_before, box_after)
    assert after < 0.7 * after_off, (after, after_off)
    np.testing.assert_array_equal(np.asarray(out.kfs.poses[0]), np.asarray(st.kfs.poses[0]))  # gauge
    np.testing.assert_array_equal(np.asarray(out.gmap.means)[:n][: box.start], np.asarray(st.gmap.means)[:n][: box.start])
