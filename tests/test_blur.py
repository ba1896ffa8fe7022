"""The separable window sum of SSIM (udgs_jax.slam.blur): the CPU kernel against the banded
matrix products of its pure-JAX reference, values and derivatives (reverse and forward),
in float64, and the kernel's adjoint against the transpose identity."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from udgs_jax.slam import blur
from udgs_jax.slam.losses import _gaussian_window, ssim_map


def test_cpu_kernel_is_built():
    assert blur.HAS_CPU_KERNEL
    assert "udgs_window_sum" in jax.jit(lambda x: blur.window_sum(x, [0.5, 0.5])).lower(jnp.ones((4, 4, 1))).as_text()


@settings(max_examples=30, deadline=None)
@given(k=st.integers(1, 11), H=st.integers(0, 20), W=st.integers(0, 20), C=st.integers(1, 7),
       batch=st.integers(0, 2), seed=st.integers(0, 2**31 - 1))
def test_window_sum_and_adjoint_equal_the_reference(k, H, W, C, batch, seed):
    H, W = H + k, W + k  # at least the window
    rng = np.random.default_rng(seed)
    taps = rng.random(k)
    lead = (batch,) if batch else ()
    with jax.enable_x64(True):
        x = jnp.asarray(rng.standard_normal(lead + (H, W, C)))
        y = jax.jit(lambda x: blur.window_sum(x, taps))(x)
        np.testing.assert_allclose(y, blur.window_sum_reference(x, taps), rtol=1e-12, atol=1e-12)
        u = jnp.asarray(rng.standard_normal(y.shape))
        xt = jax.jit(lambda u: blur.window_sum_adjoint(u, taps))(u)
        assert xt.shape == x.shape
        # <W x, u> = <x, W^T u>
        np.testing.assert_allclose(jnp.vdot(y, u), jnp.vdot(x, xt), rtol=1e-10, atol=1e-10)


def test_float32_matches_the_reference():
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.random((40, 50, 15), np.float32))
    g = _gaussian_window()
    np.testing.assert_allclose(jax.jit(lambda x: blur.window_sum(x, g))(x), blur.window_sum_reference(x, g),
                               rtol=1e-5, atol=1e-6)


def test_derivatives_equal_the_reference():
    g = _gaussian_window()
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        a, b = (jnp.asarray(rng.random((24, 30, 3))) for _ in range(2))
        ours = lambda a, b: jnp.sum(jnp.sin(blur.window_sum(jnp.concatenate([a, a * b], -1), g)))  # noqa: E731
        ref = lambda a, b: jnp.sum(jnp.sin(blur.window_sum_reference(jnp.concatenate([a, a * b], -1), g)))  # noqa: E731
        for u, v in zip(jax.jit(jax.grad(ours, argnums=(0, 1)))(a, b), jax.grad(ref, argnums=(0, 1))(a, b)):
            np.testing.assert_allclose(u, v, rtol=1e-10, atol=1e-12)
        t = (jnp.asarray(rng.standard_normal(a.shape)), jnp.asarray(rng.standard_normal(b.shape)))
        np.testing.assert_allclose(jax.jvp(ours, (a, b), t)[1], jax.jvp(ref, (a, b), t)[1], rtol=1e-10)
        _, lin = jax.linearize(ours, a, b)
        np.testing.assert_allclose(lin(*t), jax.jvp(ref, (a, b), t)[1], rtol=1e-10)
        # second order: the adjoint's own transpose is the window sum
        hv = jax.grad(lambda a: jnp.vdot(jax.grad(ours)(a, b), t[0]))(a)
        hv_ref = jax.grad(lambda a: jnp.vdot(jax.grad(ref)(a, b), t[0]))(a)
        np.testing.assert_allclose(hv, hv_ref, rtol=1e-8, atol=1e-10)


def test_vmap_equals_the_reference():
    g = _gaussian_window(5, 1.0)
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        x = jnp.asarray(rng.random((12, 2, 14, 3)))  # batch on axis 1: among the window's axes
        got = jax.vmap(lambda x: blur.window_sum(x, g), in_axes=1)(x)
        np.testing.assert_allclose(got, jax.vmap(lambda x: blur.window_sum_reference(x, g), in_axes=1)(x), rtol=1e-12)


def test_ssim_map_on_the_kernel_equals_the_reference():
    rng = np.random.default_rng(4)
    a, b = (jnp.asarray(rng.random((60, 80, 3), np.float32)) for _ in range(2))
    got = jax.jit(ssim_map)(a, b)
    import udgs_jax.slam.losses as L
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(L, "window_sum", blur.window_sum_reference)
        want = L.ssim_map(a, b)
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="H, W >= 11"):
        blur.window_sum(jnp.ones((8, 30, 3)), _gaussian_window())
    with pytest.raises(ValueError, match="float32 or float64"):
        blur.window_sum(jnp.ones((20, 20, 3), jnp.int32), _gaussian_window())


def test_thread_count_does_not_change_the_result(monkeypatch):
    # each output row is written by one item of the parallel for, in a fixed order
    rng = np.random.default_rng(5)
    x = jnp.asarray(rng.random((61, 47, 15), np.float32))
    g = _gaussian_window()
    f = jax.jit(lambda x: (blur.window_sum(x, g), blur.window_sum_adjoint(x, g)))
    many = f(x)
    monkeypatch.setenv("UDGS_NUM_THREADS", "1")
    one = jax.jit(lambda x: (blur.window_sum(x, g), blur.window_sum_adjoint(x, g)))(x + 0.0)
    for a, b in zip(many, one):
        np.testing.assert_array_equal(a, b)
