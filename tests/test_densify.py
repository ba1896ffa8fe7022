"""Adaptive density control (udgs_jax.densify) and the view-space gradient statistic."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.densify import SPLIT_SHRINK, densify
from udgs_jax.geometry import Camera
from udgs_jax.splatting import render

CAM = Camera(50.0, 50.0, 31.5, 23.5, 64, 48)


def _map(n=4, scale=0.01):
    g = G.empty_map(8)
    d = G.to_numpy(g)
    d["active"][:n] = True
    d["means"][:n] = np.array([[0.1 * i, 0.0, 2.0] for i in range(n)], np.float32)
    d["log_scales"][:n] = np.log(scale)
    d["colors"][:n] = 0.5
    d["opacity_logits"][:n] = 2.0
    return G.from_numpy(d)


def test_means2d_offset_gradient_is_the_screen_space_gradient():
    """d loss / d offset equals the gradient w.r.t. the projected centre: shifting the image
    target by one pixel to the right pulls the splat to the right."""
    means = jnp.array([[0.0, 0.0, 2.0]])
    args = (means, jnp.full((1, 3), 0.05), jnp.array([[1.0, 0, 0, 0]]), jnp.array([[1.0, 1.0, 1.0]]), jnp.array([0.9]))
    target = render(*args[:4], args[4], CAM, jnp.eye(4), means2d_offset=jnp.array([[3.0, 0.0]])).color

    def loss(off):
        return jnp.sum((render(*args, CAM, jnp.eye(4), means2d_offset=off).color - target) ** 2)

    g = jax.grad(loss)(jnp.zeros((1, 2)))
    assert g[0, 0] < 0 and abs(g[0, 1]) < 1e-3 * abs(g[0, 0])  # descent moves it right, not up or down
    eps = 1e-2
    fd = (loss(jnp.array([[eps, 0.0]])) - loss(jnp.array([[-eps, 0.0]]))) / (2 * eps)
    np.testing.assert_allclose(g[0, 0], fd, rtol=2e-2)
    np.testing.assert_allclose(render(*args, CAM, jnp.eye(4), means2d_offset=jnp.zeros((1, 2))).color,
                               render(*args, CAM, jnp.eye(4)).color)


def test_clone_small_split_large_and_reset():
    g = _map(4, scale=0.01)  # 0.01 m at 2 m with f = 50: 0.25 px -> small
    d = G.to_numpy(g)
    d["log_scales"][2] = np.log(0.2)  # 5 px: large
    d["grad2d_sum"][:4] = [1.0, 0.0, 1.0, 1.0]
    d["grad2d_count"][:4] = [2.0, 2.0, 2.0, 0.0]  # the last was never seen
    g = G.from_numpy(d)
    g2, info, grown = densify(g, CAM, np.eye(4), np.random.default_rng(0), grad_thresh=0.1, split_px=2.0, frame=7)
    assert (info.cloned, info.split) == (1, 1) and not grown
    a = np.asarray(g2.active)
    assert a.sum() == 4 + 1 + 2 - 1  # one clone, one split into two, the original removed
    s_act = np.exp(np.asarray(g2.log_scales)[a, 0])
    assert not np.any(np.isclose(s_act, 0.2))  # the split Gaussian itself is gone
    new = np.asarray(info.slots)
    np.testing.assert_allclose(np.asarray(g2.means)[new[0]], d["means"][0])  # the clone sits on its original
    halves = new[1:]
    np.testing.assert_allclose(np.exp(np.asarray(g2.log_scales)[halves]), 0.2 / SPLIT_SHRINK, rtol=1e-5)
    assert np.all(np.linalg.norm(np.asarray(g2.means)[halves] - d["means"][2], axis=1) < 1.0)  # samples of it
    assert np.all(np.asarray(g2.birth_frame)[new] == 7)
    assert float(np.abs(np.asarray(g2.grad2d_sum)).sum()) == 0 and float(np.asarray(g2.grad2d_count).sum()) == 0


def test_densify_cap_and_growth():
    g = _map(8, scale=0.01)
    d = G.to_numpy(g)
    d["grad2d_sum"][:8] = np.arange(8, dtype=np.float32)
    d["grad2d_count"][:8] = 1.0
    g = G.from_numpy(d)
    g2, info, grown = densify(g, CAM, np.eye(4), np.random.default_rng(0), grad_thresh=0.5, max_new=3)
    assert info.cloned == 3 and grown and g2.capacity == 16  # full map: capacity doubles
    np.testing.assert_allclose(np.asarray(g2.means)[info.slots], d["means"][[7, 6, 5]])  # largest gradients first


def test_map_step_accumulates_the_statistic():
    from udgs_jax.slam import SlamConfig, map_step
    from udgs_jax.slam.driver import _Mapper, prepare_frame
    from udgs_jax.slam.state import init_state
    from udgs_jax.data.tum import Frame

    rng = np.random.default_rng(0)
    rgb = (rng.uniform(0, 1, (48, 64, 3)) * 255).astype(np.uint8)
    depth = np.full((48, 64), 2.0, np.float32)
    fr = Frame(0, 0.0, rgb, depth, None, np.ones((48, 64), bool), CAM)
    cfg = SlamConfig(progress=False, depth_filter=False, capacity=4096, insert_cell_max=4, insert_cell_min=4)
    fd = prepare_frame(fr, depth, cfg)
    st = init_state(CAM, cfg)
    st, n = _Mapper(CAM, cfg).add_keyframe(st, fd, fd.depth, 0, np.eye(4), None, None)
    st2, _ = map_step(st, 3, CAM, cfg)
    cnt, s = np.asarray(st2.gmap.grad2d_count), np.asarray(st2.gmap.grad2d_sum)
    act = np.asarray(st2.gmap.active)
    assert act.sum() == n == 12 * 16
    np.testing.assert_allclose(cnt[act], 3 * cfg.map_views_per_iter)  # every view saw every Gaussian
    assert np.all(s[act] > 0) and np.all(s[~act] == 0) and np.all(cnt[~act] == 0)
