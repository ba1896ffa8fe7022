"""Losses of tracking and mapping (paper Eqs. 8-10) and their pixel masks.

Depth convention: the renderer's depth is ``D_hat = sum z_i alpha_i T_i`` (not divided by
the accumulated opacity). Mapping compares ``D_hat`` with ``alpha * D`` on every valid-depth
pixel: ``D_hat - alpha D = sum_i w_i (z_i - D)`` pulls each Gaussian toward the target depth
in proportion to its blending weight and is zero at the right geometry whatever the opacity.
(The raw ``|D_hat - D|`` of MonoGS is biased: where ``alpha < 1`` it pushes the Gaussians
behind the surface; measured here as a 2-4 cm depth bias that tracking then inherits.)
A separate coverage term ``coverage * mean(1 - alpha)`` on valid-depth pixels then asks
for opacity where the depth says there is a surface (what the raw loss did implicitly).
Tracking uses the same residual by default (``track_geo_form='mapping'``, every valid-depth
pixel, each weighted by its opacity). MonoGS's form compares the *expected* depth
``D_hat / alpha`` with the target where ``alpha`` exceeds ``track_alpha_depth`` (0.95),
which keeps half-covered pixels, whose expected depth is ill-defined, out of the pose
gradient (``'expected'``); on fr3_teddy it left the tracked trajectory 2 % short, the
mapping form 1.5 % (experiments/results/tracking_gn.md section 12).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax.slam.blur import window_sum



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


def geo_cost(r: jnp.ndarray, k: jnp.ndarray, kernel: str = "l1") -> jnp.ndarray:
    """Per-pixel robust cost of a depth residual ``r`` (metres) at threshold ``k``
    (broadcast against ``r``, metres): ``'l1'`` ``|r|`` (the paper; ``k`` unused);
    ``'huber'`` ``r^2 / (2k)`` inside ``k``, ``|r| - k / 2`` beyond (slope 1, as L1:
    least squares on the small, well-modelled errors); ``'cauchy'`` ``k log(1 + (r/k)^2)``
    (slope 1 at ``|r| = k`` and falling beyond: a gross prior error pulls less the larger it
    is, which neither L1 nor Huber gives)."""
    a = jnp.abs(r)
    if kernel == "l1":
        return a
    k = jnp.maximum(k, 1e-6)
    if kernel == "huber":
        return jnp.where(a <= k, 0.5 * r * r / k, a - 0.5 * k)
    if kernel == "cauchy":
        return k * jnp.log1p((r / k) ** 2)
    raise ValueError(f"unknown geometric kernel {kernel!r}")


def geo_residual(depth_render, alpha, depth, form: str = "mapping"):
    """The geometric residual ``[H, W]`` and its robust threshold's depth scale ``[H, W]``
    (times ``kernel_scale``): ``"mapping"`` ``D_hat - alpha D`` with ``alpha D`` (the alpha
    without a gradient: a threshold, not a path to the opacity), or ``"expected"``
    ``D_hat / alpha - D`` with ``D``."""
    if form == "mapping":
        return depth_render - alpha * depth, jax.lax.stop_gradient(alpha) * depth
    if form == "expected":
        return depth_render / jnp.maximum(alpha, 1e-6) - depth, depth
    raise ValueError(f"unknown geometric residual form {form!r}")


def tracking_loss(out, rgb, depth, depth_valid, rgb_mask, exposure, lam: float, alpha_depth: float,
                  depth_weight=None, kernel: str = "l1", kernel_scale: float = 0.05, geo_form: str = "expected"):
    """Eq. 10 for tracking: ``lam * E_pho + (1 - lam) * E_geo``.

    E_pho: L1 of the exposure-corrected render, weighted by rendered opacity, on ``rgb_mask``
    (gradient and undistortion mask). E_geo: the robust cost (:func:`geo_cost`, threshold
    ``kernel_scale * depth``; L1 by default) of the expected depth on valid (filtered)
    depth where opacity > ``alpha_depth``, each pixel weighted by ``depth_weight``
    ([H, W] in [0, 1], the prior's confidence; None = 1) and normalised by the pixel count,
    so that an unreliable prior weighs less against the colour term. ``geo_form``: the
    geometric residual, ``"expected"`` (``D_hat / alpha - D``) or ``"mapping"`` (mapping's
    ``D_hat - alpha D``; threshold ``kernel_scale * alpha * D``), as :func:`tracking_residuals`.
    """
    img = apply_exposure(out.color, exposure)
    l1 = jnp.abs(img - rgb).sum(-1) * out.alpha
    e_pho = _masked_mean(l1, rgb_mask) / 3.0
    a = out.alpha
    dmask = depth_valid & (a > alpha_depth)
    r_geo, d_scale = geo_residual(out.depth, a, depth, geo_form)
    cost = geo_cost(r_geo, kernel_scale * d_scale, kernel)
    if depth_weight is not None:
        cost = cost * depth_weight
    e_geo = _masked_mean(cost, dmask)
    return lam * e_pho + (1.0 - lam) * e_geo


def tracking_residuals(color, depth_render, alpha, rgb, depth, depth_valid, rgb_mask, exposure, lam: float,
                       alpha_depth: float, depth_weight=None, geo_form: str = "expected"):
    """The per-pixel residuals of :func:`tracking_loss` and the weights that make it their sum.

    Args: the render at the pose (``color [H, W, 3]``, ``depth_render [H, W]`` = D_hat,
    ``alpha [H, W]``) and the target as :func:`tracking_loss` takes it.
    Returns ``(r, c)``, both ``[H, W, 4]`` (3 colour channels, then depth): ``r`` the
    residuals ``alpha (exp(a) C + b - I)`` and ``D_hat / alpha - D`` (``geo_form``
    ``"expected"``) or ``D_hat - alpha D`` (``"mapping"``), zero off their masks;
    ``c`` the constant weights with ``sum(c |r|) == tracking_loss`` (``lam / (3 n_pho)`` on
    ``rgb_mask``, ``(1 - lam) / n_geo`` on valid depth with ``alpha > alpha_depth`` times
    ``depth_weight`` where given, else 0; the GN path's own Huber cost is its robust kernel).
    The masks and the normalisers depend on the primal only (no derivative), so that
    ``jax.jvp`` of this function is the Jacobian a Gauss-Newton step needs.
    """
    img = apply_exposure(color, exposure)
    dmask = depth_valid & (alpha > alpha_depth)
    r_pho = jnp.where(rgb_mask[..., None], alpha[..., None] * (img - rgb), 0.0)
    r_geo = jnp.where(dmask, geo_residual(depth_render, alpha, depth, geo_form)[0], 0.0)
    n_pho = jnp.maximum(jnp.sum(rgb_mask), 1).astype(r_pho.dtype)
    n_geo = jnp.maximum(jnp.sum(dmask), 1).astype(r_pho.dtype)
    c_pho = jnp.where(rgb_mask, lam / (3.0 * n_pho), 0.0)
    c_geo = jnp.where(dmask, (1.0 - lam) / n_geo, 0.0)
    if depth_weight is not None:
        c_geo = c_geo * depth_weight
    r = jnp.concatenate([r_pho, r_geo[..., None]], -1)
    c = jnp.concatenate([jnp.broadcast_to(c_pho[..., None], r_pho.shape), c_geo[..., None]], -1)
    return r, jax.lax.stop_gradient(c.astype(r.dtype))


def huber_cost(r: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """``sum c h_k(r)`` with the Huber function scaled to slope 1: ``h_k(r) = r^2 / (2k)`` for
    ``|r| <= k``, else ``|r| - k / 2``. As ``k -> 0`` it is ``sum c |r|``, the L1 tracking loss;
    ``k`` (broadcast against ``r``) is where the quadratic core ends."""
    a = jnp.abs(r)
    return jnp.sum(c * jnp.where(a <= k, 0.5 * r * r / k, a - 0.5 * k))


def huber_weights(r: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """IRLS weights of :func:`huber_cost`: ``c / max(|r|, k)``, so that ``weights * r`` is its
    gradient w.r.t. ``r`` (an outlier's pull is bounded by ``c``, as in L1)."""
    return c / jnp.maximum(jnp.abs(r), k)


def cauchy_cost(r: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """``sum c (k / 2) log(1 + (r / k)^2)``: the Cauchy (Lorentzian) cost with the same
    quadratic core ``r^2 / (2k)`` as :func:`huber_cost` near 0, whose influence falls off
    beyond ``k`` instead of staying at slope 1: a residual many thresholds away (a depth
    prior that is grossly wrong there) pulls almost nothing."""
    return jnp.sum(c * 0.5 * k * jnp.log1p((r / k) ** 2))


def cauchy_weights(r: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """IRLS weights of :func:`cauchy_cost`: ``c k / (k^2 + r^2)`` (``weights * r`` is its
    gradient w.r.t. ``r``)."""
    return c * k / (k * k + r * r)


def robust_cost(r: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray, cauchy_depth: bool = False) -> jnp.ndarray:
    """Gauss-Newton tracking's cost of ``r, c [..., 4]`` (colour x3, depth) at thresholds
    ``k [4]``: Huber on every channel, or with ``cauchy_depth`` (``geo_kernel='cauchy'``,
    the monocular overlay's) Cauchy on the depth channel."""
    if not cauchy_depth:
        return huber_cost(r, c, k)
    return huber_cost(r[..., :3], c[..., :3], k[:3]) + cauchy_cost(r[..., 3], c[..., 3], k[3])


def robust_weights(r: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray, cauchy_depth: bool = False) -> jnp.ndarray:
    """IRLS weights ``[..., 4]`` of :func:`robust_cost`."""
    if not cauchy_depth:
        return huber_weights(r, c, k)
    return jnp.concatenate([huber_weights(r[..., :3], c[..., :3], k[:3]),
                            cauchy_weights(r[..., 3:], c[..., 3:], k[3:])], -1)


def _gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def ssim_map(img: jnp.ndarray, ref: jnp.ndarray, win: int = 11, sigma: float = 1.5) -> jnp.ndarray:
    """SSIM map ``[H - win + 1, W - win + 1, C]`` of ``[H, W, C]`` images in [0, 1]: the same
    statistics as :func:`udgs_jax.eval.ssim` (Gaussian window, population covariance).

    The five local moments are blurred together in one separable window sum
    (:func:`udgs_jax.slam.blur.window_sum`: a kernel on the CPU, banded matrix products
    elsewhere); a mapping loss evaluates this hundreds of times a run."""
    H, W, C = img.shape
    x = jnp.concatenate([img, ref, img * img, ref * ref, img * ref], -1)  # [H, W, 5C]
    x = window_sum(x, _gaussian_window(win, sigma))
    mu_x, mu_y, exx, eyy, exy = (x[..., i * C:(i + 1) * C] for i in range(5))
    c1, c2 = 0.01**2, 0.03**2
    sxx, syy, sxy = exx - mu_x**2, eyy - mu_y**2, exy - mu_x * mu_y
    return ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))


def dssim(img: jnp.ndarray, ref: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    """``1 - SSIM`` (11x11 Gaussian window, sigma 1.5) averaged over window centres in ``valid``:
    the structural term of the 3DGS loss, which rewards sharp edges that L1 alone blurs."""
    s = ssim_map(img, ref)  # [H - 10, W - 10, 3]
    v = valid[5:-5, 5:-5]
    return 1.0 - _masked_mean(s.mean(-1), v)


def mapping_loss(out, rgb, depth, depth_valid, rgb_valid, exposure, lam: float, alpha_depth: float = 0.0,
                 coverage: float = 0.0, ssim_weight: float = 0.0, kernel: str = "l1", kernel_scale: float = 0.05):
    """Eq. 10 for mapping: colour L1 on valid pixels (mixed with D-SSIM by ``ssim_weight``,
    as 3DGS), the robust cost (:func:`geo_cost`; L1 by default) of ``D_hat - alpha D`` on
    valid depth, threshold ``kernel_scale * alpha * D``: where the prior is grossly wrong
    in one keyframe, the other views' colour and depth decide the surface."""
    img = apply_exposure(out.color, exposure)
    e_pho = _masked_mean(jnp.abs(img - rgb).sum(-1), rgb_valid) / 3.0
    if ssim_weight > 0:
        e_pho = (1.0 - ssim_weight) * e_pho + ssim_weight * dssim(img, rgb, rgb_valid)
    dmask = depth_valid
    if alpha_depth > 0:
        dmask = dmask & (out.alpha > alpha_depth)
    r_geo, d_scale = geo_residual(out.depth, out.alpha, depth, "mapping")
    e_geo = _masked_mean(geo_cost(r_geo, kernel_scale * d_scale, kernel), dmask)
    if coverage > 0:  # valid depth = an opaque surface: pull alpha toward 1 there
        e_geo = e_geo + coverage * _masked_mean(1.0 - out.alpha, depth_valid)
    return lam * e_pho + (1.0 - lam) * e_geo


def isotropy_loss(log_scales: jnp.ndarray, active: jnp.ndarray) -> jnp.ndarray:
    """``mean |s - mean(s)|`` over the active Gaussians (MonoGS's isotropy regulariser)."""
    s = jnp.exp(log_scales)
    dev = jnp.abs(s - s.mean(-1, keepdims=True)).sum(-1)
    return _masked_mean(dev, active)
