"""Opt-in XLA compiler options that make ``track_step`` and ``render_view`` compile faster.

XLA's CPU backend has two code generators for its fusions. The newer "fusion emitters" (its
default) give these programs their best run time; the older elemental emitters compile them
in two thirds to three quarters of the time and run them slightly slower. Measured side by
side on fr1_xyz at 320x240 (``python -m experiments.bench_compile``, two runs,
experiments/results/speed.md, "Compilation"): ``track_step`` 6.3-6.9 -> 4.7-4.9 s to compile
and 3-4 % slower a call, ``render_view`` 1.4x faster to compile and the same speed. ``map_step`` compiles in the same time
with either and runs 11 % slower with the older one, so it always keeps XLA's defaults.

A run with a warm persistent compilation cache (``experiments.tum``'s default) compiles
nothing and is better off with XLA's defaults, so they stay the default.
``UDGS_FAST_COMPILE=1`` in the environment (read when udgs_jax is imported) asks for the
faster compilation: for work that compiles more than it runs, such as the test suite
(tests/conftest.py sets it) or short runs without the cache. The option is scoped to these
programs (``jax.jit``'s ``compiler_options``): JAX code around udgs-jax keeps XLA's defaults.
Results agree with XLA's defaults up to float rounding.

The option is a flag of the jaxlib it was measured with; with another minor version it is
not asked (a flag that jaxlib does not know would fail the compilation).
"""
from __future__ import annotations

import functools
import os

import jax

ENV = "UDGS_FAST_COMPILE"
# jaxlib versions (major, minor) on which the option was measured and is a known flag.
MEASURED_ON = ((0, 10),)
FAST_COMPILE = {"xla_cpu_use_fusion_emitters": False}


def _jaxlib_minor() -> tuple[int, int]:
    import jaxlib

    try:
        major, minor = jaxlib.__version__.split(".")[:2]
        return int(major), int(minor)
    except ValueError:
        return (-1, -1)


def compiler_options() -> dict:
    """:data:`FAST_COMPILE` where ``$UDGS_FAST_COMPILE`` is 1 and jaxlib is of
    :data:`MEASURED_ON`, else none (XLA's defaults)."""
    if os.environ.get(ENV, "").strip().lower() not in ("1", "true", "yes", "on"):
        return {}
    return dict(FAST_COMPILE) if _jaxlib_minor() in MEASURED_ON else {}


def jit(fun=None, **kwargs):
    """``jax.jit`` with :func:`compiler_options` (read once, at decoration); usable as
    ``@jit``, ``@functools.partial(jit, static_argnames=...)`` or ``jit(f, ...)``."""
    if fun is None:
        return functools.partial(jit, **kwargs)
    return jax.jit(fun, compiler_options=compiler_options() or None, **kwargs)
