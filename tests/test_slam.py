"""End-to-end and unit tests of the SLAM system (udgs_jax.slam, udgs_jax.gaussians)."""
from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax import gaussians as G
from udgs_jax.data.tum import Frame
from udgs_jax.geometry import Camera, se3_exp
from udgs_jax.slam import SlamConfig, SlamError, map_step, run, track_step
from udgs_jax.slam import keyframes as KF
from udgs_jax.splatting import render

CAM = Camera(70.0, 70.0, 39.5, 29.5, 80, 60)


def _scene(seed: int = 0):
    """A textured box room of small opaque Gaussians: back wall, floor, two boxes."""
    rng = np.random.default_rng(seed)
    pts, cols = [], []

    def plane(origin, u, v, nu, nv, base):
        a, b = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv))
        p = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        # smooth texture + random blotches: gradients everywhere
        c = base + 0.25 * np.sin(7 * a.reshape(-1, 1) + np.array([0, 2, 4])) * np.cos(5 * b.reshape(-1, 1))
        c += 0.2 * rng.uniform(-1, 1, (p.shape[0], 3))
        pts.append(p)
        cols.append(np.clip(c, 0.05, 0.95))

    plane(np.array([-1.6, -1.2, 2.0]), np.array([3.2, 0, 0]), np.array([0, 2.4, 0]), 110, 83, np.array([0.5, 0.4, 0.3]))
    plane(np.array([-1.6, 0.7, 0.6]), np.array([3.2, 0, 0]), np.array([0, 0, 1.4]), 110, 48, np.array([0.3, 0.5, 0.4]))
    plane(np.array([-0.7, -0.3, 1.2]), np.array([0.4, 0, 0]), np.array([0, 0.5, 0]), 16, 20, np.array([0.7, 0.3, 0.3]))
    plane(np.array([0.3, -0.2, 1.5]), np.array([0.5, 0, 0]), np.array([0, 0.4, 0]), 18, 15, np.array([0.2, 0.3, 0.7]))
    p = np.concatenate(pts).astype(np.float32)
    c = np.concatenate(cols).astype(np.float32)
    n = len(p)
    return dict(means=p, scales=np.full((n, 3), 0.02, np.float32), quats=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
                colors=c, opacities=np.full((n,), 0.99, np.float32))


def _trajectory(n: int):
    """Camera-to-world poses: a smooth sideways/forward move with a little rotation."""
    poses = []
    for k in range(n):
        tau = np.array([0.02 * k, -0.006 * k, 0.012 * k, 0.004 * k, -0.006 * k, 0.002 * k])
        poses.append(np.asarray(se3_exp(jnp.asarray(tau, jnp.float32)), np.float64))
    return poses


def synthetic_frames(n: int = 8, seed: int = 0):
    sc = _scene(seed)
    frames = []
    for k, T_wc in enumerate(_trajectory(n)):
        out = render(sc["means"], sc["scales"], sc["quats"], sc["colors"], sc["opacities"], CAM,
                     jnp.asarray(np.linalg.inv(T_wc), jnp.float32))
        a = np.asarray(out.alpha)
        depth = np.where(a > 0.5, np.asarray(out.depth) / np.maximum(a, 1e-6), 0.0).astype(np.float32)
        rgb = (np.clip(np.asarray(out.color), 0, 1) * 255).round().astype(np.uint8)
        frames.append(Frame(k, 0.1 * k, rgb, depth, T_wc, np.ones((CAM.height, CAM.width), bool), CAM))
    return frames


FAST = dict(progress=False, init_pose="gt", depth_filter=False, lambda_color=0.3, track_iters=60, track_min_iters=10,
            track_lr_trans=0.003, track_lr_rot=0.003, init_iters=150, map_iters_kf=15, map_iters_frame=1,
            capacity=8192, kf_max_interval=3, insert_cell_max=2, insert_cell_min=1, track_scale=1.0)


@pytest.fixture(scope="module")
def frames():
    return synthetic_frames(8)


def _ate(res, frames):
    gt = np.stack([f.pose_c2w for f in frames])
    e = res.poses_c2w[:, :3, 3] - gt[:, :3, 3]
    return float(np.sqrt((e ** 2).sum(1).mean()))


def test_synthetic_end_to_end(frames):
    """Recovered trajectory matches the known one (GT first pose, exact depth, no alignment)."""
    n_track, n_map = track_step._cache_size(), map_step._cache_size()
    res = run(frames, SlamConfig(**FAST))
    ate = _ate(res, frames)
    motion = np.linalg.norm(frames[-1].pose_c2w[:3, 3] - frames[0].pose_c2w[:3, 3])
    assert motion > 0.1
    assert ate < 0.01, f"ATE {ate * 100:.2f} cm"
    rot_err = [np.degrees(np.arccos(np.clip((np.trace(p[:3, :3].T @ f.pose_c2w[:3, :3]) - 1) / 2, -1, 1)))
               for p, f in zip(res.poses_c2w, frames)]
    assert max(rot_err) < 0.5
    assert res.stats["keyframes"] >= 2 and not res.diverged
    # compile once: one new cache entry per jitted step for the whole run
    assert track_step._cache_size() - n_track <= 1
    assert map_step._cache_size() - n_map <= 1
    # the map renders the last frame well
    out = res.render(res.poses_c2w[-1])
    err = np.abs(np.asarray(out.color) - frames[-1].rgb / 255.0).mean()
    assert err < 0.08


def test_synthetic_fails_without_tracking(frames):
    """The end-to-end check has teeth: no tracking (and no motion model) -> large error."""
    res = run(frames, SlamConfig(**{**FAST, "track_iters": 0, "const_velocity": False}))
    assert _ate(res, frames) > 0.03


def test_synthetic_fails_without_mapping(frames):
    """A map that is never optimised (broken mapping, no closing refinement) is measurably
    worse at rendering."""
    good = run(frames[:4], SlamConfig(**FAST))
    bad = run(frames[:4], SlamConfig(**{**FAST, "init_iters": 0, "map_iters_kf": 0, "map_iters_frame": 0,
                                         "final_refine_iters": 0, "lr_colors": 0.0}))
    def err(res):
        out = res.render(frames[0].pose_c2w)
        return np.abs(np.asarray(out.color) - frames[0].rgb / 255.0).mean()
    # seeding alone already renders the frame well (udgs_jax/seeding.py); mapping still
    # has to take a measurable part of the remaining error off
    assert err(good) < 0.9 * err(bad)


def test_capacity_growth_in_run(frames, caplog):
    n_map = map_step._cache_size()
    with caplog.at_level(logging.INFO):
        res = run(frames[:4], SlamConfig(**{**FAST, "capacity": 256, "kf_capacity": 1}))
    assert res.stats["grow_events"] >= 2
    assert res.gmap.capacity >= 512 and res.state.kfs.capacity >= 2
    assert any("capacity" in r.getMessage() for r in caplog.records)
    assert _ate(res, frames[:4]) < 0.01


def test_nan_depth_names_frame(frames):
    bad = list(frames[:3])
    f = bad[2]
    d = f.depth.copy()
    d[3, 4] = np.nan
    bad[2] = Frame(f.index, f.timestamp, f.rgb, d, f.pose_c2w, f.valid_mask, f.camera)
    with pytest.raises(SlamError, match="frame 2.*non-finite"):
        run(bad, SlamConfig(**FAST))
    empty = [frames[0]]
    f = frames[0]
    empty[0] = Frame(0, 0.0, f.rgb, np.zeros_like(f.depth), f.pose_c2w, f.valid_mask, f.camera)
    with pytest.raises(SlamError, match="frame 0.*valid depth"):
        run(empty, SlamConfig(**FAST))


def test_missing_depth_mid_sequence_tracks_on_colour(frames, caplog):
    """A frame without depth (as fr3_teddy's frame 133) is tracked on colour, never a keyframe."""
    seq = list(frames[:5])
    f = seq[2]
    seq[2] = Frame(f.index, f.timestamp, f.rgb, None, f.pose_c2w, f.valid_mask, f.camera)
    with caplog.at_level(logging.WARNING):
        res = run(seq, SlamConfig(**FAST))
    assert 2 not in res.kf_frames
    assert not res.frame_info[2]["has_depth"]
    assert any("no depth" in r.getMessage() for r in caplog.records)
    # Colour alone constrains that frame less (1.3 cm measured vs ~0.5 cm with depth).
    assert _ate(res, seq) < 0.02


# ---------------------------------------------------------------------------------------
# unit tests


def test_keyframe_rule():
    a = np.zeros(100, bool)
    a[:50] = True
    same = a.copy()
    shifted = np.zeros(100, bool)
    shifted[20:70] = True  # IoU 30/70
    kw = dict(iou_thresh=0.9, min_dist=0.05, max_dist=0.08)
    assert not KF.is_keyframe(a, same, 0.01, 1.0, 1, **kw)[0]
    assert not KF.is_keyframe(a, shifted, 0.01, 1.0, 1, **kw)[0]  # low IoU but tiny baseline
    assert KF.is_keyframe(a, shifted, 0.06, 1.0, 1, **kw)[0]  # low IoU and baseline
    assert not KF.is_keyframe(a, same, 0.06, 1.0, 1, **kw)[0]  # baseline but full overlap
    assert KF.is_keyframe(a, same, 0.09, 1.0, 1, **kw)[0]  # large baseline
    assert not KF.is_keyframe(a, same, 0.09, 2.0, 1, **kw)[0]  # relative to median depth
    assert KF.is_keyframe(a, same, 0.0, 1.0, 5, max_interval=5, **kw)[0]
    assert KF.covisibility_iou(a, shifted) == pytest.approx(30 / 70)
    assert KF.overlap_coefficient(np.arange(10), np.arange(5, 30)) == pytest.approx(0.5)


def test_window_update():
    vis = {k: np.arange(100 * k, 100 * k + 150) for k in range(6)}
    vis[5] = np.arange(0, 150)  # the new keyframe overlaps kf 0 and 1 only
    centres = {k: np.array([0.1 * k, 0, 0]) for k in range(6)}
    win, removed = KF.update_window([4, 3, 2, 1, 0], 5, vis, centres, size=4, overlap_drop=0.3)
    assert win[0] == 5 and len(win) == 4
    assert removed and removed[0] in (2, 3, 4)  # no overlap with 5 -> dropped first
    # all overlapping: the farthest / most redundant (DSO score) goes
    vis2 = {k: np.arange(0, 100) for k in range(4)}
    centres2 = {0: np.array([0.0, 0, 0]), 1: np.array([0.01, 0, 0]), 2: np.array([1.0, 0, 0]), 3: np.array([1.1, 0, 0])}
    win2, removed2 = KF.update_window([2, 1, 0], 3, vis2, centres2, size=3)
    assert removed2 == [0] or removed2 == [1]


def _map_with(n, **kw):
    g = G.empty_map(8)
    new = {k: np.zeros((n,) + s, np.float32) for k, s in
           [("means", (3,)), ("log_scales", (3,)), ("quats", (4,)), ("colors", (3,)), ("opacity_logits", ())]}
    new["log_scales"][:] = np.log(0.01)
    new["quats"][:, 0] = 1
    for k, v in kw.items():
        new[k] = v
    return G.insert(g, new, 0, 0)


def test_insert_and_grow():
    g, slots, grown = _map_with(5)
    assert not grown and G.num_active(g) == 5 and list(slots) == [0, 1, 2, 3, 4]
    new = {k: np.asarray(v)[:5] for k, v in g.params().items()}
    g2, slots2, grown2 = G.insert(g, new, 1, 3)
    assert grown2 and g2.capacity == 16 and G.num_active(g2) == 10  # nothing dropped
    assert np.all(np.asarray(g2.kf_id)[slots2] == 1) and np.all(np.asarray(g2.birth_frame)[slots2] == 3)
    g3, _, _ = G.insert(G.empty_map(2), {k: np.repeat(v, 3, 0) for k, v in new.items()}, 0, 0)
    assert g3.capacity == 16 and G.num_active(g3) == 15
    # growth by another factor: 2 -> 8 -> 32 for 15 + 15
    g4, _, grown4 = G.insert(G.empty_map(2), {k: np.repeat(v, 3, 0) for k, v in new.items()}, 0, 0, growth=4)
    assert grown4 and g4.capacity == 32 and G.num_active(g4) == 15
    with pytest.raises(ValueError, match="growth"):
        G.insert(g, new, 0, 0, growth=1)
    # beyond FAST_GROWTH_LIMIT the map doubles: 2 -> 8 (x4) -> 16 (x2)
    limit, G.FAST_GROWTH_LIMIT = G.FAST_GROWTH_LIMIT, 8
    try:
        g5, _, _ = G.insert(G.empty_map(2), {k: np.repeat(v, 3, 0) for k, v in new.items()}, 0, 0, growth=4)
    finally:
        G.FAST_GROWTH_LIMIT = limit
    assert g5.capacity == 16 and G.num_active(g5) == 15
    # optimizer state follows
    from udgs_jax.slam.state import gauss_optimizer, grow_opt_state
    cfg = SlamConfig()
    st = gauss_optimizer(cfg).init(g.params())
    st2 = grow_opt_state(gauss_optimizer(cfg), st, g2.params())
    shapes = {x.shape for x in jax.tree.leaves(st2) if x.ndim >= 1}
    assert (16, 3) in shapes and (8, 3) not in shapes


def test_prune_mask():
    g, _, _ = _map_with(5)
    d = G.to_numpy(g)
    d["n_obs"][:5] = [0, 2, 3, 10, 10]
    d["opacity_logits"][3] = -6.0  # transparent
    d["log_scales"][4, 1] = np.log(2.0)  # huge
    g = G.from_numpy(d)
    m = G.prune_mask(g, 10, min_obs=3, age=6, min_opacity=0.05, max_scale=0.5)
    assert list(np.flatnonzero(m)) == [0, 1, 3, 4]
    young = G.prune_mask(g, 3, min_obs=3, age=6, min_opacity=0.05, max_scale=0.5)
    assert list(np.flatnonzero(young)) == [3, 4]  # too young to judge by observations
    g2 = G.remove(g, m)
    assert G.num_active(g2) == 1


def test_inactive_are_culled():
    g, _, _ = _map_with(3, means=np.array([[0, 0, 2.0]] * 3, np.float32))
    out = render(*G.activate(g), CAM, jnp.eye(4))
    assert np.asarray(out.visible)[:3].all() and not np.asarray(out.visible)[3:].any()
    # grads wrt the pose stay finite with inactive slots present
    from udgs_jax.geometry import retract
    gr = jax.grad(lambda t: render(*G.activate(g), CAM, retract(t, jnp.eye(4))).color.sum())(jnp.zeros(6))
    assert np.all(np.isfinite(gr))


def test_ply_roundtrip(tmp_path):
    g, _, _ = _map_with(4, colors=np.full((4, 3), 0.75, np.float32))
    n = G.save_ply(tmp_path / "m.ply", g)
    assert n == 4
    d = G.load_ply(tmp_path / "m.ply")
    assert len(d["x"]) == 4 and "f_rest_44" in d and "rot_3" in d
    np.testing.assert_allclose(d["f_dc_0"] * G.SH_C0 + 0.5, 0.75, rtol=1e-5)
    np.testing.assert_allclose(np.exp(d["scale_0"]), 0.01, rtol=1e-5)
