"""The CUDA tile rasterizer (ffi/rasterize_cuda.cu).

Two kinds of tests:

* build checks that run on GPU-less machines: the CUDA source compiles with ``nvcc`` against
  the jaxlib FFI headers (skipped where ``nvcc`` is absent), and the built extension imports
  and registers without a GPU;
* CPU-vs-CUDA comparisons (values, contribution counts, radii, gradients w.r.t. every input
  and the pose, forward-mode tangents), which run only where JAX sees a GPU: the same ``render`` call is evaluated
  under ``jax.default_device`` of the GPU and of the CPU, so XLA picks the CUDA kernel for
  one and the CPU kernel for the other.

``experiments/gpu_check.sh`` is the prepared script that runs this module on a GPU machine.
"""
from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax import Camera, render
from udgs_jax.geometry import retract
from udgs_jax.splatting import project, rasterize

REPO = Path(__file__).resolve().parents[1]
CU_SOURCE = REPO / "ffi" / "rasterize_cuda.cu"
rasterize_module = sys.modules["udgs_jax.splatting.rasterize"]


def _ffi_include_dir() -> str:
    import jaxlib

    return os.path.join(os.path.dirname(jaxlib.__file__), "include")


# --------------------------------------------------------------------------------------
# build checks (no GPU needed)


@pytest.mark.skipif(shutil.which("nvcc") is None, reason="nvcc not found: the CUDA sources cannot be compiled here")
def test_cuda_sources_compile():
    """The kernel compiles for one arch without warnings of its own: front end and device code
    generation always; ptxas and the host object too unless the installed extension was built
    from this very source (newer than it), whose build ran them for every configured arch
    (ptxas is two thirds of the 34 s a full compile takes on the 2-core machines)."""
    mod = _cuda_module()
    built = mod is not None and os.path.getmtime(mod.__file__) >= os.path.getmtime(CU_SOURCE)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "rasterize_cuda.ptx" if built else "rasterize_cuda.o")
        cmd = [
            shutil.which("nvcc"), "-std=c++17", "-O3", "-arch=sm_80", "-Xcompiler", "-fPIC",
            "-isystem", _ffi_include_dir(), "--ptx" if built else "-c", str(CU_SOURCE), "-o", out,
        ]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        log = res.stdout + res.stderr
        assert res.returncode == 0, f"nvcc failed ({' '.join(cmd)}):\n{log}"
        own = [line for line in log.splitlines() if "rasterize_cuda.cu" in line and "warning" in line]
        assert not own, "nvcc warnings in rasterize_cuda.cu:\n" + "\n".join(own)
        assert os.path.getsize(out) > 0


def _cuda_module():
    try:
        from udgs_jax.splatting import _rasterizer_cuda  # type: ignore[attr-defined]
    except ImportError:
        return None
    return _rasterizer_cuda


def test_cuda_module_imports_without_gpu():
    """Where the extension was built, it imports, matches the ABI and is registered (no CUDA call)."""
    mod = _cuda_module()
    if mod is None:
        if shutil.which("nvcc") is not None:
            pytest.skip("nvcc is here but _rasterizer_cuda was not built: reinstall with `pip install -e .`")
        pytest.skip("CUDA rasterizer not built (no nvcc at install time)")
    assert mod.abi_version() == rasterize_module.ABI_VERSION
    regs = mod.registrations()
    assert set(regs) == {rasterize_module.FWD_TARGET, rasterize_module.BWD_TARGET, rasterize_module.JVP_TARGET}
    assert rasterize_module.HAS_CUDA
    # Registering a CUDA target on a CPU-only jaxlib is accepted (it is just never used).
    for name, capsule in regs.items():
        jax.ffi.register_ffi_target(name + "_udgs_test", capsule, platform="CUDA")
    # and the CPU path is untouched by the registration
    scene = random_scene(0, n=20, dtype=np.float32)
    with jax.default_device(jax.devices("cpu")[0]):
        out = jax.jit(render, static_argnums=5)(*scene, CAM, jnp.eye(4, dtype=jnp.float32))
    assert np.isfinite(np.asarray(out.color)).all()


# --------------------------------------------------------------------------------------
# CPU vs CUDA (GPU only)


def _gpus():
    try:
        return jax.devices("gpu")
    except RuntimeError:
        return []


def _gpu_skip_reason():
    if not _gpus():
        return "no GPU visible to JAX: the CPU-vs-CUDA comparison needs one"
    if not rasterize_module.HAS_CUDA:
        return "a GPU is visible but the CUDA rasterizer was not built (nvcc missing at install time)"
    return None


_GPU_SKIP = _gpu_skip_reason()
needs_gpu = pytest.mark.skipif(_GPU_SKIP is not None, reason=_GPU_SKIP or "")

CAM = Camera(fx=48.0, fy=50.0, cx=31.3, cy=23.7, width=64, height=48)
CAM_ODD = Camera(fx=40.0, fy=40.0, cx=18.2, cy=11.9, width=37, height=23)  # partial tiles on both axes
CAM_VGA = Camera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def random_scene(seed: int, n: int = 60, dtype=np.float64, spread: float = 1.0, depth=(1.5, 4.0),
                 scale=(0.03, 0.2), opacity=(0.1, 0.95)):
    rng = np.random.default_rng(seed)
    means = np.c_[rng.uniform(-spread, spread, (n, 2)), rng.uniform(*depth, (n, 1))]
    scales = rng.uniform(*scale, (n, 3))
    quats = rng.normal(size=(n, 4))
    colors = rng.uniform(0, 1, (n, 3))
    opacities = rng.uniform(*opacity, (n,))
    return tuple(np.asarray(a, dtype) for a in (means, scales, quats, colors, opacities))


def pose(seed: int, dtype=np.float64, mag: float = 0.05):
    tau = np.random.default_rng(seed + 1000).normal(size=6) * mag
    return np.asarray(retract(jnp.asarray(tau, dtype), jnp.eye(4, dtype=dtype)))


def weights(seed: int, cam: Camera, dtype):
    rng = np.random.default_rng(seed + 7)
    return tuple(np.asarray(rng.normal(size=s), dtype)
                 for s in ((cam.height, cam.width, 3), (cam.height, cam.width), (cam.height, cam.width)))


def on_device(dev, fn, *args):
    """Run ``jit(fn)(*args)`` with everything placed on ``dev``; results as numpy."""
    with jax.default_device(dev):
        args = jax.device_put(args, dev)
        return jax.tree_util.tree_map(np.asarray, jax.jit(fn)(*args))


def both(fn, *args):
    return on_device(_gpus()[0], fn, *args), on_device(jax.devices("cpu")[0], fn, *args)


def loss_fn(cam, w, means, scales, quats, colors, opacities, tau, T0):
    out = render(means, scales, quats, colors, opacities, cam, retract(tau, T0))
    wc, wd, wa = w
    return jnp.sum(out.color * wc) + jnp.sum(out.depth * wd) + jnp.sum(out.alpha * wa)


ARGNAMES = ("means", "scales", "quats", "colors", "opacities", "tau")


def grads_fn(cam, w):
    return jax.grad(functools.partial(loss_fn, cam, w), argnums=tuple(range(6)))


def assert_render_close(g, c, atol, max_touch_diff=0):
    for k in ("color", "depth", "alpha"):
        np.testing.assert_allclose(getattr(g, k), getattr(c, k), atol=atol, err_msg=k)
    np.testing.assert_array_equal(g.radii, c.radii)
    diff = np.abs(g.n_touched.astype(np.int64) - c.n_touched.astype(np.int64))
    assert diff.sum() <= max_touch_diff, f"n_touched differs for {np.count_nonzero(diff)} Gaussians (sum {diff.sum()})"
    if max_touch_diff == 0:
        np.testing.assert_array_equal(g.visible, c.visible)


def assert_grads_close(gg, gc, rtol, atol_rel):
    for name, a, b in zip(ARGNAMES, gg, gc):
        scale = float(np.max(np.abs(b)))
        assert scale > 0, f"CPU gradient w.r.t. {name} vanished: degenerate scene"
        assert np.all(np.isfinite(a)), name
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol_rel * scale, err_msg=name)


@needs_gpu
@pytest.mark.parametrize("seed", [0, 1])
def test_forward_float64(x64, seed):
    scene = random_scene(seed, n=150)
    T = pose(seed)
    g, c = both(lambda *a: render(*a, CAM, T), *scene)
    assert float(np.mean(c.alpha)) > 0.2, "scene should cover the image"
    assert g.color.dtype == np.float64
    assert_render_close(g, c, atol=1e-12)


@needs_gpu
@pytest.mark.parametrize("seed", [2, 3])
def test_forward_float32(seed):
    scene = random_scene(seed, n=150, dtype=np.float32)
    T = pose(seed, np.float32)
    g, c = both(lambda *a: render(*a, CAM, T), *scene)
    assert g.color.dtype == np.float32
    # expf on the device and in libm may differ by an ulp: allow a rare threshold flip.
    assert_render_close(g, c, atol=2e-5, max_touch_diff=2)


@needs_gpu
@pytest.mark.parametrize("seed", [0, 5])
def test_gradients_float64(x64, seed):
    scene = random_scene(seed, n=80)
    T0 = pose(seed)
    w = weights(seed, CAM, np.float64)
    gg, gc = both(grads_fn(CAM, w), *scene, np.zeros(6), T0)
    assert_grads_close(gg, gc, rtol=1e-7, atol_rel=1e-9)


@needs_gpu
def test_gradients_float32():
    scene = random_scene(4, n=80, dtype=np.float32)
    T0 = pose(4, np.float32)
    w = weights(4, CAM, np.float32)
    gg, gc = both(grads_fn(CAM, w), *scene, np.zeros(6, np.float32), T0)
    for name, a, b in zip(ARGNAMES, gg, gc):
        a, b = a.ravel(), b.ravel()
        cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
        assert cos > 0.9999, f"{name}: cosine {cos}"
        np.testing.assert_allclose(a, b, atol=1e-3 * np.abs(b).max(), err_msg=name)


@needs_gpu
def test_odd_image_size(x64):
    scene = random_scene(13, n=70)
    w = weights(13, CAM_ODD, np.float64)
    g, c = both(lambda *a: render(*a, CAM_ODD, np.eye(4)), *scene)
    assert_render_close(g, c, atol=1e-12)
    gg, gc = both(grads_fn(CAM_ODD, w), *scene, np.zeros(6), np.eye(4))
    assert_grads_close(gg, gc, rtol=1e-7, atol_rel=1e-9)


@needs_gpu
def test_dense_vga_scene_many_batches_and_saturation(x64):
    """640x480, thousands of overlapping splats: tiles hold more than one 256-Gaussian batch,
    pixels saturate (T < 1e-4) and stop early, splats straddle many tiles."""
    scene = random_scene(21, n=6000, spread=1.2, depth=(1.0, 6.0), scale=(0.01, 0.15), opacity=(0.3, 0.99))
    T = pose(21)
    w = weights(21, CAM_VGA, np.float64)
    g, c = both(lambda *a: render(*a, CAM_VGA, T), *scene)
    assert float(np.mean(c.alpha > 0.999)) > 0.05, "the scene should saturate some pixels (T < 1e-3)"
    assert_render_close(g, c, atol=1e-11)
    gg, gc = both(grads_fn(CAM_VGA, w), *scene, np.zeros(6), T)
    assert_grads_close(gg, gc, rtol=1e-6, atol_rel=1e-8)


@needs_gpu
def test_dense_vga_scene_float32():
    scene = random_scene(22, n=20000, spread=1.2, depth=(1.0, 6.0), scale=(0.01, 0.1), dtype=np.float32)
    T = pose(22, np.float32)
    g, c = both(lambda *a: render(*a, CAM_VGA, T), *scene)
    for k in ("color", "depth", "alpha"):
        err = np.abs(getattr(g, k) - getattr(c, k))
        assert np.quantile(err, 0.999) < 1e-4 and err.max() < 5e-2, (k, err.max())
    np.testing.assert_array_equal(g.radii, c.radii)
    touched_diff = np.abs(g.n_touched.astype(np.int64) - c.n_touched)
    assert np.mean(touched_diff > 0) < 1e-3


@needs_gpu
@pytest.mark.parametrize("n_features", [1, 4, 7, 11])
def test_rasterize_generic_features(x64, n_features):
    """Feature chunking (4 per launch up to F = 4, else chunks of 8) and all four cotangents."""
    scene = random_scene(12, n=60)
    proj = project(*(jnp.asarray(a) for a in (scene[0], scene[1], scene[2], scene[4])), CAM, jnp.asarray(pose(12)))
    feats = np.random.default_rng(n_features).normal(size=(60, n_features))
    args = (np.asarray(proj.means2d), np.asarray(proj.conics), scene[4], feats, np.asarray(proj.depths),
            np.asarray(proj.rects))
    wf = np.random.default_rng(3).normal(size=(CAM.height, CAM.width, n_features))
    wa = np.random.default_rng(4).normal(size=(CAM.height, CAM.width))

    def fwd(m, c, o, f, d, r):
        return rasterize(m, c, o, f, d, r, CAM.width, CAM.height)

    def loss(m, c, o, f, d, r):
        out = fwd(m, c, o, f, d, r)
        return jnp.sum(jnp.sin(out.features) * wf) + jnp.sum(out.alpha * wa)

    g, c = both(fwd, *args)
    np.testing.assert_allclose(g.features, c.features, atol=1e-12)
    np.testing.assert_allclose(g.alpha, c.alpha, atol=1e-12)
    np.testing.assert_array_equal(g.n_touched, c.n_touched)
    gg, gc = both(jax.grad(loss, argnums=(0, 1, 2, 3)), *args)
    for name, a, b in zip(("means2d", "conics", "opacities", "features"), gg, gc):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-10 * max(1.0, np.abs(b).max()), err_msg=name)


@needs_gpu
def test_empty_and_fully_culled_scenes():
    z3, z4 = np.zeros((0, 3), np.float32), np.zeros((0, 4), np.float32)
    g, c = both(lambda *a: render(*a, CAM, np.eye(4, dtype=np.float32)), z3, z3, z4, z3, np.zeros((0,), np.float32))
    assert g.color.shape == (CAM.height, CAM.width, 3)
    assert np.abs(g.color).max() == 0 and g.alpha.max() == 0
    scene = list(random_scene(3, n=30, dtype=np.float32))
    scene[0][:, 2] = -2.0  # all behind the camera
    g, c = both(lambda *a: render(*a, CAM, np.eye(4, dtype=np.float32)), *scene)
    assert np.abs(g.color).max() == 0 and not g.visible.any()
    w = weights(3, CAM, np.float32)
    gg, _ = both(grads_fn(CAM, w), *scene, np.zeros(6, np.float32), np.eye(4, dtype=np.float32))
    for a in gg:
        np.testing.assert_array_equal(a, 0.0)


@needs_gpu
def test_nan_inputs_match_cpu():
    scene = [np.array(a) for a in random_scene(9, n=40, dtype=np.float32)]
    scene[0][0] = np.nan  # mean: culled
    scene[4][2] = np.nan  # opacity: culled
    scene[3][5] = np.nan  # colour of a live Gaussian: NaN where it is blended
    g, c = both(lambda *a: render(*a, CAM, np.eye(4, dtype=np.float32)), *scene)
    np.testing.assert_array_equal(np.isfinite(g.color), np.isfinite(c.color))
    m = np.isfinite(c.color)
    np.testing.assert_allclose(g.color[m], c.color[m], atol=2e-5)
    np.testing.assert_allclose(g.alpha, c.alpha, atol=2e-5)


@needs_gpu
def test_vmap_and_scan_on_gpu():
    scene = random_scene(2, n=50, dtype=np.float32)
    T0 = pose(2, np.float32)
    taus = np.asarray(np.random.default_rng(0).normal(size=(3, 6)) * 0.02, np.float32)

    def batched(taus, *scene):
        return jax.vmap(lambda t: render(*scene, CAM, retract(t, T0)).color)(taus)

    def looped(taus, *scene):
        return jax.lax.map(lambda t: render(*scene, CAM, retract(t, T0)).color, taus)

    gpu = _gpus()[0]
    a = on_device(gpu, batched, taus, *scene)
    b = on_device(gpu, looped, taus, *scene)
    c = on_device(jax.devices("cpu")[0], batched, taus, *scene)
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(a, c, atol=2e-5)


# --------------------------------------------------------------------------------------
# forward mode (udgs_rasterize_jvp), CPU vs CUDA (GPU only)


def images_fn(cam, means, scales, quats, colors, opacities, tau, T0):
    out = render(means, scales, quats, colors, opacities, cam, retract(tau, T0))
    return out.color, out.depth, out.alpha


def pose_jacobian_fn(cam):
    """jacfwd w.r.t. the 6-vector pose tangent: one JVP kernel call with K = 6."""
    def f(means, scales, quats, colors, opacities, tau, T0):
        return jax.jacfwd(lambda t: images_fn(cam, means, scales, quats, colors, opacities, t, T0))(tau)
    return f


def jvp_all_fn(cam):
    def f(primals, tangents, T0):
        return jax.jvp(lambda *a: images_fn(cam, *a, T0), tuple(primals), tuple(tangents))[1]
    return f


def assert_tangents_close(tg, tc, rtol, atol_rel):
    for name, a, b in zip(("color", "depth", "alpha"), tg, tc):
        scale = float(np.max(np.abs(b)))
        assert scale > 0, f"CPU tangent of {name} vanished: degenerate scene"
        assert np.all(np.isfinite(a)), name
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol_rel * scale, err_msg=name)


@needs_gpu
@pytest.mark.parametrize("seed", [0, 5])
def test_jvp_pose_jacobian_float64(x64, seed):
    scene = random_scene(seed, n=80)
    T0 = pose(seed)
    jg, jc = both(pose_jacobian_fn(CAM), *scene, np.zeros(6), T0)
    assert jg[0].shape == (CAM.height, CAM.width, 3, 6)
    assert_tangents_close(jg, jc, rtol=1e-7, atol_rel=1e-9)


@needs_gpu
def test_jvp_pose_jacobian_float32():
    scene = random_scene(4, n=80, dtype=np.float32)
    T0 = pose(4, np.float32)
    jg, jc = both(pose_jacobian_fn(CAM), *scene, np.zeros(6, np.float32), T0)
    for name, a, b in zip(("color", "depth", "alpha"), jg, jc):
        a, b = a.reshape(-1, 6), b.reshape(-1, 6)
        for k in range(6):
            cos = a[:, k] @ b[:, k] / (np.linalg.norm(a[:, k]) * np.linalg.norm(b[:, k]))
            assert cos > 0.9999, f"{name}, pose component {k}: cosine {cos}"
        np.testing.assert_allclose(a, b, atol=1e-3 * np.abs(b).max(), err_msg=name)


@needs_gpu
def test_jvp_all_inputs_odd_image_size(x64):
    scene = random_scene(13, n=70)
    rng = np.random.default_rng(14)
    primals = [*scene, np.zeros(6)]
    tangents = [rng.normal(size=np.shape(a)) for a in primals]
    tg, tc = both(jvp_all_fn(CAM_ODD), primals, tangents, np.eye(4))
    assert_tangents_close(tg, tc, rtol=1e-7, atol_rel=1e-9)


@needs_gpu
@pytest.mark.parametrize("n_features", [1, 4, 7, 11])
def test_jvp_generic_features_many_tangents(x64, n_features):
    """Feature chunks (4, else 8 per launch) x tangent chunks (6 per launch): K = 9 directions."""
    scene = random_scene(12, n=60)
    proj = project(*(jnp.asarray(a) for a in (scene[0], scene[1], scene[2], scene[4])), CAM, jnp.asarray(pose(12)))
    rng = np.random.default_rng(n_features)
    feats = rng.normal(size=(60, n_features))
    prim = (np.asarray(proj.means2d), np.asarray(proj.conics), scene[4], feats)
    rest = (np.asarray(proj.depths), np.asarray(proj.rects))
    tans = tuple(rng.normal(size=(9, *np.shape(a))) for a in prim)

    def f(prim, tans, rest):
        def tile(*p):
            r = rasterize(*p, *rest, CAM.width, CAM.height)
            return r.features, r.alpha
        return jax.vmap(lambda *t: jax.jvp(tile, prim, t)[1])(*tans)

    (fg, ag), (fc, ac) = both(f, prim, tans, rest)
    assert fg.shape == (9, CAM.height, CAM.width, n_features)
    np.testing.assert_allclose(fg, fc, rtol=1e-7, atol=1e-10 * max(1.0, np.abs(fc).max()))
    np.testing.assert_allclose(ag, ac, rtol=1e-7, atol=1e-10 * max(1.0, np.abs(ac).max()))


@needs_gpu
def test_jvp_dense_vga_scene(x64):
    """640x480, thousands of splats (several 32-Gaussian JVP batches per tile, saturation)."""
    scene = random_scene(21, n=6000, spread=1.2, depth=(1.0, 6.0), scale=(0.01, 0.15), opacity=(0.3, 0.99))
    T = pose(21)
    jg, jc = both(pose_jacobian_fn(CAM_VGA), *scene, np.zeros(6), T)
    assert_tangents_close(jg, jc, rtol=1e-6, atol_rel=1e-8)


@needs_gpu
def test_jvp_empty_and_culled_scenes():
    z3, z4 = np.zeros((0, 3), np.float32), np.zeros((0, 4), np.float32)
    jg, _ = both(pose_jacobian_fn(CAM), z3, z3, z4, z3, np.zeros((0,), np.float32), np.zeros(6, np.float32),
                 np.eye(4, dtype=np.float32))
    for a in jg:
        np.testing.assert_array_equal(a, 0.0)
    scene = list(random_scene(3, n=30, dtype=np.float32))
    scene[0][:, 2] = -2.0  # all behind the camera
    jg, _ = both(pose_jacobian_fn(CAM), *scene, np.zeros(6, np.float32), np.eye(4, dtype=np.float32))
    for a in jg:
        np.testing.assert_array_equal(a, 0.0)
