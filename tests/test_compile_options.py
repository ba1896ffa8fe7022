"""udgs_jax.compile_options: opt-in, version-gated, and actually handed to XLA."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from udgs_jax import compile_options as CO


def test_opt_in_and_version_gate(monkeypatch):
    monkeypatch.delenv(CO.ENV, raising=False)
    assert CO.compiler_options() == {}
    monkeypatch.setenv(CO.ENV, "1")
    monkeypatch.setattr(CO, "_jaxlib_minor", lambda: CO.MEASURED_ON[0])
    assert CO.compiler_options() == CO.FAST_COMPILE
    monkeypatch.setattr(CO, "_jaxlib_minor", lambda: (0, 99))  # a flag it may not know: not asked
    assert CO.compiler_options() == {}
    monkeypatch.setenv(CO.ENV, "0")
    monkeypatch.setattr(CO, "_jaxlib_minor", lambda: CO.MEASURED_ON[0])
    assert CO.compiler_options() == {}


def _f(x, k):
    return jnp.tanh(jnp.exp(-x * x) * k) + jnp.log1p(x * x) / k


def test_options_reach_xla_and_agree_with_the_defaults(monkeypatch):
    measured = CO._jaxlib_minor() in CO.MEASURED_ON
    monkeypatch.setenv(CO.ENV, "1")
    monkeypatch.setattr(CO, "_jaxlib_minor", lambda: CO.MEASURED_ON[0])
    x = jnp.linspace(-4.0, 4.0, 1001, dtype=jnp.float32)
    ref = jax.jit(_f, static_argnames="k")(x, k=3.0)
    if measured:  # the older emitters: the same values up to float rounding
        got = CO.jit(_f, static_argnames="k")(x, k=3.0)
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=2e-6, atol=2e-7)
    # the options are passed on: a flag XLA does not know fails the compilation
    monkeypatch.setattr(CO, "FAST_COMPILE", {"xla_no_such_flag_udgs": True})
    with pytest.raises(Exception, match="xla_no_such_flag_udgs"):
        CO.jit(_f, static_argnames="k")(x, k=3.0)
