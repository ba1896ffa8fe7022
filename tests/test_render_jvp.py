"""Forward mode through ``render``: ``jvp`` / ``linearize`` / ``jacfwd`` of the FFI tile stage.

The forward-mode kernel (``udgs_rasterize_jvp``) is held to the dense pure-JAX reference's
autodiff and to central finite differences in float64, and to the backward kernel through
the dot-product identity ``<J v, u> = <v, J^T u>``. Scenes are small (48x40, 40 Gaussians)
and shapes fixed, so that each jitted function compiles once.
"""
from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax import Camera, render
from udgs_jax.geometry import retract
from udgs_jax.splatting import project, rasterize, rasterize_reference, render_reference

CAM = Camera(fx=40.0, fy=42.0, cx=23.3, cy=19.7, width=48, height=40)
N = 40
ARGNAMES = ("means", "scales", "quats", "colors", "opacities", "tau")
rasterize_module = sys.modules["udgs_jax.splatting.rasterize"]


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def random_scene(seed: int, n: int = N, dtype=np.float64, spread: float = 1.0):
    rng = np.random.default_rng(seed)
    means = np.c_[rng.uniform(-spread, spread, (n, 2)), rng.uniform(1.5, 4.0, (n, 1))]
    scales = rng.uniform(0.05, 0.25, (n, 3))
    quats = rng.normal(size=(n, 4))
    colors = rng.uniform(0, 1, (n, 3))
    opacities = rng.uniform(0.1, 0.95, (n,))
    return [np.asarray(a, dtype) for a in (means, scales, quats, colors, opacities)]


def pose(seed: int, dtype=np.float64, mag: float = 0.05):
    tau = np.random.default_rng(seed + 1000).normal(size=6) * mag
    return np.asarray(retract(jnp.asarray(tau, dtype), jnp.eye(4, dtype=dtype)))


def directions(seed: int, scene, dtype=np.float64):
    """One random tangent per argument (the five scene arrays and the 6-vector pose tangent)."""
    rng = np.random.default_rng(seed + 77)
    return [np.asarray(rng.normal(size=np.shape(a)), dtype) for a in scene] + [np.asarray(rng.normal(size=6), dtype)]


def images(renderer, means, scales, quats, colors, opacities, tau, T0):
    """``(color [H, W, 3], depth [H, W], alpha [H, W])`` at the pose ``Exp(tau) T0``."""
    out = renderer(means, scales, quats, colors, opacities, CAM, retract(tau, T0))
    return out.color, out.depth, out.alpha


def _jvp_fn(renderer):
    def f(primals, tangents, T0):
        return jax.jvp(lambda *a: images(renderer, *a, T0), tuple(primals), tuple(tangents))
    return jax.jit(f)


JVP = _jvp_fn(render)
JVP_REF = _jvp_fn(render_reference)


def _only(i, tangents):
    return [t if j == i else np.zeros_like(t) for j, t in enumerate(tangents)]


def _assert_images_close(a, b, rel=1e-10, what=""):
    for name, x, y in zip(("color", "depth", "alpha"), a, b):
        x, y = np.asarray(x), np.asarray(y)
        scale = float(np.abs(y).max())
        np.testing.assert_allclose(x, y, rtol=1e-8, atol=rel * max(scale, 1e-300), err_msg=f"{what} {name}")


# --------------------------------------------------------------------------------------
# values


@pytest.mark.parametrize("seed", [0, 3])
def test_jvp_matches_reference_per_argument(x64, seed):
    scene = random_scene(seed)
    primals = [*scene, np.zeros(6)]
    T0 = pose(seed)
    v = directions(seed, scene)
    for i, name in enumerate(ARGNAMES):
        t = _only(i, v)
        (p, d), (pr, dr) = JVP(primals, t, T0), JVP_REF(primals, t, T0)
        _assert_images_close(p, pr, rel=1e-12, what=f"primal ({name})")
        assert max(float(np.abs(x).max()) for x in dr) > 0, f"reference tangent w.r.t. {name} vanished"
        _assert_images_close(d, dr, what=f"d/d{name}")
    # all directions at once (the tangent is linear in them)
    _assert_images_close(JVP(primals, v, T0)[1], JVP_REF(primals, v, T0)[1], what="all")


def test_jvp_matches_finite_differences(x64):
    """Central differences of the kernel itself, on weighted sums of each image."""
    scene = random_scene(11)
    primals = [*scene, np.zeros(6)]
    T0 = pose(11)
    rng = np.random.default_rng(5)
    w = [rng.normal(size=(CAM.height, CAM.width, 3)), rng.normal(size=(CAM.height, CAM.width)),
         rng.normal(size=(CAM.height, CAM.width))]
    f = jax.jit(lambda a: images(render, *a, T0))
    v = directions(11, scene)
    eps = 1e-6
    for i, name in enumerate(ARGNAMES):
        t = _only(i, v)
        _, d = JVP(primals, t, T0)
        plus = f([a + eps * b for a, b in zip(primals, t)])
        minus = f([a - eps * b for a, b in zip(primals, t)])
        for img, dd, p, m, wk in zip(("color", "depth", "alpha"), d, plus, minus, w):
            fd = float(np.sum((np.asarray(p) - np.asarray(m)) * wk)) / (2 * eps)
            an = float(np.sum(np.asarray(dd) * wk))
            assert abs(fd - an) <= 1e-5 * max(1.0, abs(fd)), f"d{img}/d{name}: fd {fd} vs jvp {an}"


def test_jacfwd_pose_matches_jacrev_in_one_kernel_call(x64):
    scene = random_scene(4)
    T0 = pose(4)

    def f(tau):
        c, d, a = images(render, *scene, tau, T0)
        return jnp.concatenate([c.reshape(-1), d.reshape(-1), a.reshape(-1)])

    tau = jnp.zeros(6)
    jf = jax.jit(jax.jacfwd(f))(tau)
    assert jf.shape == (CAM.height * CAM.width * 5, 6)
    # jacrev costs one backward call per output: compare on 24 random combinations of them.
    P = jnp.asarray(np.random.default_rng(0).normal(size=(24, jf.shape[0])))
    jr = jax.jit(jax.jacrev(lambda t: P @ f(t)))(tau)
    scale = float(jnp.abs(jr).max())
    assert scale > 0
    np.testing.assert_allclose(np.asarray(P @ jf), np.asarray(jr), rtol=1e-8, atol=1e-11 * scale)
    # jacfwd's vmap over the six basis tangents folds into the kernel's K axis: one call.
    jaxpr = str(jax.make_jaxpr(jax.jacfwd(f))(tau))
    assert jaxpr.count("udgs_rasterize_jvp") == 1 and "udgs_rasterize_jvp" in jaxpr
    eqns = [e for e in jax.make_jaxpr(jax.jacfwd(f))(tau).jaxpr.eqns if e.primitive.name == "udgs_rasterize_jvp"]
    assert eqns[0].outvars[0].aval.shape == (6, CAM.height, CAM.width, 4)


def test_dot_product_forward_vs_backward_kernel(x64):
    """<J v, u> (forward-mode kernel) = <v, J^T u> (backward kernel), all arguments at once."""
    scene = random_scene(7)
    primals = [*scene, np.zeros(6)]
    T0 = pose(7)
    rng = np.random.default_rng(9)
    fn = lambda *a: images(render, *a, T0)  # noqa: E731

    @jax.jit
    def both(primals, v, u):
        _, jv = jax.jvp(fn, tuple(primals), tuple(v))
        _, vjp = jax.vjp(fn, *primals)
        return jv, vjp(tuple(u))

    for trial in range(3):
        v = directions(100 + trial, scene)
        u = [rng.normal(size=(CAM.height, CAM.width, 3)), rng.normal(size=(CAM.height, CAM.width)),
             rng.normal(size=(CAM.height, CAM.width))]
        jv, jtu = both(primals, v, u)
        lhs = sum(float(jnp.vdot(a, b)) for a, b in zip(jv, u))
        rhs = sum(float(jnp.vdot(a, b)) for a, b in zip(v, jtu))
        assert abs(lhs - rhs) <= 1e-10 * max(abs(lhs), abs(rhs)), (lhs, rhs)


def test_grad_is_the_backward_kernel_bit_for_bit(x64):
    """vjp = linearize + transpose of the tangent primitive: exactly the backward kernel's numbers."""
    scene = random_scene(2)
    proj = project(*(jnp.asarray(a) for a in (scene[0], scene[1], scene[2], scene[4])), CAM, jnp.asarray(pose(2)))
    feats = jnp.concatenate([jnp.asarray(scene[3]), proj.depths[:, None]], -1)
    args = (proj.means2d, proj.conics, jnp.asarray(scene[4]), feats, proj.depths, proj.rects)
    rng = np.random.default_rng(1)
    g_out = jnp.asarray(rng.normal(size=(CAM.height, CAM.width, 4)))
    g_alpha = jnp.asarray(rng.normal(size=(CAM.height, CAM.width)))

    @jax.jit
    def via_vjp(*args):
        _, vjp = jax.vjp(lambda m, c, o, f: rasterize(m, c, o, f, *args[4:], CAM.width, CAM.height)[:2], *args[:4])
        return vjp((g_out, g_alpha))

    @jax.jit
    def direct(*args):
        kw = dict(width=CAM.width, height=CAM.height)
        _, final_t, last, _, order = rasterize_module._ffi_forward(*args, **kw)
        return rasterize_module._ffi_backward(*args, order, final_t, last, g_out, g_alpha, **kw)

    for a, b in zip(via_vjp(*args), direct(*args)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def opaque_scene(seed: int):
    """Large, nearly opaque splats piled in the middle of the view: most pixels there reach
    T < 1e-4 and stop, the case where the forward's blend bound is the stop position."""
    rng = np.random.default_rng(seed)
    scene = random_scene(seed)
    scene[0][:, :2] *= 0.5
    scene[1] = rng.uniform(0.3, 0.6, (N, 3))
    scene[4] = rng.uniform(0.97, 1.0, N)
    return scene


def test_where_pixels_stop_tangents_and_gradients_match_reference(x64):
    """The stop rule (and the bound it hands the backward and JVP kernels) on a scene where
    most pixels stop: JVP against the reference's, VJP against the reference's gradient."""
    scene = opaque_scene(21)
    T0 = pose(21)
    proj = project(*(jnp.asarray(a) for a in (scene[0], scene[1], scene[2], scene[4])), CAM, jnp.asarray(T0))
    feats = jnp.concatenate([jnp.asarray(scene[3]), proj.depths[:, None]], -1)
    args = (proj.means2d, proj.conics, jnp.asarray(scene[4]), feats, proj.depths, proj.rects)
    _, _, last, _, _ = rasterize_module._ffi_forward(*args, width=CAM.width, height=CAM.height)
    # The CPU kernel's bound of a pixel that never stops is its tile's list length, a smaller
    # one is a stop. The list holds at least the splats that reach alpha >= 1/255 on a pixel of
    # the tile (it may hold more), so a bound below their count is a stop.
    m2, con, op = np.asarray(proj.means2d), np.asarray(proj.conics), np.asarray(scene[4]).reshape(-1)
    yy, xx = np.mgrid[0:CAM.height, 0:CAM.width]
    dx, dy = xx[None] - m2[:, 0, None, None], yy[None] - m2[:, 1, None, None]
    q = con[:, 0, None, None] * dx * dx + 2 * con[:, 1, None, None] * dx * dy + con[:, 2, None, None] * dy * dy
    reach = (op[:, None, None] * np.exp(-0.5 * q) >= 1 / 255) & np.isfinite(np.asarray(proj.depths))[:, None, None]
    tiles_y, tiles_x = -(-CAM.height // 16), -(-CAM.width // 16)
    pad = np.zeros((len(op), tiles_y * 16, tiles_x * 16), bool)
    pad[:, :CAM.height, :CAM.width] = reach
    in_tile = pad.reshape(len(op), tiles_y, 16, tiles_x, 16).any(axis=(2, 4))  # [N, tiles_y, tiles_x]
    stopped = np.asarray(last) < in_tile.sum(0)[yy // 16, xx // 16]
    assert stopped.mean() > 0.3, f"only {stopped.mean():.2f} of the pixels stopped: the scene does not test the stop"
    primals = [*scene, np.zeros(6)]
    v = directions(21, scene)
    (p, d), (pr, dr) = JVP(primals, v, T0), JVP_REF(primals, v, T0)
    _assert_images_close(p, pr, rel=1e-12, what="primal")
    _assert_images_close(d, dr, what="tangent")
    rng = np.random.default_rng(5)
    u = [rng.normal(size=(CAM.height, CAM.width, 3)), rng.normal(size=(CAM.height, CAM.width)),
         rng.normal(size=(CAM.height, CAM.width))]

    def grads(renderer):
        return jax.jit(lambda *a: jax.vjp(lambda *b: images(renderer, *b, T0), *a)[1](tuple(u)))(*primals)

    for name, a, b in zip(ARGNAMES, grads(render), grads(render_reference)):
        scale = float(np.abs(np.asarray(b)).max())
        assert scale > 0, f"reference gradient w.r.t. {name} vanished"
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-7, atol=1e-9 * scale, err_msg=name)


def test_linearize_and_generic_features(x64):
    """linearize of the tile stage alone, 7 features (the kernel's generic-F path), vs the reference."""
    scene = random_scene(12)
    proj = project(*(jnp.asarray(a) for a in (scene[0], scene[1], scene[2], scene[4])), CAM, jnp.asarray(pose(12)))
    rng = np.random.default_rng(3)
    feats = jnp.asarray(rng.normal(size=(N, 7)))
    prim = (proj.means2d, proj.conics, jnp.asarray(scene[4]), feats)
    tans = tuple(jnp.asarray(rng.normal(size=a.shape)) for a in prim)

    def run(fn):
        def f(*p):
            r = fn(*p, proj.depths, proj.rects, CAM.width, CAM.height)
            return r.features, r.alpha
        out, lin = jax.linearize(f, *prim)
        return out, lin(*tans)

    (o, d), (orf, dr) = jax.jit(lambda: run(rasterize))(), jax.jit(lambda: run(rasterize_reference))()
    for x, y in zip((*o, *d), (*orf, *dr)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-8, atol=1e-11 * float(jnp.abs(y).max()))

    # The linear map batched over 3 directions (K = 3 in one call) and its transpose (one
    # backward call per direction): <J V, U> = <V, J^T U>.
    def f(*p):
        r = rasterize(*p, proj.depths, proj.rects, CAM.width, CAM.height)
        return r.features, r.alpha

    lin = jax.linearize(f, *prim)[1]
    V = tuple(jnp.asarray(rng.normal(size=(3, *a.shape))) for a in prim)
    U = (jnp.asarray(rng.normal(size=(3, CAM.height, CAM.width, 7))),
         jnp.asarray(rng.normal(size=(3, CAM.height, CAM.width))))
    jv = jax.jit(jax.vmap(lin))(*V)
    jtu = jax.jit(jax.linear_transpose(jax.vmap(lin), *V))(U)
    lhs = sum(float(jnp.vdot(a, b)) for a, b in zip(jv, U))
    rhs = sum(float(jnp.vdot(a, b)) for a, b in zip(V, jtu))
    assert abs(lhs - rhs) <= 1e-10 * abs(lhs), (lhs, rhs)


# --------------------------------------------------------------------------------------
# composability


def test_jvp_eager_jit_vmap_and_scan():
    """Under jit, vmap over poses (sequential) and over tangents, inside scan; eager."""
    scene = random_scene(2, dtype=np.float32)
    T0 = pose(2, np.float32)
    taus = jnp.asarray(np.random.default_rng(0).normal(size=(3, 6)) * 0.02, jnp.float32)
    vs = jnp.asarray(np.random.default_rng(1).normal(size=(3, 6)), jnp.float32)

    def jvp_color(tau, v):
        return jax.jvp(lambda t: render(*scene, CAM, retract(t, T0)).color, (tau,), (v,))[1]

    single = [np.asarray(jax.jit(jvp_color)(taus[k], vs[k])) for k in range(3)]
    scale = max(float(np.abs(s).max()) for s in single)
    assert scale > 0
    batched = jax.jit(jax.vmap(jvp_color))(taus, vs)  # primal and tangent batched
    over_v = jax.jit(jax.vmap(jvp_color, in_axes=(None, 0)))(taus[1], vs)  # tangents only -> K
    _, scanned = jax.jit(lambda t, v: jax.lax.scan(lambda c, x: (c, jvp_color(*x)), 0, (t, v)))(taus, vs)
    for k in range(3):
        np.testing.assert_allclose(np.asarray(batched[k]), single[k], atol=1e-5 * scale)
        np.testing.assert_allclose(np.asarray(scanned[k]), single[k], atol=1e-5 * scale)
    np.testing.assert_allclose(np.asarray(over_v[1]), single[1], atol=1e-5 * scale)

    # Eager: the primitives' impl rules (the tile stage alone: op-by-op projection is slow).
    proj = jax.jit(project, static_argnums=4)(*(jnp.asarray(scene[i]) for i in (0, 1, 2, 4)), CAM, jnp.asarray(T0))
    feats = jnp.concatenate([jnp.asarray(scene[3]), proj.depths[:, None]], -1)

    def tile_jvp(m, c, dm, dc):
        return jax.jvp(lambda m, c: rasterize(m, c, scene[4], feats, proj.depths, proj.rects, CAM.width,
                                              CAM.height).features, (m, c), (dm, dc))[1]

    tans = (jnp.ones_like(proj.means2d), 1e-3 * jnp.ones_like(proj.conics))
    eager = tile_jvp(proj.means2d, proj.conics, *tans)
    np.testing.assert_array_equal(np.asarray(eager), np.asarray(jax.jit(tile_jvp)(proj.means2d, proj.conics, *tans)))


def test_gauss_newton_pose_in_while_loop(x64):
    """What forward mode is for: Gauss-Newton on the pose with jacfwd, inside a while_loop."""
    scene = random_scene(5)
    T0 = pose(5)
    tau_true = jnp.asarray(np.random.default_rng(2).normal(size=6) * 0.01)
    target = images(render, *scene, tau_true, T0)

    def residual(tau):
        return jnp.concatenate([(x - y).reshape(-1) for x, y in zip(images(render, *scene, tau, T0), target)])

    def step(carry):
        i, tau = carry
        J, r = jax.jacfwd(residual)(tau), residual(tau)
        delta = jnp.linalg.solve(J.T @ J + 1e-6 * jnp.eye(6), -J.T @ r)
        return i + 1, tau + delta

    _, tau = jax.jit(lambda t: jax.lax.while_loop(lambda c: c[0] < 3, step, (0, t)))(jnp.zeros(6))
    err0, err = float(jnp.linalg.norm(tau_true)), float(jnp.linalg.norm(tau - tau_true))
    assert err < 0.05 * err0, (err, err0)


def test_empty_scene(x64):
    z3, z4 = np.zeros((0, 3)), np.zeros((0, 4))
    primals = [z3, z3, z4, z3, np.zeros((0,)), np.zeros(6)]
    tangents = [np.ones_like(p) for p in primals]
    (c, d, a), (dc, dd, da) = jax.jit(lambda p, t: jax.jvp(lambda *x: images(render, *x, np.eye(4)), p, t))(
        tuple(primals), tuple(tangents))
    assert dc.shape == (CAM.height, CAM.width, 3) and da.shape == (CAM.height, CAM.width)
    for x in (dc, dd, da):
        np.testing.assert_array_equal(np.asarray(x), 0.0)
    J = jax.jit(jax.jacfwd(lambda t: images(render, *primals[:5], t, np.eye(4))[2]))(jnp.zeros(6))
    np.testing.assert_array_equal(np.asarray(J), 0.0)


def test_culled_and_nan_gaussians_give_finite_or_zero_tangents(x64):
    """Behind the camera, outside the image, NaN mean / scale / opacity: culled, so their
    tangents contribute exactly zero and every tangent image stays finite (as the backward)."""
    scene = random_scene(9)
    scene[0][0] = [0.0, 0.0, -2.0]  # behind
    scene[0][1] = [60.0, 0.0, 2.0]  # outside the image
    scene[0][2] = np.nan  # mean
    scene[1][3, 0] = np.nan  # scale
    scene[4][4] = np.nan  # opacity
    primals = [*scene, np.zeros(6)]
    T0 = np.eye(4)
    v = directions(9, scene)
    p, d = JVP(primals, v, T0)
    for x in (*p, *d):
        assert np.all(np.isfinite(np.asarray(x)))
    _, dr = JVP_REF(primals, v, T0)
    _assert_images_close(d, dr, what="culled scene")
    # A tangent on the culled Gaussians alone moves nothing.
    only_culled = [np.zeros_like(t) for t in v]
    for i in range(5):
        only_culled[i][:5] = v[i][:5]
    _, d0 = JVP(primals, only_culled, T0)
    for x in d0:
        np.testing.assert_array_equal(np.asarray(x), 0.0)


def test_float32_agrees_with_float64():
    scene32 = random_scene(6, dtype=np.float32)
    T32 = pose(6, np.float32)

    def jac(scene, T0, dt):
        f = lambda t: jnp.concatenate([x.reshape(-1) for x in images(render, *scene, t, T0)])  # noqa: E731
        return np.asarray(jax.jit(jax.jacfwd(f))(jnp.zeros(6, dt)))

    j32 = jac(scene32, T32, jnp.float32)
    assert j32.dtype == np.float32
    with jax.enable_x64(True):
        j64 = jac([a.astype(np.float64) for a in scene32], T32.astype(np.float64), jnp.float64)
    for k in range(6):
        a, b = j32[:, k].astype(np.float64), j64[:, k]
        cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        assert cos > 0.999, f"pose component {k}: cosine {cos}"
