"""The FFI tile rasterizer against the dense pure-JAX reference and finite differences.

Values are compared in float32 and float64; gradients (all inputs and the pose tangent)
in float64 against the reference's autodiff and against central finite differences.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from udgs_jax import Camera, render
from udgs_jax.geometry import retract
from udgs_jax.splatting import project, rasterize, rasterize_reference, render_reference

CAM = Camera(fx=48.0, fy=50.0, cx=31.3, cy=23.7, width=64, height=48)


def random_scene(seed: int, n: int = 60, dtype=np.float64, spread: float = 1.0):
    rng = np.random.default_rng(seed)
    means = np.c_[rng.uniform(-spread, spread, (n, 2)), rng.uniform(1.5, 4.0, (n, 1))]
    scales = rng.uniform(0.03, 0.2, (n, 3))
    quats = rng.normal(size=(n, 4))
    colors = rng.uniform(0, 1, (n, 3))
    opacities = rng.uniform(0.1, 0.95, (n,))
    c = lambda a: np.asarray(a, dtype)  # noqa: E731
    return c(means), c(scales), c(quats), c(colors), c(opacities)


def pose(seed: int, dtype=np.float64, mag: float = 0.05):
    rng = np.random.default_rng(seed + 1000)
    tau = rng.normal(size=6) * mag
    return jnp.asarray(retract(jnp.asarray(tau, dtype), jnp.eye(4, dtype=dtype)))


render_j = jax.jit(render, static_argnums=5)
reference_j = jax.jit(render_reference, static_argnums=5)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def assert_outputs_close(a, b, atol):
    for k in ("color", "depth", "alpha"):
        np.testing.assert_allclose(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)), atol=atol, err_msg=k)
    np.testing.assert_array_equal(np.asarray(a.n_touched), np.asarray(b.n_touched))
    np.testing.assert_array_equal(np.asarray(a.radii), np.asarray(b.radii))


# --------------------------------------------------------------------------------------
# values


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_matches_reference_float32(seed):
    scene = random_scene(seed, n=150, dtype=np.float32)
    T = pose(seed, np.float32)
    out, ref = render_j(*scene, CAM, T), reference_j(*scene, CAM, T)
    assert_outputs_close(out, ref, atol=2e-5)
    assert float(jnp.mean(out.alpha)) > 0.2, "scene should cover the image"
    assert out.color.dtype == jnp.float32


def test_forward_matches_reference_float64(x64):
    scene = random_scene(3, n=150)
    T = pose(3)
    out, ref = render_j(*scene, CAM, T), reference_j(*scene, CAM, T)
    assert out.color.dtype == jnp.float64
    assert_outputs_close(out, ref, atol=1e-12)


def test_conventions_single_gaussian(x64):
    """One isotropic Gaussian: the pixel at its centre has alpha = o, colour c o, depth z o."""
    z = 2.0
    u, v = 20.0, 17.0  # integer point -> pixel (20, 17) sits exactly on the mean
    x, y = (u - CAM.cx) * z / CAM.fx, (v - CAM.cy) * z / CAM.fy
    means = jnp.array([[x, y, z]])
    s = 0.05
    out = render_j(means, jnp.full((1, 3), s), jnp.array([[1.0, 0, 0, 0]]), jnp.array([[0.2, 0.5, 0.9]]),
                   jnp.array([0.6]), CAM, jnp.eye(4))
    np.testing.assert_allclose(out.alpha[17, 20], 0.6, rtol=1e-12)
    np.testing.assert_allclose(out.color[17, 20], 0.6 * np.array([0.2, 0.5, 0.9]), rtol=1e-12)
    np.testing.assert_allclose(out.depth[17, 20], 0.6 * z, rtol=1e-12)
    # One pixel to the right: power = -0.5 conic_xx, with the EWA covariance built here in
    # numpy (isotropic Sigma3d = s^2 I, so Sigma2d = s^2 J J^T + 0.3 I).
    J = np.array([[CAM.fx / z, 0, -CAM.fx * x / z**2], [0, CAM.fy / z, -CAM.fy * y / z**2]])
    cov = s**2 * J @ J.T + 0.3 * np.eye(2)
    conic = np.linalg.inv(cov)
    np.testing.assert_allclose(out.alpha[17, 21], 0.6 * np.exp(-0.5 * conic[0, 0]), rtol=1e-9)
    np.testing.assert_allclose(out.alpha[18, 21], 0.6 * np.exp(-0.5 * conic.sum()), rtol=1e-9)
    lam = np.linalg.eigvalsh(cov).max()
    assert int(out.radii[0]) == int(np.ceil(3 * np.sqrt(lam)))
    assert bool(out.visible[0]) and int(out.n_touched[0]) > 0


def test_opaque_front_gaussian_hides_back_and_saturates():
    """alpha is clamped to 0.99 and pixels stop once T would fall below 1e-4."""
    means = jnp.array([[0.0, 0.0, 1.0]] * 3 + [[0.0, 0.0, 3.0]])
    scales = jnp.full((4, 3), 0.5)
    quats = jnp.tile(jnp.array([1.0, 0, 0, 0]), (4, 1))
    colors = jnp.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0]])
    op = jnp.array([1.0, 0.9, 0.8, 1.0])
    out = render_j(means, scales, quats, colors, op, CAM, jnp.eye(4))
    ref = reference_j(means, scales, quats, colors, op, CAM, jnp.eye(4))
    assert_outputs_close(out, ref, atol=1e-6)
    # Pixel (31, 24) is 0.3 px from the centres, where exp(power) ~ 1 - 2e-4. Alphas are
    # 0.99 (clamped from 1), 0.9, 0.8: T = 0.01 * 0.1 * 0.2 = 2e-4; the white one behind
    # would take T to 2e-6 < 1e-4, so the pixel stops before it.
    g = np.exp(-0.5 * (0.3**2 / (CAM.fx * 0.5) ** 2 + 0.3**2 / (CAM.fy * 0.5) ** 2))
    a1, a2 = 0.9 * g, 0.8 * g
    np.testing.assert_allclose(out.color[24, 31], [0.99, 0.01 * a1, 0.01 * (1 - a1) * a2], rtol=1e-4)
    np.testing.assert_allclose(out.alpha[24, 31], 1 - 0.01 * (1 - a1) * (1 - a2), rtol=1e-5)
    # At a corner the front splats are faint and the white one shows through.
    assert float(out.color[0, 0].min()) > 0.0 and int(out.n_touched[3]) > 0


# --------------------------------------------------------------------------------------
# gradients


def _loss(renderer, weights, means, scales, quats, colors, opacities, tau, T0):
    T = retract(tau, T0)
    out = renderer(means, scales, quats, colors, opacities, CAM, T)
    wc, wd, wa = weights
    return jnp.sum(out.color * wc) + jnp.sum(out.depth * wd) + jnp.sum(out.alpha * wa)


def _weights(seed, dtype):
    rng = np.random.default_rng(seed + 7)
    return (
        jnp.asarray(rng.normal(size=(CAM.height, CAM.width, 3)), dtype),
        jnp.asarray(rng.normal(size=(CAM.height, CAM.width)), dtype),
        jnp.asarray(rng.normal(size=(CAM.height, CAM.width)), dtype),
    )


ARGNAMES = ("means", "scales", "quats", "colors", "opacities", "tau")


@pytest.mark.parametrize("seed", [0, 5])
def test_gradients_match_reference_autodiff(x64, seed):
    scene = random_scene(seed, n=80)
    T0 = pose(seed)
    w = _weights(seed, jnp.float64)
    tau = jnp.zeros(6)
    argnums = tuple(range(1, 7))
    g = jax.jit(jax.grad(functools.partial(_loss, render, w), argnums=argnums))(*scene, tau, T0)
    gr = jax.jit(jax.grad(functools.partial(_loss, render_reference, w), argnums=argnums))(*scene, tau, T0)
    for name, a, b in zip(ARGNAMES, g, gr):
        scale = float(jnp.max(jnp.abs(b)))
        assert scale > 0, f"reference gradient w.r.t. {name} vanished: the scene is degenerate"
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-9 * scale, rtol=1e-7, err_msg=name)


def test_gradients_match_finite_differences(x64):
    """Central differences of the kernel itself, float64, on random directions per input."""
    scene = random_scene(11, n=40)
    T0 = pose(11)
    w = _weights(11, jnp.float64)
    args = list(scene) + [jnp.zeros(6)]
    f = jax.jit(lambda *a: _loss(render, w, *a, T0))
    grads = jax.jit(jax.grad(lambda *a: _loss(render, w, *a, T0), argnums=tuple(range(6))))(*args)
    rng = np.random.default_rng(0)
    eps = 1e-6
    for i, name in enumerate(ARGNAMES):
        for trial in range(2):
            d = jnp.asarray(rng.normal(size=np.shape(args[i])))
            plus = [a + eps * d if j == i else a for j, a in enumerate(args)]
            minus = [a - eps * d if j == i else a for j, a in enumerate(args)]
            fd = (float(f(*plus)) - float(f(*minus))) / (2 * eps)
            an = float(jnp.sum(grads[i] * d))
            assert abs(fd - an) <= 1e-4 * max(1.0, abs(fd)), f"{name}: fd {fd} vs analytic {an}"


def test_gradients_float32_catch_sign_errors():
    """The float32 kernel against the float32 reference: loose tolerance, still catches sign flips."""
    scene = random_scene(4, n=80, dtype=np.float32)
    T0 = pose(4, np.float32)
    w = _weights(4, jnp.float32)
    argnums = tuple(range(1, 7))
    tau = jnp.zeros(6, jnp.float32)
    g = jax.jit(jax.grad(functools.partial(_loss, render, w), argnums=argnums))(*scene, tau, T0)
    gr = jax.jit(jax.grad(functools.partial(_loss, render_reference, w), argnums=argnums))(*scene, tau, T0)
    for name, a, b in zip(ARGNAMES, g, gr):
        a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
        cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        assert cos > 0.999, f"{name}: cosine {cos}"
        np.testing.assert_allclose(a, b, atol=2e-3 * np.abs(b).max(), err_msg=name)


def _color_opacity_grads(renderer):
    def f(means, scales, quats, colors, opacities, T, w):
        return jax.grad(lambda c, o: _loss(renderer, w, means, scales, quats, c, o, jnp.zeros(6, T.dtype), T),
                        (0, 1))(colors, opacities)
    return jax.jit(f)


HYP_N = 48  # fixed N so that every example reuses one compilation


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    spread=st.floats(0.2, 3.0),
    n_transparent=st.integers(0, HYP_N),
    pose_mag=st.floats(0.0, 0.4),
)
def test_hypothesis_random_scenes(seed, spread, n_transparent, pose_mag):
    with jax.enable_x64(True):
        scene = [np.array(a) for a in random_scene(seed, n=HYP_N, spread=spread)]
        scene[4][:n_transparent] = 0.0
        T = pose(seed, mag=pose_mag)
        out, ref = render_j(*scene, CAM, T), reference_j(*scene, CAM, T)
        assert_outputs_close(out, ref, atol=1e-11)
        # Invariants: alpha in [0, 1), colour never brighter than coverage (colours in [0, 1]).
        assert float(out.alpha.min()) >= 0.0 and float(out.alpha.max()) < 1.0
        assert np.all(np.asarray(out.color) <= np.asarray(out.alpha)[..., None] + 1e-12)
        assert not np.any(np.asarray(out.visible[:n_transparent]))
        w = _weights(seed % 1000, jnp.float64)
        g = GRAD_CO_KERNEL(*scene, T, w)
        gr = GRAD_CO_REFERENCE(*scene, T, w)
        for a, b in zip(g, gr):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-9)


GRAD_CO_KERNEL = _color_opacity_grads(render)
GRAD_CO_REFERENCE = _color_opacity_grads(render_reference)


# --------------------------------------------------------------------------------------
# edge cases


def test_behind_camera_and_outside_image_are_culled(x64):
    means = jnp.array([[0.0, 0.0, -2.0], [0.0, 0.0, 0.005], [50.0, 0.0, 2.0], [0.0, -40.0, 2.0], [0.0, 0.0, 2.0]])
    n = means.shape[0]
    args = (means, jnp.full((n, 3), 0.1), jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1)), jnp.ones((n, 3)),
            jnp.full((n,), 0.8))
    out = render_j(*args, CAM, jnp.eye(4))
    np.testing.assert_array_equal(np.asarray(out.radii[:4]), 0)
    np.testing.assert_array_equal(np.asarray(out.visible), [False, False, False, False, True])
    g = jax.grad(lambda m: jnp.sum(render(m, *args[1:], CAM, jnp.eye(4)).color))(means)
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_array_equal(np.asarray(g[:4]), 0.0)


def test_tile_border_straddling(x64):
    """Gaussians centred on tile corners and edges match the reference exactly."""
    z = 2.0
    pts = [(16.0, 16.0), (15.5, 31.9), (32.0, 8.0), (47.99, 16.01), (0.0, 0.0), (63.0, 47.0)]
    means = jnp.array([[(u - CAM.cx) * z / CAM.fx, (v - CAM.cy) * z / CAM.fy, z + 0.1 * i] for i, (u, v) in enumerate(pts)])
    n = len(pts)
    args = (means, jnp.full((n, 3), 0.12), jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1)),
            jnp.asarray(np.random.default_rng(0).uniform(size=(n, 3))), jnp.full((n,), 0.9))
    out, ref = render_j(*args, CAM, jnp.eye(4)), reference_j(*args, CAM, jnp.eye(4))
    assert_outputs_close(out, ref, atol=1e-12)
    # A splat on a corner spreads over the four tiles around it.
    x0, y0, x1, y1 = np.asarray(project(*args[:3], args[4], CAM, jnp.eye(4)).rects[0])
    assert (x1 - x0) >= 2 and (y1 - y0) >= 2


def grazing_scene(seed: int, n: int, width: int, height: int, dtype, eps: float):
    """Projected splats (elongated, rotated, opacities from 1 down to just above 1/255) whose
    alpha = 1/255 contour passes through a pixel on a tile's border or corner with the tile
    beyond the contour's tangent there: every other splat reaches alpha = (1 + eps)/255 at that
    pixel and so enters that tile at (about) one pixel, the rest stop at (1 - eps)/255 just
    outside it. Rectangles cover the 1/255 ellipse and up to two tiles more, so that many
    (splat, tile) pairs reach no pixel. Returns means2d, conics, opacities, features, depths,
    rects as the tile stage takes them."""
    rng = np.random.default_rng(seed)
    tiles_x, tiles_y = -(-width // 16), -(-height // 16)
    means2d, conics = np.zeros((n, 2)), np.zeros((n, 3))
    opacities = rng.choice([1.0, 0.995, 0.7, 0.3, 0.05, 0.01, 0.0045], n)
    rects = np.zeros((n, 4), np.int32)
    for i in range(n):
        s1 = rng.uniform(0.6, 10.0)
        s2 = s1 / rng.choice([1.0, rng.uniform(1, 4), rng.uniform(4, 15)])
        th = rng.uniform(0, np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        cov = rot @ np.diag([s1 * s1, s2 * s2]) @ rot.T
        conic = np.linalg.inv(cov)
        # the pixel, and the outward normal of the contour there (towards the tile)
        sx, sy = rng.choice([-1, 1], 2)
        px = rng.integers(1, tiles_x) * 16 - (sx < 0)
        py = rng.integers(1, tiles_y) * 16 - (sy < 0)
        kind = i % 3
        if kind == 0:  # a corner, the normal anywhere in the tile's quadrant
            phi = rng.uniform(0, np.pi / 2)
            normal = np.array([sx * np.cos(phi), sy * np.sin(phi)])
        elif kind == 1:  # a vertical border
            py = rng.integers(0, height)
            normal = np.array([sx, 0.05 * rng.normal()])
        else:  # a horizontal border
            px = rng.integers(0, width)
            normal = np.array([0.05 * rng.normal(), sy])
        o = opacities[i]
        q = 2 * np.log(255 * o / (1 + eps)) if i % 2 == 0 else 2 * np.log(255 * o * (1 + eps))
        d = cov @ normal  # the contour's normal at the mean + d is conic d, i.e. `normal`
        d *= np.sqrt(q / (d @ conic @ d))
        means2d[i] = np.array([min(px, width - 1), min(py, height - 1)], float) - d
        conics[i] = conic[0, 0], conic[0, 1], conic[1, 1]
        r = np.sqrt(2 * np.log(255 * o) * np.linalg.eigvalsh(cov).max()) + 2 + 16 * rng.integers(0, 3)
        lo, hi = np.floor((means2d[i] - r) / 16), np.floor((means2d[i] + r + 15) / 16)
        rects[i] = np.clip([lo[0], lo[1], hi[0], hi[1]], 0, [tiles_x, tiles_y, tiles_x, tiles_y])
    features = rng.uniform(0, 1, (n, 4))
    depths = rng.uniform(1, 5, n)
    return (*(jnp.asarray(a, dtype) for a in (means2d, conics, opacities, features, depths)), jnp.asarray(rects))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_tile_lists_keep_every_grazing_pair(dtype):
    """Splats that reach a tile at a border or corner pixel, just inside or just outside the
    1/255 contour: values, pixel counts, gradients and tangents are the dense reference's. A
    tile list that left out a (splat, tile) pair with a contributing pixel (a cut of the
    rectangles to the splats' pixels that is not conservative, experiments/results/
    bench_render.md) would show in n_touched and in the images."""
    x64 = dtype == "float64"
    with jax.enable_x64(x64):
        W, H = 83, 61  # partial tiles on both axes
        args = grazing_scene(41, 300, W, H, getattr(np, dtype), 1e-9 if x64 else 1e-3)
        a = rasterize(*args, W, H)
        b = rasterize_reference(*args, W, H)
        atol = 1e-12 if x64 else 2e-5
        np.testing.assert_allclose(np.asarray(a.features), np.asarray(b.features), atol=atol)
        np.testing.assert_allclose(np.asarray(a.alpha), np.asarray(b.alpha), atol=atol)
        np.testing.assert_array_equal(np.asarray(a.n_touched), np.asarray(b.n_touched))
        assert int(np.sum(np.asarray(a.n_touched) > 0)) > 250

        rng = np.random.default_rng(3)
        wf = jnp.asarray(rng.normal(size=(H, W, 4)), dtype)
        wa = jnp.asarray(rng.normal(size=(H, W)), dtype)

        def loss(renderer, m, c, o, f):
            out = renderer(m, c, o, f, *args[4:], W, H)
            return jnp.sum(out.features * wf) + jnp.sum(out.alpha * wa)

        g = jax.jit(jax.grad(functools.partial(loss, rasterize), argnums=(0, 1, 2, 3)))(*args[:4])
        gr = jax.jit(jax.grad(functools.partial(loss, rasterize_reference), argnums=(0, 1, 2, 3)))(*args[:4])
        tangents = tuple(jnp.asarray(rng.normal(size=x.shape), dtype) for x in args[:4])

        def images(renderer):
            def f(*p):
                out = renderer(*p, *args[4:], W, H)
                return out.features, out.alpha
            return jax.jit(lambda *t: jax.jvp(f, tuple(args[:4]), t)[1])(*tangents)

        pairs = list(zip(("means2d", "conics", "opacities", "features"), g, gr))
        pairs += list(zip(("d features", "d alpha"), images(rasterize), images(rasterize_reference)))
        for name, x, y in pairs:
            x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
            scale = float(np.abs(y).max())
            assert scale > 0, name
            if x64:
                np.testing.assert_allclose(x, y, rtol=1e-7, atol=1e-9 * scale, err_msg=name)
            else:
                assert x @ y / (np.linalg.norm(x) * np.linalg.norm(y)) > 0.999, name
                np.testing.assert_allclose(x, y, atol=2e-3 * scale, err_msg=name)


def test_zero_opacity_and_flat_scales(x64):
    scene = list(random_scene(8, n=30))
    scene[4] = scene[4].copy()
    scene[4][:10] = 0.0  # invisible
    scene[1] = scene[1].copy()
    scene[1][10:20, 2] = 0.0  # flat discs: still a valid 2D covariance thanks to the low-pass
    T = pose(8)
    out, ref = render_j(*scene, CAM, T), reference_j(*scene, CAM, T)
    assert_outputs_close(out, ref, atol=1e-12)
    assert not np.any(np.asarray(out.visible[:10]))
    w = _weights(8, jnp.float64)
    g = jax.jit(jax.grad(lambda s: _loss(render, w, scene[0], s, *scene[2:], jnp.zeros(6), T)))(jnp.asarray(scene[1]))
    gr = jax.jit(jax.grad(lambda s: _loss(render_reference, w, scene[0], s, *scene[2:], jnp.zeros(6), T)))(
        jnp.asarray(scene[1]))
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.asarray(g), np.asarray(gr), atol=1e-9)


def test_empty_scene():
    z3, z4 = jnp.zeros((0, 3)), jnp.zeros((0, 4))
    out = render_j(z3, z3, z4, z3, jnp.zeros((0,)), CAM, jnp.eye(4))
    assert out.color.shape == (CAM.height, CAM.width, 3)
    assert float(jnp.abs(out.color).max()) == 0.0 and float(out.alpha.max()) == 0.0
    tau_grad = jax.jit(jax.grad(
        lambda t: jnp.sum(render(z3, z3, z4, z3, jnp.zeros((0,)), CAM, retract(t, jnp.eye(4))).alpha)))(jnp.zeros(6))
    np.testing.assert_array_equal(np.asarray(tau_grad), 0.0)


def test_nan_inputs_do_not_crash():
    """NaN geometry culls that Gaussian; a NaN colour shows up as NaN where it is blended."""
    scene = [np.array(a) for a in random_scene(9, n=40, dtype=np.float32)]
    scene[0][0] = np.nan  # mean
    scene[1][1, 0] = np.nan  # scale
    scene[4][2] = np.nan  # opacity
    out = render_j(*scene, CAM, jnp.eye(4))
    np.testing.assert_array_equal(np.asarray(out.radii[:3]), 0)
    assert np.all(np.isfinite(np.asarray(out.color)))
    ref = reference_j(*scene, CAM, jnp.eye(4))  # the reference culls the same three
    np.testing.assert_allclose(np.asarray(out.color), np.asarray(ref.color), atol=2e-5)

    scene[3][5] = np.nan  # colour of a live Gaussian
    out = render_j(*scene, CAM, jnp.eye(4))
    bad = ~np.isfinite(np.asarray(out.color))
    assert bad.any() and int(out.n_touched[5]) > 0
    assert bad.sum() <= 3 * int(out.n_touched[5])  # only where Gaussian 5 was blended
    assert np.all(np.isfinite(np.asarray(out.alpha)))


# --------------------------------------------------------------------------------------
# composability


def test_inside_scan_while_loop_and_vmap():
    scene = random_scene(2, n=50, dtype=np.float32)
    T0 = pose(2, np.float32)

    def loss(tau):
        return jnp.mean(render(*scene, CAM, retract(tau, T0)).color)

    grad = jax.grad(loss)

    def body(carry, _):
        tau = carry - 1e-2 * grad(carry)
        return tau, loss(tau)

    tau_scan, losses = jax.jit(lambda t: jax.lax.scan(body, t, None, length=3))(jnp.zeros(6, jnp.float32))

    def wbody(c):
        i, tau = c
        return i + 1, tau - 1e-2 * grad(tau)

    _, tau_while = jax.jit(lambda t: jax.lax.while_loop(lambda c: c[0] < 3, wbody, (0, t)))(jnp.zeros(6, jnp.float32))
    np.testing.assert_allclose(np.asarray(tau_scan), np.asarray(tau_while), rtol=1e-5, atol=1e-8)
    assert losses.shape == (3,)

    taus = jnp.asarray(np.random.default_rng(0).normal(size=(3, 6)) * 0.02, jnp.float32)
    batched = jax.jit(jax.vmap(lambda t: render(*scene, CAM, retract(t, T0)).color))(taus)
    for k in range(3):
        single = render_j(*scene, CAM, retract(taus[k], T0)).color
        # two compiled programs (batched and not) may round the projection differently
        np.testing.assert_allclose(np.asarray(batched[k]), np.asarray(single), rtol=1e-5, atol=1e-6)
    vg = jax.jit(jax.vmap(grad))(taus)
    np.testing.assert_allclose(np.asarray(vg[1]), np.asarray(jax.jit(grad)(taus[1])), rtol=1e-4, atol=1e-7)


def test_rasterize_direct_generic_features(x64):
    """The tile stage blends any number of features (here 7), same as the reference."""
    scene = random_scene(12, n=50)
    T = pose(12)
    proj = project(scene[0], scene[1], scene[2], scene[4], CAM, T)
    feats = jnp.asarray(np.random.default_rng(1).normal(size=(50, 7)))
    a = rasterize(proj.means2d, proj.conics, scene[4], feats, proj.depths, proj.rects, CAM.width, CAM.height)
    b = rasterize_reference(proj.means2d, proj.conics, scene[4], feats, proj.depths, proj.rects, CAM.width, CAM.height)
    np.testing.assert_allclose(np.asarray(a.features), np.asarray(b.features), atol=1e-12)
    ga = jax.grad(lambda f: jnp.sum(jnp.sin(rasterize(proj.means2d, proj.conics, scene[4], f, proj.depths, proj.rects,
                                                      CAM.width, CAM.height).features)))(feats)
    gb = jax.grad(lambda f: jnp.sum(jnp.sin(rasterize_reference(proj.means2d, proj.conics, scene[4], f, proj.depths,
                                                                proj.rects, CAM.width, CAM.height).features)))(feats)
    np.testing.assert_allclose(np.asarray(ga), np.asarray(gb), atol=1e-12)


def test_odd_image_size_and_threads_deterministic(monkeypatch):
    cam = Camera(40.0, 40.0, 18.2, 11.9, 37, 23)  # partial tiles on both axes
    scene = random_scene(13, n=70, dtype=np.float32)
    out = jax.jit(render, static_argnums=5)(*scene, cam, jnp.eye(4))
    ref = jax.jit(render_reference, static_argnums=5)(*scene, cam, jnp.eye(4))
    assert_outputs_close(out, ref, atol=2e-5)


def test_projection_matches_numpy_ewa(x64):
    """The JAX projection against a plain numpy EWA with matrices, Gaussian by Gaussian."""
    from udgs_jax.geometry import quat_wxyz_to_rotmat_np

    scene = random_scene(21, n=25, spread=1.5)
    T = np.asarray(pose(21, mag=0.2))
    proj = project(scene[0], scene[1], scene[2], scene[4], CAM, jnp.asarray(T))
    W, t = T[:3, :3], T[:3, 3]
    limx, limy = 1.3 * CAM.width / (2 * CAM.fx), 1.3 * CAM.height / (2 * CAM.fy)
    for i in range(25):
        p = W @ scene[0][i] + t
        if p[2] <= 0.01:
            assert int(proj.radii[i]) == 0
            continue
        x = np.clip(p[0] / p[2], -limx, limx) * p[2]
        y = np.clip(p[1] / p[2], -limy, limy) * p[2]
        J = np.array([[CAM.fx / p[2], 0, -CAM.fx * x / p[2] ** 2], [0, CAM.fy / p[2], -CAM.fy * y / p[2] ** 2]])
        Rq = quat_wxyz_to_rotmat_np(scene[2][i])
        S = np.diag(scene[1][i])
        cov3 = Rq @ S @ S @ Rq.T
        cov2 = J @ W @ cov3 @ W.T @ J.T + 0.3 * np.eye(2)
        inv = np.linalg.inv(cov2)
        np.testing.assert_allclose(np.asarray(proj.conics[i]), [inv[0, 0], inv[0, 1], inv[1, 1]], rtol=1e-9)
        uv = [CAM.fx * p[0] / p[2] + CAM.cx, CAM.fy * p[1] / p[2] + CAM.cy]
        np.testing.assert_allclose(np.asarray(proj.means2d[i]), uv, rtol=1e-12)
        np.testing.assert_allclose(float(proj.depths[i]), p[2], rtol=1e-12)
        r = np.ceil(3 * np.sqrt(np.linalg.eigvalsh(cov2).max()))
        x0 = np.clip(np.floor((uv[0] - r) / 16), 0, 4)
        x1 = np.clip(np.floor((uv[0] + r + 15) / 16), 0, 4)
        if x1 > x0:
            assert int(proj.radii[i]) == r


def test_backward_is_deterministic():
    """Same inputs, same gradients, bit for bit (tiles are assigned to threads statically)."""
    scene = random_scene(31, n=400, dtype=np.float32, spread=1.5)
    w = _weights(31, jnp.float32)
    f = jax.jit(jax.grad(functools.partial(_loss, render, w), argnums=(0, 3, 4)))
    args = (*scene, jnp.zeros(6, jnp.float32), jnp.eye(4, dtype=jnp.float32))
    a, b = f(*args), f(*args)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("n", [400, 20000])
def test_results_do_not_depend_on_thread_count(monkeypatch, n):
    """Tiles are handed out dynamically, yet forward, backward and JVP are bit for bit the
    same on 1, 2 or 3 threads: each (tile, Gaussian) pair has its own gradient slot and the
    slots are summed per Gaussian in tile order (UDGS_NUM_THREADS is read on every call).
    With 20000 Gaussians the depth sort and the tile lists are built in pieces too (8192 or
    more per piece), which must give the serial order."""
    scene = random_scene(32, n=n, dtype=np.float32, spread=1.5)
    w = _weights(32, jnp.float32)
    args = (*scene, jnp.zeros(6, jnp.float32), jnp.eye(4, dtype=jnp.float32))
    g = jax.jit(jax.grad(functools.partial(_loss, render, w), argnums=(0, 1, 3, 4, 5)))
    fwd = jax.jit(lambda *a: render(*a[:5], CAM, retract(a[5], a[6])))
    jvp = jax.jit(lambda *a: jax.jvp(lambda t: render(*a[:5], CAM, retract(t, a[6])).color, (a[5],),
                                     (jnp.ones(6, jnp.float32),))[1])
    results = []
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("UDGS_NUM_THREADS", threads)
        o = fwd(*args)
        results.append([o.color, o.depth, o.alpha, o.n_touched, *g(*args), jvp(*args)])
    for other in results[1:]:
        for x, y in zip(results[0], other):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
