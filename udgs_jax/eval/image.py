"""Rendering metrics: PSNR over valid pixels and SSIM (LPIPS is in ``udgs_jax.eval.lpips``).

PSNR and SSIM are written in jax.numpy (they accept numpy or jax arrays and jit); images
are float [H, W, C] in ``[0, data_range]``.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


def psnr(img, ref, mask=None, data_range: float = 1.0) -> jnp.ndarray:
    """Peak signal-to-noise ratio (dB) over the pixels where ``mask`` is True.

    Args:
        img, ref: float [H, W, C] (or [H, W]).
        mask: bool [H, W] (broadcast over channels) or None for all pixels.
    Returns:
        float32 scalar; +inf when the images are equal on the mask.
    """
    img, ref = jnp.asarray(img, jnp.float32), jnp.asarray(ref, jnp.float32)
    if img.shape != ref.shape:
        raise ValueError(f"psnr: shapes differ, {img.shape} vs {ref.shape}")
    se = (img - ref) ** 2
    if mask is None:
        mse = jnp.mean(se)
    else:
        m = jnp.asarray(mask, jnp.float32)
        if se.ndim == 3:
            m = jnp.broadcast_to(m[..., None], se.shape)
        mse = jnp.sum(se * m) / jnp.maximum(jnp.sum(m), 1.0)
    return 10.0 * jnp.log10(data_range**2 / mse)


def _gaussian_kernel(size: int, sigma: float) -> np.ndarray:
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def _blur(x: jnp.ndarray, g: jnp.ndarray) -> jnp.ndarray:
    """Separable 'valid' filter of [H, W, C] by the 1-D kernel g."""
    k = g.shape[0]
    H, W = x.shape[0], x.shape[1]
    rows = sum(g[i] * x[i : H - k + 1 + i] for i in range(k))
    return sum(g[i] * rows[:, i : W - k + 1 + i] for i in range(k))


@functools.partial(jax.jit, static_argnames=("data_range", "win_size", "sigma", "return_map"))
def _ssim(img, ref, mask, data_range, win_size, sigma, return_map):
    g = jnp.asarray(_gaussian_kernel(win_size, sigma))
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mu_x, mu_y = _blur(img, g), _blur(ref, g)
    sxx = _blur(img * img, g) - mu_x**2
    syy = _blur(ref * ref, g) - mu_y**2
    sxy = _blur(img * ref, g) - mu_x * mu_y
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    if return_map:
        return s
    if mask is None:
        return jnp.mean(s)
    m = mask.astype(jnp.float32)[..., None]
    return jnp.sum(s * m) / jnp.maximum(jnp.sum(m) * s.shape[-1], 1.0)


def ssim(img, ref, mask=None, data_range: float = 1.0, win_size: int = 11, sigma: float = 1.5, return_map: bool = False):
    """Structural similarity with an 11x11 Gaussian window (sigma 1.5), K1 0.01, K2 0.03.

    Statistics use population (not sample) covariance and are averaged over channels
    and over the pixels whose whole window lies inside the image, which is what
    ``skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False)`` computes.

    Args:
        img, ref: float [H, W, C] or [H, W].
        mask: optional bool [H, W]; the mean is taken over window centres where it is True.
        return_map: return the float32 [H - 10, W - 10, C] SSIM map instead of its mean.
    """
    img, ref = jnp.asarray(img, jnp.float32), jnp.asarray(ref, jnp.float32)
    if img.shape != ref.shape:
        raise ValueError(f"ssim: shapes differ, {img.shape} vs {ref.shape}")
    if img.ndim == 2:
        img, ref = img[..., None], ref[..., None]
    if min(img.shape[:2]) < win_size:
        raise ValueError(f"ssim: image {img.shape[:2]} smaller than the {win_size}x{win_size} window")
    r = (win_size - 1) // 2
    m = None
    if mask is not None:
        m = jnp.asarray(mask, bool)[r : img.shape[0] - r, r : img.shape[1] - r]
    return _ssim(img, ref, m, float(data_range), int(win_size), float(sigma), bool(return_map))
