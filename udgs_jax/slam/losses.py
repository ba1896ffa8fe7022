"""Losses of tracking and mapping (paper Eqs. 8-10) and their pixel masks.

Depth convention: the renderer's depth is ``D_hat = sum z_i alpha_i T_i`` (not divided by
the accumulated opacity). Tracking compares the *expected* depth ``D_hat / alpha`` with the
target on pixels where ``alpha`` exceeds ``track_alpha_depth`` (0.95, as MonoGS): there the
division removes the up-to-5 % bias toward zero of ``D_hat`` while the threshold keeps
half-covered pixels (whose expected depth is ill-defined) out of the pose gradient.
Mapping compares ``D_hat`` with ``alpha * D`` on every valid-depth pixel:
``D_hat - alpha D = sum_i w_i (z_i - D)`` pulls each Gaussian toward the target depth in
proportion to its blending weight and is zero at the right geometry whatever the opacity.
(The raw ``|D_hat - D|`` of MonoGS is biased: where ``alpha < 1`` it pushes the Gaussians
behind the surface; measured here as a 2-4 cm depth bias that tracking then inherits.)
A separate coverage term ``coverage * mean(1 - alpha)`` on valid-depth pixels then asks
for opacity where the depth says there is a surface (what the raw loss did implicitly).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from udgs_jax.eval.image import ssim


def scharr_magnitude(grey: jnp.ndarray) -> jnp.ndarray:
    """Scharr gradient magnitude of ``[H, W]`` (edge-replicated borders), like cv2.Scharr."""
    p = jnp.pad(grey, 1, mode="edge")
    c = lambda dy, dx: p[1 + dy : p.shape[0] - 1 + dy, 1 + dx : p.shape[1] - 1 + dx]
    gx = 3 * (c(-1, 1) - c(-1, -1)) + 10 * (c(0, 1) - c(0, -1)) + 3 * (c(1, 1) - c(1, -1))
    gy = 3 * (c(1, -1) - c(-1, -1)) + 10 * (c(1, 0) - c(-1, 0)) + 3 * (c(1, 1) - c(-1, 1))
    return jnp.sqrt(gx * gx + gy * gy + 1e-12)


def rgb_gradient_mask(rgb: jnp.ndarray, valid: jnp.ndarray, mult: float) -> jnp.ndarray:
    """MonoGS tracking mask: image gradient above ``mult`` x its median over ``valid``."""
    g = scharr_magnitude(rgb.mean(-1))
    med = jnp.nanmedian(jnp.where(valid, g, jnp.nan))
    return valid & (g > mult * med)


def apply_exposure(color: jnp.ndarray, exposure: jnp.ndarray) -> jnp.ndarray:
    """Affine exposure ``exp(a) I + b`` with ``exposure = [a, b]``."""
    return jnp.exp(exposure[0]) * color + exposure[1]


def _masked_mean(x: jnp.ndarray, m: jnp.ndarray) -> jnp.ndarray:
    m = m.astype(x.dtype)
    return jnp.sum(x * m) / jnp.maximum(jnp.sum(m), 1.0)


def tracking_loss(out, rgb, depth, depth_valid, rgb_mask, exposure, lam: float, alpha_depth: float):
    """Eq. 10 for tracking: ``lam * E_pho + (1 - lam) * E_geo``.

    E_pho: L1 of the exposure-corrected render, weighted by rendered opacity, on ``rgb_mask``
    (gradient and undistortion mask). E_geo: L1 of the expected depth on valid (filtered)
    depth where opacity > ``alpha_depth``.
    """
    img = apply_exposure(out.color, exposure)
    l1 = jnp.abs(img - rgb).sum(-1) * out.alpha
    e_pho = _masked_mean(l1, rgb_mask) / 3.0
    a = out.alpha
    dmask = depth_valid & (a > alpha_depth)
    d_exp = out.depth / jnp.maximum(a, 1e-6)
    e_geo = _masked_mean(jnp.abs(d_exp - depth), dmask)
    return lam * e_pho + (1.0 - lam) * e_geo


def dssim(img: jnp.ndarray, ref: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    """``1 - SSIM`` (11x11 Gaussian window, sigma 1.5) averaged over window centres in ``valid``:
    the structural term of the 3DGS loss, which rewards sharp edges that L1 alone blurs."""
    s = ssim(img, ref, return_map=True)  # [H - 10, W - 10, 3]
    v = valid[5:-5, 5:-5]
    return 1.0 - _masked_mean(s.mean(-1), v)


def mapping_loss(out, rgb, depth, depth_valid, rgb_valid, exposure, lam: float, alpha_depth: float = 0.0,
                 coverage: float = 0.0, ssim_weight: float = 0.0):
    """Eq. 10 for mapping: colour L1 on valid pixels (mixed with D-SSIM by ``ssim_weight``,
    as 3DGS), ``|D_hat - alpha D|`` on valid depth."""
    img = apply_exposure(out.color, exposure)
    e_pho = _masked_mean(jnp.abs(img - rgb).sum(-1), rgb_valid) / 3.0
    if ssim_weight > 0:
        e_pho = (1.0 - ssim_weight) * e_pho + ssim_weight * dssim(img, rgb, rgb_valid)
    dmask = depth_valid
    if alpha_depth > 0:
        dmask = dmask & (out.alpha > alpha_depth)
    e_geo = _masked_mean(jnp.abs(out.depth - out.alpha * depth), dmask)
    if coverage > 0:  # valid depth = an opaque surface: pull alpha toward 1 there
        e_geo = e_geo + coverage * _masked_mean(1.0 - out.alpha, depth_valid)
    return lam * e_pho + (1.0 - lam) * e_geo


def isotropy_loss(log_scales: jnp.ndarray, active: jnp.ndarray) -> jnp.ndarray:
    """``mean |s - mean(s)|`` over the active Gaussians (MonoGS's isotropy regulariser)."""
    s = jnp.exp(log_scales)
    dev = jnp.abs(s - s.mean(-1, keepdims=True)).sum(-1)
    return _masked_mean(dev, active)
