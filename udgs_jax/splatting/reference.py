"""Dense pure-JAX reference of the tile stage: slow and obviously correct.

Every pixel is blended against every Gaussian in global depth order, with exactly the
conventions of the kernel (``ffi/rasterize_cpu.cc``): a Gaussian touches the pixels of the
tiles in its rectangle; ``power > 0`` and ``alpha < 1/255`` are skipped; ``alpha`` is clamped
to 0.99; a pixel stops before the Gaussian that would take its transmittance below 1e-4.
Because every tile's list is the global depth order restricted to that tile, one global
``lax.scan`` over the sorted Gaussians reproduces the per-tile lists.

Gradients come from JAX autodiff, which is what the tests hold the hand-written backward
pass of the kernel against. Cost is ``O(N * H * W)`` time and the scan stores
``O(N * H * W)`` residuals for autodiff: use it on small images.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from udgs_jax.splatting.projection import TILE_SIZE
from udgs_jax.splatting.rasterize import Raster

MIN_ALPHA = 1.0 / 255.0
MAX_ALPHA = 0.99
MIN_TRANSMITTANCE = 1e-4


def rasterize_reference(means2d, conics, opacities, features, depths, rects, width: int, height: int) -> Raster:
    """Same contract as :func:`udgs_jax.splatting.rasterize.rasterize`."""
    dt = jnp.result_type(means2d, conics, opacities, features)
    means2d, conics, opacities, features, depths = (
        jnp.asarray(a, dt) for a in (means2d, conics, opacities, features, depths)
    )
    rects = jnp.asarray(rects, jnp.int32)
    n, f = features.shape
    py, px = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    px, py = px.reshape(-1), py.reshape(-1)
    tile_x, tile_y = px // TILE_SIZE, py // TILE_SIZE
    pxf, pyf = px.astype(dt), py.astype(dt)

    live = (rects[:, 2] > rects[:, 0]) & (rects[:, 3] > rects[:, 1])
    key = jnp.where(live, jax.lax.stop_gradient(depths), jnp.inf)
    order = jnp.argsort(key, stable=True)

    def step(carry, g):
        trans, acc, done, touched = carry
        mx, my = means2d[g, 0], means2d[g, 1]
        a, b, c = conics[g, 0], conics[g, 1], conics[g, 2]
        dx, dy = pxf - mx, pyf - my
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = jnp.minimum(MAX_ALPHA, opacities[g] * jnp.exp(jnp.minimum(power, 0.0)))
        r = rects[g]
        inside = (tile_x >= r[0]) & (tile_x < r[2]) & (tile_y >= r[1]) & (tile_y < r[3])
        ok = live[g] & inside & (power <= 0) & (alpha >= MIN_ALPHA) & ~done
        test_t = trans * (1.0 - alpha)
        stop = ok & (test_t < MIN_TRANSMITTANCE)
        use = ok & ~stop
        w = jnp.where(use, alpha * trans, 0.0)
        acc = acc + w[:, None] * features[g][None, :]
        trans = jnp.where(use, test_t, trans)
        touched = touched.at[g].set(jnp.sum(use).astype(jnp.int32))
        return (trans, acc, done | stop, touched), None

    init = (
        jnp.ones((height * width,), dt),
        jnp.zeros((height * width, f), dt),
        jnp.zeros((height * width,), bool),
        jnp.zeros((n,), jnp.int32),
    )
    (trans, acc, _, touched), _ = jax.lax.scan(step, init, order)
    return Raster(acc.reshape(height, width, f), (1.0 - trans).reshape(height, width), touched)
