"""Per-Gaussian components and the arrays they are stacked into, for the projection.

The projection (:mod:`udgs_jax.splatting.projection`) computes everything as ``[N]``
components (structure of arrays) because XLA's CPU code for arrays with a minor axis of 3
is several times slower; the tile stage takes ``[N, 2]``, ``[N, 3]``, ``[N, 4]`` arrays.
Stacking the components with ``jnp.stack`` lets XLA fuse the whole chain behind them into
the stack's loop, which on the CPU then evaluates that chain once per output element and
without vectorising it: 12-13 ms for the conics of 65536 Gaussians, against 1.8 ms for the
three components as separate arrays (experiments/results/speed.md, "Custom calls where
XLA's CPU fusion went wrong").

:func:`stack` is ``jnp.stack(xs, -1)`` as a primitive that XLA cannot fuse into: a custom
call on the CPU (``ffi/stack_cpu.cc``), ``jnp.stack`` elsewhere (GPU fusion has no such
problem). It is linear, with :func:`unstack` (slices) as its transpose, so ``jvp``,
``grad``, ``linearize`` and ``vmap`` work as for ``jnp.stack``. :func:`unstack` is the
slicing the other way, with :func:`stack` as *its* transpose, so that the backward pass,
which sums the gradients of the components into the ``[N, 3]`` gradient of an input,
meets the same boundary. The depth sweep (:mod:`udgs_jax.depth.multiview`) stacks its
ZNCC window maps with it for the same reason.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.core import ShapedArray
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

TARGET = "udgs_stack_components"


def _register() -> bool:
    try:
        from udgs_jax.splatting import _stack_cpu  # type: ignore[attr-defined]
    except ImportError:
        return False  # an older build: jnp.stack everywhere (correct, slower on the CPU)
    for name, capsule in _stack_cpu.registrations().items():
        jax.ffi.register_ffi_target(name, capsule, platform="cpu")
    return True


HAS_CPU_KERNEL = _register()

stack_p = Primitive("udgs_stack_components")
unstack_p = Primitive("udgs_unstack_components")
unstack_p.multiple_results = True


def stack(components) -> jnp.ndarray:
    """``jnp.stack(components, -1)``: ``k`` arrays of one shape ``S`` and dtype ->
    ``[*S, k]``, each component computed once (a fusion boundary on the CPU)."""
    xs = [jnp.asarray(x) for x in components]
    shape, dtype = xs[0].shape, xs[0].dtype
    if any(x.shape != shape or x.dtype != dtype for x in xs):
        raise ValueError(f"stack: components of one shape and dtype, got {[(x.shape, x.dtype) for x in xs]}")
    return stack_p.bind(*xs)


def unstack(x: jnp.ndarray) -> tuple[jnp.ndarray, ...]:
    """The components ``x[..., j]`` of ``x [*S, k]``; its transpose is :func:`stack`."""
    return tuple(unstack_p.bind(jnp.asarray(x)))


# -- stack ---------------------------------------------------------------------------------

def _stack_abstract(*xs):
    return ShapedArray(xs[0].shape + (len(xs),), xs[0].dtype)


def _stack_jnp(*xs):
    return jnp.stack(xs, -1)


stack_p.def_abstract_eval(_stack_abstract)
stack_p.def_impl(lambda *xs: jax.jit(_stack_jnp)(*xs))
mlir.register_lowering(stack_p, mlir.lower_fun(_stack_jnp, multiple_results=False))
if HAS_CPU_KERNEL:
    mlir.register_lowering(stack_p, jax.ffi.ffi_lowering(TARGET), platform="cpu")


def _stack_transpose(ct, *xs):  # (a zero cotangent never gets here: deflinear2 answers it)
    parts = unstack(ct)
    return [p if ad.is_undefined_primal(x) else None for p, x in zip(parts, xs)]


ad.deflinear2(stack_p, _stack_transpose)


def _at_front(x, d, size):
    return jnp.broadcast_to(x, (size, *x.shape)) if d is None else jnp.moveaxis(x, d, 0)


def _stack_batch(axis_data, args, dims):
    if all(d is None for d in dims):
        return stack_p.bind(*args), None
    return stack_p.bind(*[_at_front(x, d, axis_data.size) for x, d in zip(args, dims)]), 0


batching.fancy_primitive_batchers[stack_p] = _stack_batch


# -- unstack -------------------------------------------------------------------------------

def _unstack_abstract(x):
    return [ShapedArray(x.shape[:-1], x.dtype)] * x.shape[-1]


def _unstack_jnp(x):
    return [x[..., j] for j in range(x.shape[-1])]


unstack_p.def_abstract_eval(_unstack_abstract)
unstack_p.def_impl(lambda x: jax.jit(_unstack_jnp)(x))
mlir.register_lowering(unstack_p, mlir.lower_fun(_unstack_jnp, multiple_results=True))


def _unstack_transpose(cts, x):
    cts = [ad.instantiate_zeros(c) for c in cts]
    return [stack_p.bind(*cts)]


ad.deflinear2(unstack_p, _unstack_transpose)


def _unstack_batch(axis_data, args, dims):
    (x,), (d,) = args, dims
    if d is None:
        return unstack_p.bind(x), [None] * x.shape[-1]
    return unstack_p.bind(jnp.moveaxis(x, d, 0)), [0] * x.shape[-1]


batching.fancy_primitive_batchers[unstack_p] = _unstack_batch
