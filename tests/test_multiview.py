"""The multi-view depth sweep (udgs_jax.depth.multiview): its cost volume against the slow
float64 reference, and the depth it recovers on an exactly rendered scene whose prior is
wrong in shape (a board in front of a wall, the prior putting both at one depth)."""
import numpy as np
import jax.numpy as jnp
import pytest
from hypothesis import given, settings, strategies as st

from udgs_jax.depth import multiview as MV
from udgs_jax.geometry import Camera


def _texture(x, y, seed):
    """Grey texture on a plane's coordinates (metres): a sum of sinusoids (smooth, exact)."""
    rng = np.random.default_rng(seed)
    g = np.full(np.shape(x), 0.5)
    for _ in range(12):
        f = rng.uniform(20, 90, 2) * rng.choice([-1, 1], 2)
        g += 0.04 * np.sin(f[0] * x + f[1] * y + rng.uniform(0, 6.3))
    return np.clip(g, 0, 1)


def _render(cam: Camera, T_cw: np.ndarray):
    """RGB [H, W, 3] and depth [H, W] of a wall at z = 2.4 (world) with a board at z = 1.2
    covering x in [-0.3, 0.2], y in [-0.25, 0.3], by ray casting."""
    H, W = cam.height, cam.width
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d_c = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, float)], -1)
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    o = -R.T @ t
    d_w = d_c @ R  # rows: R^T d
    img = np.zeros((H, W)); depth = np.zeros((H, W))
    hit = np.zeros((H, W), bool)
    for z0, seed, box in ((1.2, 1, (-0.3, 0.2, -0.25, 0.3)), (2.4, 2, None)):
        s = (z0 - o[2]) / d_w[..., 2]
        p = o + s[..., None] * d_w
        inside = s > 0
        if box is not None:
            inside &= (p[..., 0] > box[0]) & (p[..., 0] < box[1]) & (p[..., 1] > box[2]) & (p[..., 1] < box[3])
        take = inside & ~hit
        img[take] = _texture(p[..., 0], p[..., 1], seed)[take]
        depth[take] = s[take]  # the camera-space z of the hit (d_c has z = 1)
        hit |= take
    return np.repeat(img[..., None], 3, -1).astype(np.float32), depth.astype(np.float32)


def _pose(tx, ty, tz=0.0):
    T = np.eye(4)
    T[:3, 3] = -np.array([tx, ty, tz])  # camera at (tx, ty, tz), looking down +z
    return T


CAM = Camera(140.0, 140.0, 63.5, 47.5, 128, 96)


@pytest.fixture(scope="module")
def scene():
    T_ref = _pose(0.0, 0.0)
    T_src = [_pose(0.08, 0.0), _pose(-0.07, 0.02), _pose(0.03, -0.08)]
    ref, depth = _render(CAM, T_ref)
    srcs = np.stack([_render(CAM, T)[0] for T in T_src])
    T_sr = np.stack([T @ np.linalg.inv(T_ref) for T in T_src]).astype(np.float32)
    # the prior's shape error: the board and the wall at nearly one depth, the wall short
    prior = np.where(depth < 1.8, depth * 1.25, depth * 0.6).astype(np.float32)
    return ref, srcs, T_sr, depth, prior


def test_box_sum_matches_window_sums():
    x = np.random.default_rng(0).random((7, 9)).astype(np.float32)
    got = np.asarray(MV.box_sum(jnp.asarray(x), 2))
    want = np.array([[x[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3].sum() for j in range(9)] for i in range(7)])
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_gaussian_blur_is_the_zero_padded_convolution():
    x = np.random.default_rng(1).random((13, 17)).astype(np.float32)
    sigma = 1.7
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    xp = np.pad(x.astype(np.float64), r)
    want = np.array([[np.sum(np.outer(k, k) * xp[i:i + 2 * r + 1, j:j + 2 * r + 1]) for j in range(17)]
                     for i in range(13)])
    np.testing.assert_allclose(np.asarray(MV.gaussian_blur(jnp.asarray(x), sigma)), want, rtol=1e-5, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 5), data=st.data())
def test_best_mean_is_the_mean_of_the_smallest_finite(n, data):
    nb = data.draw(st.integers(1, n))
    vals = data.draw(st.lists(st.sampled_from([0.0, 0.1, 0.5, 0.5, 1.3, 2.0, np.inf]), min_size=n * 6, max_size=n * 6))
    c = np.asarray(vals, np.float32).reshape(n, 6)
    got = np.asarray(MV._best_mean(jnp.asarray(c), nb))
    for j in range(6):
        fin = np.sort(c[:, j][np.isfinite(c[:, j])])[:nb]
        want = fin.mean() if fin.size else np.inf
        assert got[j] == pytest.approx(want, rel=1e-6), (c[:, j], nb)


@pytest.mark.parametrize("n_src", [2, 3])
def test_cost_volume_matches_float64_reference(n_src):
    # with 3 sources the mean is over the best 2 of them, with 2 over both
    cam = Camera(40.0, 40.0, 11.5, 9.5, 24, 20)
    ref, depth = _render(cam, _pose(0, 0))
    T_src = [_pose(0.1, 0.0), _pose(-0.05, 0.05), _pose(0.02, -0.09)][:n_src]
    srcs = np.stack([_render(cam, T)[0] for T in T_src])
    T_sr = np.stack([T @ np.linalg.inv(_pose(0, 0)) for T in T_src]).astype(np.float32)
    prior = (depth * 1.3).astype(np.float32)
    valid = depth > 0
    got = np.asarray(MV.cost_volume(jnp.asarray(ref), jnp.asarray(srcs), jnp.asarray(T_sr), jnp.asarray(prior),
                                    jnp.asarray(valid), cam, n_hyp=7, s_max=2.0, radius=2))
    want, _ = MV.sweep_depth_reference(ref, srcs, T_sr, prior, valid, cam, n_hyp=7, s_max=2.0, radius=2)
    fin = np.isfinite(want)
    assert fin.mean() > 0.5
    np.testing.assert_array_equal(np.isfinite(got), fin)
    np.testing.assert_allclose(got[fin], want[fin], atol=2e-3)


def test_sweep_recovers_the_depth_the_prior_got_wrong(scene):
    ref, srcs, T_sr, depth, prior = scene
    valid = jnp.asarray(depth > 0)
    r = MV.sweep_depth(jnp.asarray(ref), jnp.asarray(srcs), jnp.asarray(T_sr), jnp.asarray(prior), valid, CAM)
    conf = np.asarray(r.confident)
    err = np.abs(np.asarray(r.depth) - depth) / depth
    assert conf.mean() > 0.2, conf.mean()
    assert np.median(err[conf]) < 0.01 and (err[conf] < 0.05).mean() > 0.95
    # both surfaces are found, not only the one the prior is nearer to (the far wall's
    # disparities are half the board's: fewer of its pixels pass the uniqueness test)
    for surf, frac in ((depth < 1.8, 0.4), (depth > 1.8, 0.08)):
        assert (conf & surf).sum() > frac * surf.sum()
    # where it is not confident, the prior is returned as it was
    np.testing.assert_array_equal(np.asarray(r.depth)[~conf], prior[~conf])
    fixed, corr = MV.corrected_prior(jnp.asarray(prior), valid, r, sigma=6.0)
    rel = lambda d: float(np.mean(np.abs(np.asarray(d) - depth) / depth))
    assert rel(fixed) < 0.3 * rel(prior), (rel(fixed), rel(prior))
    np.testing.assert_allclose(np.asarray(fixed)[conf], np.asarray(r.depth)[conf], rtol=1e-5)


def test_corrected_prior_keeps_the_scale_when_asked():
    """``keep_scale``: the sweep's overall factor (the scale of the poses it triangulated
    with) is taken out, its shape correction kept; without it both pass into the depth."""
    H, W = 40, 50
    prior = jnp.full((H, W), 2.0, jnp.float32)
    valid = jnp.ones((H, W), bool).at[:, -3:].set(False)
    conf = np.zeros((H, W), bool)
    conf[5:35, 5:45] = True
    factor = np.ones((H, W), np.float32)
    factor[:, :30] = 1.04  # 25 of the 40 confident columns: the sweep's scale (a baseline 4 % long)
    factor[:, 30:] = 1.04 * 1.3  # the rest: a region the prior puts 30 % too near
    sw = MV.SweepResult(jnp.asarray(2.0 * factor), jnp.asarray(conf), jnp.zeros((H, W)), jnp.asarray(factor))
    plain, _ = MV.corrected_prior(prior, valid, sw, sigma=3.0)
    kept, corr = MV.corrected_prior(prior, valid, sw, sigma=3.0, keep_scale=True)
    np.testing.assert_allclose(np.asarray(plain)[conf], 2.0 * factor[conf], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(kept)[conf], 2.0 * factor[conf] / 1.04, rtol=1e-6)
    assert abs(float(np.median(np.asarray(corr)[conf]))) < 1e-6
    np.testing.assert_array_equal(np.asarray(kept)[~np.asarray(valid)], 2.0)
    # a sweep that sees only the scale changes nothing
    sw1 = sw._replace(factor=jnp.full((H, W), 1.07, jnp.float32))
    np.testing.assert_allclose(np.asarray(MV.corrected_prior(prior, valid, sw1, sigma=3.0, keep_scale=True)[0]), 2.0,
                               rtol=1e-6)
    # and with nothing confident the prior stands
    sw0 = sw._replace(confident=jnp.zeros((H, W), bool))
    np.testing.assert_array_equal(np.asarray(MV.corrected_prior(prior, valid, sw0, sigma=3.0, keep_scale=True)[0]), 2.0)


def test_no_parallax_no_confidence(scene):
    """Sources at the reference's own centre (pure rotation) cannot measure depth."""
    ref, _, _, depth, prior = scene
    T = np.eye(4)
    c, s = np.cos(0.03), np.sin(0.03)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    srcs = np.stack([_render(CAM, T @ _pose(0, 0))[0]] * 2)
    T_sr = np.stack([T, T]).astype(np.float32)
    r = MV.sweep_depth(jnp.asarray(ref), jnp.asarray(srcs), jnp.asarray(T_sr), jnp.asarray(prior),
                       jnp.asarray(depth > 0), CAM)
    assert not np.asarray(r.confident).any()


def test_one_source_is_not_enough(scene):
    """A pixel needs two sources that agree: with one taking part nothing is confident."""
    ref, srcs, T_sr, depth, prior = scene
    r = MV.sweep_depth(jnp.asarray(ref), jnp.asarray(srcs), jnp.asarray(T_sr), jnp.asarray(prior),
                       jnp.asarray(depth > 0), CAM, src_ok=jnp.asarray([True, False, False]))
    assert not np.asarray(r.confident).any()


@pytest.mark.parametrize("keep_scale", [False, True])
def test_slam_keyframes_take_the_swept_depth(keep_scale):
    """``kf_depth_mvs`` in a run over the ray-cast scene: the prior puts the board and the
    wall at the wrong depth ratio; the keyframes that have two earlier keyframes (or two
    later ones) to sweep against store a depth much nearer the truth, and the run reports
    how much of it the sweep was sure of. The poses are the ground truth (``oracle_poses``): the test is of the
    keyframe path, not of tracking against a map seeded from a wrong prior. With
    ``mvs_keep_scale_q`` 0 the sweep corrects the shape only: the error is measured after the
    best scale for each keyframe (the prior's scale is the alignment's, off here)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_slam import FAST  # noqa: E402

    from udgs_jax.data.tum import Frame
    from udgs_jax.slam import SlamConfig, run

    frames = []
    for k in range(9):
        T_cw = _pose(0.025 * k, 0.008 * k)
        rgb, depth = _render(CAM, T_cw)
        frames.append(Frame(k, 0.1 * k, (rgb * 255).round().astype(np.uint8), depth, np.linalg.inv(T_cw),
                            np.ones((CAM.height, CAM.width), bool), CAM))
    bad = lambda fr: np.where(fr.depth < 1.8, fr.depth * 1.25, fr.depth * 0.6).astype(np.float32)  # noqa: E731
    # the agreement test judges depth by the prior, which is wrong here by design
    # capacity: the map reaches 15k Gaussians by frame 6; starting there compiles each step once
    cfg = SlamConfig(**FAST).replace(kf_depth_mvs=True, lost_agreement=0.0, kf_depth_fuse=False, oracle_poses=True,
                                     optimize_kf_poses=False, capacity=32768,
                                     mvs_keep_scale_q=0.0 if keep_scale else 2.0)
    res = run(frames, cfg, bad)
    assert not res.diverged
    kf = [f for f in res.frame_info if f.get("keyframe") and "mvs_confident" in f]
    assert kf and all(0.0 <= f["mvs_confident"] <= 1.0 for f in kf)
    # swept when made (two earlier keyframes) or again later (two keyframes after it)
    n = len(res.kf_frames)
    late = [(slot, fi) for slot, fi in enumerate(res.kf_frames) if slot >= 2 or slot <= n - 3]
    assert len(late) >= 2 and late[0][0] == 0
    for slot, fi in late:
        true = frames[fi].depth
        def err(d):
            if keep_scale:  # the shape's error: d at its best scale (the median ratio)
                d = d * np.median(true / d)
            return float(np.mean(np.abs(d - true) / true))
        stored = np.asarray(res.state.kfs.depth[slot])
        assert err(stored) < 0.5 * err(bad(frames[fi])), (fi, err(stored), err(bad(frames[fi])))


def test_reduced_sweep_recovers_the_depth_at_full_resolution(scene):
    """The sweep on 2x2 block means, brought back to full resolution: still the true depth
    where sure, the prior elsewhere."""
    ref, srcs, T_sr, depth, prior = scene
    valid = jnp.asarray(depth > 0)
    r = MV.sweep_depth_reduced(jnp.asarray(ref), jnp.asarray(srcs), jnp.asarray(T_sr), jnp.asarray(prior), valid,
                               CAM, 2, radius=3)
    assert r.depth.shape == depth.shape
    conf = np.asarray(r.confident)
    err = np.abs(np.asarray(r.depth) - depth) / depth
    assert conf.mean() > 0.1, conf.mean()
    # a block straddling the board's edge takes one factor for both sides: those few pixels
    # are off by the prior's error there, so the bound is on the share, not on every pixel
    assert np.median(err[conf]) < 0.02 and (err[conf] < 0.05).mean() > 0.9
    np.testing.assert_array_equal(np.asarray(r.depth)[~conf], prior[~conf])
    with pytest.raises(ValueError, match="divisible"):
        MV.sweep_depth_reduced(jnp.asarray(ref), jnp.asarray(srcs), jnp.asarray(T_sr), jnp.asarray(prior), valid,
                               CAM, 5)


def test_multiview_check_on_real_frames(shared_dir, capsys):
    """experiments.multiview_check on one fr1_xyz frame: the sweep with ground-truth poses is
    sure of part of the frame, right there, and shrinks the simulated shape error."""
    from experiments.multiview_check import main

    data = shared_dir / "data" / "tum"
    if not (data / "rgbd_dataset_freiburg1_xyz").is_dir():
        pytest.skip("fr1_xyz not in the shared data")
    assert main(["--seq", "fr1_xyz", "--data", str(data), "--frames", "24", "--gap", "4"]) == 0
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines()
            if line.startswith("| 24 |")]
    assert len(rows) == 2
    sim = [c.strip() for c in rows[0]]
    assert "simulated" in sim[1]
    confident, median_err, within, rel_prior, rel_fixed = map(float, sim[2:])
    # measured: 0.104, 0.040, 0.768 (fr1_xyz: the undistorted, rolling-shutter camera matches
    # less well than fr3_teddy's, multiview.md)
    assert confident > 0.05 and median_err < 0.06 and within > 0.6
    assert rel_fixed < 0.8 * rel_prior


@pytest.mark.parametrize("smooth", [0.0, 6.0])
def test_reseat_moves_a_keyframes_own_gaussians_along_its_rays(smooth):
    """``mvs_reseat``: after keyframe 0's depth target goes from ``d_old`` to ``d_new``, each
    Gaussian it seeded sits at ``d_new / d_old`` (at its pixel) times its old camera-space
    position, on the same pixel, its size scaled alike; other keyframes' Gaussians, inactive
    slots and Gaussians over pixels without depth stay where they were. Smoothed
    (``mvs_reseat_sigma``), a constant ratio stays that constant up to the hole's edge."""
    from udgs_jax.slam import SlamConfig
    from udgs_jax.slam.new_keyframe import reseat_gaussians
    from udgs_jax.slam.state import init_state

    rng = np.random.default_rng(0)
    cfg = SlamConfig(capacity=64)
    state = init_state(CAM, cfg)
    # keyframe 0 somewhere off the origin, turned a little
    a = 0.2
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.1, -0.05, 0.3]
    n = 40
    u = rng.uniform(2, CAM.width - 3, n)
    v = rng.uniform(2, CAM.height - 3, n)
    z = rng.uniform(1.0, 3.0, n)
    pc = np.stack([(u - CAM.cx) / CAM.fx * z, (v - CAM.cy) / CAM.fy * z, z], -1)
    means = np.zeros((64, 3), np.float32)
    means[:n] = (pc - T[:3, 3]) @ T[:3, :3]
    kf_id = np.full(64, -1, np.int32)
    kf_id[:n] = np.where(np.arange(n) % 4 == 3, 1, 0)
    active = np.zeros(64, bool)
    active[:n] = np.arange(n) != 5  # slot 5: kf 0's, but free
    log_s = np.full((64, 3), -4.0, np.float32)
    g = state.gmap.replace(means=jnp.asarray(means), kf_id=jnp.asarray(kf_id), active=jnp.asarray(active),
                           log_scales=jnp.asarray(log_s))
    state = state.replace(gmap=g, kfs=state.kfs.replace(poses=state.kfs.poses.at[0].set(jnp.asarray(T, jnp.float32))))
    d_old = np.full((CAM.height, CAM.width), 2.0, np.float32)
    if smooth:
        ratio = np.full((CAM.height, CAM.width), 1.25)
    else:
        ratio = np.where(np.arange(CAM.width)[None, :] < CAM.width // 2, 1.3, 0.7) * np.ones((CAM.height, 1))
    d_new = (d_old * ratio).astype(np.float32)
    d_new[: CAM.height // 4] = 0.0  # no depth there: nothing to follow
    out, moved = reseat_gaussians(state, 0, jnp.asarray(d_old), jnp.asarray(d_new), CAM, smooth=smooth)
    new_means = np.asarray(out.gmap.means, np.float64)
    new_pc = new_means[:n] @ T[:3, :3].T + T[:3, 3]
    iu, iv = np.rint(u).astype(int), np.rint(v).astype(int)
    follow = active[:n] & (kf_id[:n] == 0) & (iv >= CAM.height // 4)
    r = np.where(follow, ratio[iv, iu], 1.0)
    assert moved == int(follow.sum()) > 10
    np.testing.assert_allclose(new_pc, pc * r[:, None], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.gmap.log_scales)[:n], log_s[:n] + np.log(r)[:, None], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(out.gmap.means)[n:], means[n:])


def _seeded_depth_error(res, frames, slot: int) -> float:
    """Median |z - z_true| / z_true of the Gaussians keyframe ``slot`` seeded, in its view."""
    g = res.state.gmap
    sel = np.asarray(g.active) & (np.asarray(g.kf_id) == slot)
    T = np.asarray(res.state.kfs.poses[slot], np.float64)
    pc = np.asarray(g.means, np.float64)[sel] @ T[:3, :3].T + T[:3, 3]
    iu = np.clip(np.rint(CAM.fx * pc[:, 0] / pc[:, 2] + CAM.cx).astype(int), 0, CAM.width - 1)
    iv = np.clip(np.rint(CAM.fy * pc[:, 1] / pc[:, 2] + CAM.cy).astype(int), 0, CAM.height - 1)
    true = frames[res.kf_frames[slot]].depth[iv, iu]
    return float(np.median(np.abs(pc[:, 2] - true) / true))


@pytest.mark.parametrize("reseat", [pytest.param(False, marks=pytest.mark.slow), True])
def test_slam_reseat_moves_the_first_keyframes_gaussians(reseat):
    """``mvs_reseat`` in a run over the ray-cast scene with an unreliable prior (the board
    and the wall at the wrong depth ratio, 25 and 40 % off): the first keyframe cannot be
    swept when it is made, so its Gaussians start at the prior's wrong depths; once it is
    swept again they follow, and end much nearer the true surface than mapping alone
    brings them (measured: median error 0.075 with, 0.39 without; the run without is
    marked slow)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_slam import FAST  # noqa: E402

    from udgs_jax.data.tum import Frame
    from udgs_jax.slam import SlamConfig, run

    frames = []
    for k in range(9):
        T_cw = _pose(0.025 * k, 0.008 * k)
        rgb, depth = _render(CAM, T_cw)
        frames.append(Frame(k, 0.1 * k, (rgb * 255).round().astype(np.uint8), depth, np.linalg.inv(T_cw),
                            np.ones((CAM.height, CAM.width), bool), CAM))
    bad = lambda fr: np.where(fr.depth < 1.8, fr.depth * 1.25, fr.depth * 0.6).astype(np.float32)  # noqa: E731
    cfg = SlamConfig(**FAST).replace(kf_depth_mvs=True, lost_agreement=0.0, kf_depth_fuse=False, oracle_poses=True,
                                     optimize_kf_poses=False, mvs_keep_scale_q=2.0, mvs_reseat=reseat,
                                     capacity=32768)  # as in the test above: each step compiles once
    res = run(frames, cfg, bad)
    assert len(res.kf_frames) >= 3
    moved = [f.get("resweep_reseated", 0) for f in res.frame_info if f.get("keyframe")]
    err = _seeded_depth_error(res, frames, 0)
    if reseat:
        assert sum(moved) > 0
        assert err < 0.15, err
    else:
        assert sum(moved) == 0
        assert err > 0.25, err  # mapping alone leaves them near the prior's depths
