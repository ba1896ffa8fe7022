"""The component stack (udgs_jax.splatting.components): ``jnp.stack(xs, -1)`` and the
slicing back, as primitives XLA cannot fuse into, must give jnp's numbers under jit,
jvp, grad, linearize and vmap, for every dtype the projection uses."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from udgs_jax.splatting import components as C


def test_cpu_kernel_is_built():
    # without it the projection silently falls back to jnp.stack (correct, several times slower)
    assert C.HAS_CPU_KERNEL
    xs = [jnp.ones(3)] * 2
    assert "udgs_stack_components" in jax.jit(C.stack).lower(xs).as_text()


@settings(max_examples=25, deadline=None)
@given(k=st.integers(1, 5), shape=st.lists(st.integers(0, 6), min_size=0, max_size=3),
       dtype=st.sampled_from(["float32", "float64", "int32"]), seed=st.integers(0, 2**31 - 1))
def test_stack_and_unstack_equal_jnp(k, shape, dtype, seed):
    rng = np.random.default_rng(seed)
    with jax.enable_x64(dtype == "float64"):
        xs = [jnp.asarray((rng.standard_normal(shape) * 100).astype(dtype)) for _ in range(k)]
        got = jax.jit(C.stack)(xs)
        want = jnp.stack(xs, -1)
        assert got.shape == want.shape and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
        for a, b in zip(jax.jit(C.unstack)(want), xs):
            np.testing.assert_array_equal(a, b)


def test_mixed_operands_are_refused():
    with pytest.raises(ValueError, match="one shape and dtype"):
        C.stack([jnp.ones(3), jnp.ones(4)])
    with pytest.raises(ValueError, match="one shape and dtype"):
        C.stack([jnp.ones(3), jnp.ones(3, jnp.int32)])


def _f(stack, unstack):
    def f(a, b, X):
        u0, u1, u2 = unstack(X)
        s = stack([jnp.sin(a) * u0, b * b + u2, a * b * u1])
        return jnp.sum(jnp.cos(s) * jnp.arange(1.0, 4.0, dtype=s.dtype))
    return f


@pytest.fixture
def args():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        yield tuple(jnp.asarray(v) for v in (rng.standard_normal(7), rng.standard_normal(7), rng.standard_normal((7, 3))))


def test_derivatives_equal_jnp(args):
    with jax.enable_x64(True):
        ours = _f(C.stack, C.unstack)
        ref = _f(lambda xs: jnp.stack(xs, -1), lambda X: tuple(X[..., j] for j in range(X.shape[-1])))
        for a, b in zip(jax.jit(jax.grad(ours, argnums=(0, 1, 2)))(*args), jax.grad(ref, argnums=(0, 1, 2))(*args)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        tangents = tuple(jnp.ones_like(a) * 0.3 for a in args)
        np.testing.assert_allclose(jax.jvp(ours, args, tangents)[1], jax.jvp(ref, args, tangents)[1], rtol=1e-12)
        for a, b in zip(jax.jacfwd(ours, argnums=(0, 1, 2))(*args), jax.jacrev(ref, argnums=(0, 1, 2))(*args)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        _, lin = jax.linearize(ours, *args)
        np.testing.assert_allclose(lin(*tangents), jax.jvp(ref, args, tangents)[1], rtol=1e-12)


def test_vmap_equals_jnp(args):
    with jax.enable_x64(True):
        a, b, X = args
        batch = (jnp.stack([a, 2 * a]), b, jnp.stack([X, X + 1], 1))  # mapped on 0, unmapped, mapped on 1
        ours = jax.vmap(_f(C.stack, C.unstack), in_axes=(0, None, 1))
        ref = jax.vmap(_f(lambda xs: jnp.stack(xs, -1), lambda X: tuple(X[..., j] for j in range(3))), in_axes=(0, None, 1))
        np.testing.assert_allclose(jax.jit(ours)(*batch), ref(*batch), rtol=1e-12)
        np.testing.assert_allclose(jax.grad(lambda *z: ours(*z).sum(), argnums=2)(*batch),
                                   jax.grad(lambda *z: ref(*z).sum(), argnums=2)(*batch), rtol=1e-12)
