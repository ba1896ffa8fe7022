"""The first-order rolling-shutter render of tracking (``track_rolling_shutter``).

Held to the exact rolling-shutter image, each row rendered at its own pose
``Exp(kappa(v) xi) T``, on a small float64 scene: the first-order model removes nearly all
of the difference between that image and the one-pose render (15-20x on this scene), and its
error shrinks faster than linearly with the motion (quadratically but for splats crossing the
opacity cutoff).
"""
from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax.geometry import retract
from udgs_jax.slam.tracking import linearize_pose, rolling_shutter
from udgs_jax.splatting import render

sys.path.insert(0, str(Path(__file__).parent))
from test_render_jvp import CAM, pose, random_scene  # noqa: E402

READOUT = 0.8


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def exact_rs(scene, T, xi):
    """Row ``v`` of the render at ``Exp(kappa(v) xi) T``: the rolling-shutter image."""
    H = CAM.height
    kappa = READOUT * ((np.arange(H) + 0.5) / H - 0.5)
    rows = [[], [], []]
    for v in range(H):
        o = render(*scene, CAM, retract(jnp.asarray(kappa[v] * xi), T))
        for k, im in enumerate((o.color, o.depth, o.alpha)):
            rows[k].append(np.asarray(im)[v])
    return [np.stack(r) for r in rows]


@pytest.mark.parametrize("mag", [0.02, 0.01])
def test_first_order_matches_exact_rows(x64, mag):
    scene = [jnp.asarray(a) for a in random_scene(3, n=60)]
    T = jnp.asarray(pose(3))
    xi = np.random.default_rng(5).normal(size=6)
    xi = mag * xi / np.linalg.norm(xi)
    images, d_images = linearize_pose(scene, CAM, T)
    approx, _ = rolling_shutter(images, d_images, jnp.asarray(xi), READOUT)
    exact = exact_rs(scene, T, xi)
    for one_pose, first_order, rs in zip(images, approx, exact):
        # mean, not max: a splat crossing the 1/255 opacity cutoff is a step no derivative sees
        err0 = np.abs(np.asarray(one_pose) - rs).mean()
        err1 = np.abs(np.asarray(first_order) - rs).mean()
        assert err0 > 1e-4  # the shutter matters at this motion
        assert err1 < 0.1 * err0, (err1, err0)


def test_first_order_error_shrinks_faster_than_linearly(x64):
    scene = [jnp.asarray(a) for a in random_scene(4, n=60)]
    T = jnp.asarray(pose(4))
    xi0 = np.random.default_rng(6).normal(size=6)
    images, d_images = linearize_pose(scene, CAM, T)
    errs = []
    for mag in (0.02, 0.01):
        xi = mag * xi0 / np.linalg.norm(xi0)
        approx, _ = rolling_shutter(images, d_images, jnp.asarray(xi), READOUT)
        errs.append(np.abs(np.asarray(approx[0]) - exact_rs(scene, T, xi)[0]).mean())
    assert errs[1] < 0.5 * errs[0], errs  # faster than linear (0.25 ideal; cutoff steps are first order)


def test_tangents_scale_by_row():
    H = CAM.height
    images = (jnp.zeros((H, 4, 3)), jnp.zeros((H, 4)), jnp.zeros((H, 4)))
    d = (jnp.ones((6, H, 4, 3)), jnp.ones((6, H, 4)), jnp.ones((6, H, 4)))
    shifted, d2 = rolling_shutter(images, d, jnp.ones(6), 0.5)
    kappa = 0.5 * ((np.arange(H) + 0.5) / H - 0.5)
    np.testing.assert_allclose(np.asarray(d2[1][2, :, 0]), 1 + kappa, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(shifted[0][:, 1, 2]), 6 * kappa, rtol=1e-5)
    # the middle of the frame is the pose's own row: no shift there
    assert abs(float(shifted[1][H // 2, 0])) < 6 * 0.5 / H + 1e-6


def test_tum_readout_from_family_file_or_argument(tmp_path):
    from synthetic_tum import render_frames, write_sequence

    from udgs_jax.data.tum import ROLLING_SHUTTER, DataError, TumSequence

    seq = write_sequence(tmp_path, render_frames(2))
    assert TumSequence(seq).rolling_shutter == 0.0  # the file written with the rendered frames
    (seq / "rolling_shutter.txt").unlink()
    assert TumSequence(seq).rolling_shutter == ROLLING_SHUTTER["freiburg3"]
    assert TumSequence(seq, rolling_shutter=0.7).rolling_shutter == 0.7
    (seq / "rolling_shutter.txt").write_text("fast\n")
    with pytest.raises(DataError, match="rolling_shutter.txt"):
        TumSequence(seq)


def test_camera_settings_respects_set():
    from experiments.tum import camera_settings
    from udgs_jax.slam import SlamConfig

    class Seq:
        rolling_shutter, name = 0.3, "rgbd_dataset_freiburg3_x"

    cfg = SlamConfig()
    assert camera_settings(cfg, Seq, {}).track_rolling_shutter == 0.3
    assert camera_settings(cfg, Seq, {"track_rolling_shutter": 0.0}).track_rolling_shutter == 0.0
    assert camera_settings(cfg.replace(track_rolling_shutter=0.5), Seq, {}).track_rolling_shutter == 0.5
    assert camera_settings(cfg.replace(track_method="adam"), Seq, {}).track_rolling_shutter == 0.0


@pytest.mark.parametrize("mag", [0.02, 0.01])
def test_render_rs_twist_matches_exact_rows(x64, mag):
    """Each Gaussian projected at its own row's pose (``render(..., rs_twist=)``, what
    mapping renders keyframes with under ``map_rolling_shutter``) against the exact image."""
    scene = [jnp.asarray(a) for a in random_scene(3, n=60)]
    T = jnp.asarray(pose(3))
    xi = np.random.default_rng(5).normal(size=6)
    xi = mag * xi / np.linalg.norm(xi)
    one = render(*scene, CAM, T)
    rs = render(*scene, CAM, T, rs_twist=jnp.asarray(READOUT * xi))
    exact = exact_rs(scene, T, xi)
    for im0, im1, ex in zip((one.color, one.depth, one.alpha), (rs.color, rs.depth, rs.alpha), exact):
        err0 = np.abs(np.asarray(im0) - ex).mean()
        err1 = np.abs(np.asarray(im1) - ex).mean()
        assert err0 > 1e-4
        assert err1 < 0.1 * err0, (err1, err0)


def test_render_rs_twist_zero_is_global_and_gradients_flow(x64):
    scene = [jnp.asarray(a) for a in random_scene(4, n=40)]
    T = jnp.asarray(pose(4))
    a, b = render(*scene, CAM, T), render(*scene, CAM, T, rs_twist=jnp.zeros(6))
    np.testing.assert_allclose(np.asarray(b.color), np.asarray(a.color), atol=1e-12)
    tw = jnp.asarray(np.random.default_rng(2).normal(size=6) * 0.01)

    def loss(means, tw):
        return jnp.sum(render(means, *scene[1:], CAM, T, rs_twist=tw).color ** 2)

    g_means, g_tw = jax.grad(loss, argnums=(0, 1))(scene[0], tw)
    e = np.random.default_rng(3).normal(size=(6,)) * 1e-6
    fd = (loss(scene[0], tw + e) - loss(scene[0], tw - e)) / 2
    np.testing.assert_allclose(float(jnp.dot(g_tw, jnp.asarray(e))), float(fd), rtol=1e-4)
    assert np.all(np.isfinite(np.asarray(g_means)))


def test_pose_tangents_with_shutter_near_autodiff(x64):
    """With ``rs_twist`` held, ``project_pose_tangents`` drops only the second-order variation
    of the shift and the shear: within a few per cent of autodiff through ``project``."""
    from udgs_jax.splatting.projection import project, project_pose_tangents

    sc = [jnp.asarray(a) for a in random_scene(3, n=80)]
    T0 = jnp.asarray(pose(3))
    tw = jnp.asarray(0.02 * np.random.default_rng(1).normal(size=6) / np.sqrt(6))

    def f(tau):
        p = project(sc[0], sc[1], sc[2], sc[4], CAM, retract(tau, T0), rs_twist=tw)
        return p.means2d, p.conics, p.depths

    _, ref = jax.vmap(lambda v: jax.jvp(f, (jnp.zeros(6),), (v,)), out_axes=(None, 0))(jnp.eye(6))
    proj, got = project_pose_tangents(sc[0], sc[1], sc[2], sc[4], CAM, T0, jnp.eye(6), rs_twist=tw)
    p_ref = project(sc[0], sc[1], sc[2], sc[4], CAM, T0, rs_twist=tw)
    np.testing.assert_allclose(np.asarray(proj.means2d), np.asarray(p_ref.means2d), rtol=1e-12)
    for a, b in zip(got, ref):
        a, b = np.asarray(a), np.asarray(b)
        assert np.abs(a - b).max() < 0.05 * np.abs(b).max(), (np.abs(a - b).max(), np.abs(b).max())


def test_seeding_with_shutter_lands_on_its_pixels():
    """Points seeded from a rolling-shutter keyframe, projected as ``render(..., rs_twist=)``
    projects them, land back on the pixels they were seeded from."""
    from udgs_jax.geometry import Camera
    from udgs_jax.seeding import seed_gaussians
    from udgs_jax.splatting.projection import project

    cam = Camera(fx=120.0, fy=120.0, cx=40.0, cy=30.0, width=80, height=60)
    rng = np.random.default_rng(0)
    rgb = rng.uniform(0, 1, (60, 80, 3))  # texture: every cell splits to pixels
    depth = 2.0 + 0.5 * np.linspace(0, 1, 80)[None, :] * np.ones((60, 1))
    T = np.eye(4)
    tw = np.array([0.02, -0.01, 0.005, 0.01, 0.02, -0.005])
    new = seed_gaussians(rgb, depth, np.ones((60, 80), bool), cam, T, cell_max=1, cell_min=1, rs_twist=tw)
    n = len(new["means"])
    args = (jnp.asarray(new["means"], jnp.float32), jnp.ones((n, 3), jnp.float32) * 1e-3,
            jnp.tile(jnp.asarray([1.0, 0, 0, 0], jnp.float32), (n, 1)), jnp.ones((n,), jnp.float32))
    px = np.stack(np.meshgrid(np.arange(80), np.arange(60)), -1).reshape(-1, 2)  # pixel centres at integers

    def err(rs):
        m2 = np.asarray(project(*args, cam, jnp.asarray(T, jnp.float32), rs_twist=rs).means2d)
        return np.median(np.linalg.norm(m2 - px, axis=-1))  # single-pixel cells, in row-major order

    assert err(jnp.asarray(tw, jnp.float32)) < 0.05
    assert err(None) > 0.5  # without the shutter they would be a pixel off (median)


def test_slam_keeps_each_keyframes_motion_for_its_shutter():
    """With ``map_rolling_shutter`` the keyframes store the motion into them (what mapping
    moves their rows along), and the evaluation renders each frame with its own twist."""
    import dataclasses

    from test_slam import FAST, synthetic_frames

    from udgs_jax.geometry import se3_log
    from udgs_jax.slam import SlamConfig, run

    frames = synthetic_frames(5)
    cfg = SlamConfig(**{**FAST, "track_rolling_shutter": 0.5, "kf_max_interval": 2})
    assert cfg.map_rolling_shutter  # the default
    res = run(frames, cfg)
    kfs = res.state.kfs
    w2c = [np.linalg.inv(T) for T in res.tracked_c2w]
    for slot, i in enumerate(res.kf_frames):
        want = np.zeros(6) if i == 0 else np.asarray(se3_log(jnp.asarray(w2c[i] @ np.linalg.inv(w2c[i - 1]), jnp.float32)))
        np.testing.assert_allclose(np.asarray(kfs.motion[slot]), want, atol=2e-4)
        np.testing.assert_allclose(res.frame_twist(i), 0.5 * np.asarray(kfs.motion[slot]), rtol=1e-6)
    assert len(res.kf_frames) >= 2 and np.abs(np.asarray(kfs.motion[1])).max() > 1e-3
    j = next(i for i in range(1, 5) if i not in res.kf_frames)
    tw = res.frame_twist(j)
    assert np.abs(tw).max() > 1e-3
    a, b = res.render_frame(j), res.render(res.poses_c2w[j])
    assert np.abs(np.asarray(a.color) - np.asarray(b.color)).max() > 1e-3  # the shutter is rendered
    off = dataclasses.replace(res, config=cfg.replace(map_rolling_shutter=False))
    assert off.frame_twist(j) is None


def test_shear_keeps_off_screen_splats_off_screen():
    """Splats 2.4 cm in front of the camera and 100 focal lengths to the side (the synthetic
    room's side walls at frame 20): culled without the shutter, they must stay off the
    image with it. The shear uses the covariance's clamped Jacobian and is clipped; the
    unclamped shear gave them radii of 1.5 million pixels (0.15 mean colour error against
    the exact rows over the whole image)."""
    from udgs_jax.data.tum import calibration
    from udgs_jax.splatting.projection import project

    cam = calibration("freiburg3")[0]
    means = jnp.asarray([[2.697, -1.780, 0.0237], [-2.304, 0.865, 0.0250], [0.1, 0.05, 2.0]], jnp.float32)
    n = len(means)
    args = (means, jnp.full((n, 3), 0.0098, jnp.float32), jnp.tile(jnp.asarray([1.0, 0, 0, 0], jnp.float32), (n, 1)),
            jnp.full((n,), 0.98, jnp.float32))
    tw = jnp.asarray([0.0095, 0.0023, -0.0042, -0.0013, -0.0107, 0.0010], jnp.float32)
    r0 = np.asarray(project(*args, cam, jnp.eye(4)).radii)
    r1 = np.asarray(project(*args, cam, jnp.eye(4), rs_twist=tw).radii)
    assert r0[0] == r0[1] == 0 and r0[2] > 0
    assert r1[0] == r1[1] == 0 and r1[2] <= 1.3 * r0[2] + 1, (r0, r1)
