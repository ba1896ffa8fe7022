"""Multi-view depth for a keyframe: a depth sweep around the prior, scored by ZNCC.

A monocular network errs in *shape*, not only in scale: FastDepth puts the bear of
fr3_teddy and the wall 2-3 m behind it at nearly the same depth
(experiments/results/prior_study.md), and no per-frame alignment or confidence weight can
take that out of a keyframe's depth target. The tracked poses can: where the keyframe's
image is textured, its true depth is the one at which the other keyframes' images agree
with it.

For each reference pixel the hypotheses are the prior's depth times ``K`` factors
``s_k`` spaced evenly in log between ``1 / s_max`` and ``s_max`` (a sweep that follows
the prior's local shape, so that a window on a slanted surface stays on it). Each
hypothesis is projected into every source view and the warped source is scored against
the reference by zero-mean normalised cross-correlation (ZNCC) over a
``(2r + 1) x (2r + 1)`` window, with the samples that fall outside a source masked out.
The cost ``1 - ZNCC`` is averaged over the best ``n_best`` sources (robust to a source in
which the pixel is occluded), the minimum over ``k`` is refined by a parabola, and the
pixel is kept (``confident``) only where all of these hold:

- the reference window is textured (grey standard deviation ``>= min_std``),
- the best cost is ``<= max_cost``,
- the minimum is unique: every hypothesis more than ``exclusion`` steps from it costs at
  least ``min_margin`` more,
- it is not at either end of the sweep (the true depth may lie beyond),
- the sweep moves the pixel by at least ``min_parallax`` pixels in its best source
  (too short a baseline cannot tell the hypotheses apart),
- and at least ``min_agree`` sources have their own best hypothesis within ``exclusion``
  steps of the aggregate's (one source alone is fooled by repeated texture and occlusion).

The thresholds were chosen on fr3_teddy frames with ground-truth poses (a 7x7 window and
a loose cost test let a third of the "confident" pixels be off by more than 10 %). With
them, and a prior with a known shape error, 97-99 % of the confident pixels are within 10 %
of the sensor, on 11-24 % of the pixels; FastDepth's prior is corrected from AbsRel
0.50-1.26 to 0.38-0.51 (``python -m experiments.multiview_check``,
experiments/results/multiview.md).

Everything is static-shaped and jitted once per image size and number of sources;
hypotheses run one after another (``lax.map``) so that memory stays at a few images per
source. :func:`sweep_depth_reference` is the same estimate computed the slow and obvious
way (explicit window loops in numpy, float64), which the tests compare against.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax.geometry import Camera
from udgs_jax.slam.blur import window_sum
from udgs_jax.splatting import components


#: A grey-level variance floor (std 0.01) in ZNCC's denominator, so that a nearly flat window
#: scores near 0 rather than correlating its noise (measured on fr3_teddy with ground-truth
#: poses: with std 0.005 and less, a third of the confident pixels were off by > 10 %).
VAR_FLOOR = 0.01 ** 2


class SweepResult(NamedTuple):
    """depth: float32 [H, W] the sweep's depth (the prior where not confident); confident:
    bool [H, W]; cost: float32 [H, W] the best aggregated ``1 - ZNCC``; factor: float32
    [H, W] the chosen depth over the prior."""

    depth: jnp.ndarray
    confident: jnp.ndarray
    cost: jnp.ndarray
    factor: jnp.ndarray


def grey(rgb: jnp.ndarray) -> jnp.ndarray:
    """[..., H, W, 3] in [0, 1] -> [..., H, W] luma (Rec. 601)."""
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def box_sum(x: jnp.ndarray, r: int) -> jnp.ndarray:
    """Sum over the ``(2r+1) x (2r+1)`` window around each pixel of ``x [..., H, W]``, the
    window clipped at the borders (zero padding)."""
    return box_sum_channels(x[..., None], r)[..., 0]


def box_sum_channels(x: jnp.ndarray, r: int) -> jnp.ndarray:
    """:func:`box_sum` of each channel of ``x [..., H, W, C]``: the zero-padded image's valid
    window sums (:func:`udgs_jax.slam.blur.window_sum`, a kernel on the CPU). 320x240, 3
    sources x 6 maps: 4.6 ms against 14.1 for ``lax.reduce_window``, the same sums."""
    pad = [(0, 0)] * (x.ndim - 3) + [(r, r), (r, r), (0, 0)]
    return window_sum(jnp.pad(x, pad), np.ones(2 * r + 1))


def bilinear(img: jnp.ndarray, u: jnp.ndarray, v: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Sample ``img [H, W]`` at pixel points ``(u, v)`` (column, row; pixel ``i`` at point
    ``i``). Returns ``(values, inside)``; outside the image the value is 0."""
    H, W = img.shape
    inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    u = jnp.clip(u, 0, W - 1)
    v = jnp.clip(v, 0, H - 1)
    u0 = jnp.clip(jnp.floor(u), 0, W - 2).astype(jnp.int32)
    v0 = jnp.clip(jnp.floor(v), 0, H - 2).astype(jnp.int32)
    a, b = u - u0, v - v0
    f = img.reshape(-1)
    i = v0 * W + u0
    val = ((1 - a) * (1 - b) * f[i] + a * (1 - b) * f[i + 1] + (1 - a) * b * f[i + W] + a * b * f[i + W + 1])
    return jnp.where(inside, val, 0.0), inside


def sweep_factors(n_hyp: int, s_max: float) -> np.ndarray:
    """The ``n_hyp`` depth factors, evenly spaced in log over ``[1 / s_max, s_max]``."""
    return np.exp(np.linspace(-np.log(s_max), np.log(s_max), n_hyp))


def _zncc_cost(ref_stats, warped, inside, r: int, eps: float):
    """``1 - ZNCC`` per pixel of each source's warped image against the reference, over the
    window's samples that fall inside the source. ``ref_stats``: (R, R^2) for masking."""
    R, R2 = ref_stats
    m = inside.astype(warped.dtype)
    # warped is 0 outside: its sums need no mask. The six maps are stacked by
    # components.stack, a custom call on the CPU: with jnp.stack, XLA fused the warp (the
    # bilinear gathers) into the window sums, evaluated once per window tap, and one
    # hypothesis cost 8.7 ms instead of 5.5 (320x240, 3 sources).
    maps = box_sum_channels(components.stack([m, m * R, m * R2, warped, warped * warped, warped * R]), r)
    n, sr, srr, ss, sss, srs = (maps[..., c] for c in range(6))
    nn = jnp.maximum(n, 1.0)
    cov = srs - sr * ss / nn
    vr = srr - sr * sr / nn
    vs = sss - ss * ss / nn
    zncc = cov / jnp.sqrt(jnp.maximum(vr, 0.0) * jnp.maximum(vs, 0.0) + eps)
    return 1.0 - zncc, n


def _best_mean(costs: jnp.ndarray, nb: int) -> jnp.ndarray:
    """``costs [N, ...]`` -> the mean of the ``nb`` smallest finite values per element
    (+inf where none is finite). N is a few sources: a sorting network of elementwise
    minima and maxima, which XLA vectorises (an ``argmin`` over the source axis is a
    variadic reduction that it does not); the sums run from the smallest value up."""
    v = [costs[i] for i in range(costs.shape[0])]
    for i in range(nb):  # bubble passes: v[i] becomes the i-th smallest, the first nb suffice
        for j in range(len(v) - 1, i, -1):
            v[j - 1], v[j] = jnp.minimum(v[j - 1], v[j]), jnp.maximum(v[j - 1], v[j])
    total = jnp.zeros_like(v[0])
    count = jnp.zeros_like(v[0])
    for x in v[:nb]:
        fin = jnp.isfinite(x)
        total, count = total + jnp.where(fin, x, 0.0), count + fin
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.inf)


def _volume(ref_rgb, src_rgb, T_src_ref, prior, valid, cam: Camera, n_hyp, s_max, radius, n_best, src_ok, min_window):
    """The sweep's cost volume, one hypothesis after another: ``agg [K, H, W]`` (the mean
    over the best ``n_best`` sources; inf where none is usable), its minimum and first
    minimiser ``(cbest, kbest)`` ([H, W] each), each source's own best
    hypothesis ``k_src [N, H, W]`` and whether it has a finite cost, the factors, their log
    range, the projection into the sources, the grey reference and the prior (1 where
    invalid). The per-source costs ``[K, N, H, W]`` are reduced as the hypotheses go and
    never stored: at 320x240 with 3 sources and 48 hypotheses they were 44 MB, and the
    passes over them (per-source argmin, the best-two selection) took a third of the sweep."""
    H, W = cam.height, cam.width
    N = src_rgb.shape[0]
    log_s = jnp.log(jnp.asarray(s_max, jnp.float32))
    factors = jnp.exp(jnp.linspace(-log_s, log_s, n_hyp))
    R = grey(ref_rgb)
    S = grey(src_rgb)
    eps = ((2 * radius + 1) ** 2 * VAR_FLOOR) ** 2
    v, u = jnp.meshgrid(jnp.arange(H, dtype=jnp.float32), jnp.arange(W, dtype=jnp.float32), indexing="ij")
    rays = jnp.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, jnp.ones((H, W))], -1)  # [H, W, 3]
    d0 = jnp.where(valid, prior, 1.0)
    Rt, t = T_src_ref[:, :3, :3], T_src_ref[:, :3, 3]
    base = jnp.einsum("nij,hwj->nhwi", Rt, rays)  # [N, H, W, 3]: R ray

    def project(d):  # d [H, W] -> source pixel points [N, H, W] x2 and in-front mask
        X = base * d[None, :, :, None] + t[:, None, None, :]
        z = X[..., 2]
        front = z > 1e-3
        zs = jnp.where(front, z, 1.0)
        return cam.fx * X[..., 0] / zs + cam.cx, cam.fy * X[..., 1] / zs + cam.cy, front

    def cost_at(s):
        us, vs, front = project(d0 * s)
        warped, inside = jax.vmap(bilinear)(S, us, vs)
        inside = inside & front
        warped = jnp.where(inside, warped, 0.0)
        c, n = _zncc_cost((R, R * R), warped, inside, radius, eps)
        ok = (n >= min_window * (2 * radius + 1) ** 2) & src_ok[:, None, None]
        return jnp.where(ok, c, jnp.inf)  # [N, H, W]

    def running_min(best, k_best, c, k):  # strict: the first minimum, as argmin keeps it
        better = c < best
        return jnp.where(better, c, best), jnp.where(better, k, k_best)

    def one(carry, ks):
        best_src, k_src, cbest, kbest = carry
        k, s = ks
        c = cost_at(s)
        a = _best_mean(c, min(n_best, N))
        return running_min(best_src, k_src, c, k) + running_min(cbest, kbest, a, k), a

    init = (jnp.full((N, H, W), jnp.inf, jnp.float32), jnp.zeros((N, H, W), jnp.int32),
            jnp.full((H, W), jnp.inf, jnp.float32), jnp.zeros((H, W), jnp.int32))
    (best_src, k_src, cbest, kbest), agg = jax.lax.scan(one, init, (jnp.arange(n_hyp, dtype=jnp.int32), factors))
    return agg, (cbest, kbest), k_src, jnp.isfinite(best_src), factors, log_s, project, R, d0


@functools.partial(jax.jit, static_argnames=("cam", "n_hyp", "radius", "n_best"))
def cost_volume(ref_rgb, src_rgb, T_src_ref, prior, valid, cam: Camera, n_hyp: int = 48, s_max: float = 3.0,
                radius: int = 5, n_best: int = 2, min_window: float = 0.6) -> jnp.ndarray:
    """float32 [K, H, W]: :func:`sweep_depth`'s aggregated ``1 - ZNCC`` per hypothesis (all
    sources taking part; for tests and for looking at the sweep)."""
    ok = jnp.ones((src_rgb.shape[0],), bool)
    return _volume(ref_rgb, src_rgb, T_src_ref, prior, valid, cam, n_hyp, s_max, radius, n_best, ok, min_window)[0]


@functools.partial(jax.jit, static_argnames=("cam", "n_hyp", "radius", "n_best", "min_agree"))
def sweep_depth(ref_rgb: jnp.ndarray, src_rgb: jnp.ndarray, T_src_ref: jnp.ndarray, prior: jnp.ndarray,
                valid: jnp.ndarray, cam: Camera, n_hyp: int = 48, s_max: float = 3.0, radius: int = 5,
                n_best: int = 2, src_ok: jnp.ndarray | None = None, max_cost: float = 0.3,
                min_margin: float = 0.15, exclusion: int = 2, min_std: float = 0.02,
                min_parallax: float = 4.0, min_window: float = 0.6,
                min_agree: int = 2) -> SweepResult:
    """Multi-view depth of a reference view around its prior (module docstring).

    Args:
        ref_rgb: float32 [H, W, 3] in [0, 1], the reference (keyframe) image.
        src_rgb: float32 [N, H, W, 3] the source images.
        T_src_ref: float32 [N, 4, 4] reference-camera to source-camera transforms
            (``T_cw_src @ inv(T_cw_ref)``).
        prior: float32 [H, W] the prior's depth (in the poses' units); valid: bool [H, W].
        src_ok: bool [N] which sources take part (None: all); with fewer than ``n_best``
            taking part the average is over those.
    Returns:
        :class:`SweepResult`; ``depth`` is the prior where the pixel is not confident.
    """
    H, W = cam.height, cam.width
    N = src_rgb.shape[0]
    if src_ok is None:
        src_ok = jnp.ones((N,), bool)
    agg, (cbest, kbest), k_src, src_fin, factors, log_s, project, R, d0 = _volume(
        ref_rgb, src_rgb, T_src_ref, prior, valid, cam, n_hyp, s_max, radius, n_best, src_ok, min_window)

    n_agree = jnp.sum((jnp.abs(k_src - kbest[None]) <= exclusion) & src_fin, 0)
    ks = jnp.arange(n_hyp)[:, None, None]
    far = jnp.abs(ks - kbest[None]) > exclusion
    second = jnp.min(jnp.where(far, agg, jnp.inf), 0)
    # sub-step refinement: the parabola through the minimum and its neighbours
    km, kp = jnp.clip(kbest - 1, 0, n_hyp - 1), jnp.clip(kbest + 1, 0, n_hyp - 1)
    take = lambda k: jnp.take_along_axis(agg, k[None], 0)[0]
    cm, cp = take(km), take(kp)
    den = cm - 2 * cbest + cp
    off = jnp.where(jnp.isfinite(den) & (den > 1e-9), 0.5 * (cm - cp) / jnp.where(den > 1e-9, den, 1.0), 0.0)
    off = jnp.clip(off, -0.5, 0.5)
    step = 2 * log_s / max(n_hyp - 1, 1)
    logf = -log_s + (kbest + off) * step
    factor = jnp.exp(logf)
    # parallax: how far the whole sweep moves the pixel in its best usable source
    ua, va, _ = project(d0 * factors[0])
    ub, vb, _ = project(d0 * factors[-1])
    par = jnp.where(src_ok[:, None, None], jnp.hypot(ua - ub, va - vb), 0.0)
    parallax = jnp.max(par, 0)

    # window sizes at the borders, a host constant (XLA would constant-fold the box sum of ones slowly)
    cnt = lambda n: np.minimum(np.arange(n) + radius, n - 1) - np.maximum(np.arange(n) - radius, 0) + 1
    nw = jnp.asarray(np.outer(cnt(H), cnt(W)), jnp.float32)
    mean = box_sum(R, radius) / nw
    std = jnp.sqrt(jnp.maximum(box_sum(R * R, radius) / nw - mean * mean, 0.0))
    confident = (valid & (std >= min_std) & (cbest <= max_cost) & (second - cbest >= min_margin)
                 & (kbest > 0) & (kbest < n_hyp - 1) & (parallax >= min_parallax) & jnp.isfinite(cbest)
                 & (n_agree >= min(min_agree, N)))
    depth = jnp.where(confident, d0 * factor, prior)
    return SweepResult(depth.astype(jnp.float32), confident, cbest.astype(jnp.float32), factor.astype(jnp.float32))


def sweep_depth_reduced(ref_rgb: jnp.ndarray, src_rgb: jnp.ndarray, T_src_ref: jnp.ndarray, prior: jnp.ndarray,
                        valid: jnp.ndarray, cam: Camera, f: int, **kw) -> SweepResult:
    """:func:`sweep_depth` on the images block-averaged by ``f`` (the prior over fully valid
    blocks), its result brought back to ``cam``'s resolution (each block's factor and
    confidence to its pixels, the depth as the full-resolution prior times the factor).
    About ``f^2`` times cheaper; the sweep's depth steps are in factors of the prior, so the
    lower resolution costs parallax, not depth resolution."""
    if f == 1:
        return sweep_depth(ref_rgb, src_rgb, T_src_ref, prior, valid, cam, **kw)
    H, W = cam.height // f * f, cam.width // f * f
    if (H, W) != (cam.height, cam.width):
        raise ValueError(f"image {cam.width}x{cam.height} not divisible by the sweep's reduction {f}")

    def blocks(x, nl: int):  # [*lead (nl dims), H, W, *rest] -> block means
        y = x.reshape(*x.shape[:nl], H // f, f, W // f, f, *x.shape[nl + 2:])
        return y.mean(axis=(nl + 1, nl + 3))

    v = blocks(valid.astype(jnp.float32), 0) > 0.999
    d = blocks(jnp.where(valid, prior, 0.0), 0)
    small = cam.resized(W // f, H // f)
    r = sweep_depth(blocks(ref_rgb, 0), blocks(src_rgb, 1), T_src_ref, d, v, small, **kw)
    up = lambda x: jnp.repeat(jnp.repeat(x, f, 0), f, 1)  # noqa: E731
    conf = up(r.confident) & valid
    factor = up(r.factor)
    return SweepResult(jnp.where(conf, prior * factor, prior), conf, up(r.cost), factor)


def sweep_depth_reference(ref_rgb, src_rgb, T_src_ref, prior, valid, cam: Camera, n_hyp: int = 32,
                          s_max: float = 3.0, radius: int = 5, n_best: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The aggregated cost volume [K, H, W] and the chosen factor before refinement
    [H, W] computed pixel by pixel in float64 (window loops, explicit bilinear sampling):
    what :func:`sweep_depth`'s windowed sums and vectorised warps must reproduce."""
    ref = np.asarray(grey(np.asarray(ref_rgb, np.float64)))
    src = np.asarray(grey(np.asarray(src_rgb, np.float64)))
    T = np.asarray(T_src_ref, np.float64)
    prior = np.where(np.asarray(valid), np.asarray(prior, np.float64), 1.0)
    H, W = ref.shape
    N = src.shape[0]
    fac = sweep_factors(n_hyp, s_max)
    eps = ((2 * radius + 1) ** 2 * VAR_FLOOR) ** 2
    costs = np.full((n_hyp, N, H, W), np.inf)
    for k, s in enumerate(fac):
        for n in range(N):
            us = np.zeros((H, W)); vs = np.zeros((H, W)); ins = np.zeros((H, W), bool)
            for y in range(H):
                for x in range(W):
                    ray = np.array([(x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0])
                    X = T[n, :3, :3] @ (ray * prior[y, x] * s) + T[n, :3, 3]
                    if X[2] <= 1e-3:
                        continue
                    us[y, x] = cam.fx * X[0] / X[2] + cam.cx
                    vs[y, x] = cam.fy * X[1] / X[2] + cam.cy
                    ins[y, x] = 0 <= us[y, x] <= W - 1 and 0 <= vs[y, x] <= H - 1
            wv = np.zeros((H, W))
            for y in range(H):
                for x in range(W):
                    if ins[y, x]:
                        u0 = min(int(np.floor(us[y, x])), W - 2); v0 = min(int(np.floor(vs[y, x])), H - 2)
                        a, b = us[y, x] - u0, vs[y, x] - v0
                        wv[y, x] = ((1 - a) * (1 - b) * src[n, v0, u0] + a * (1 - b) * src[n, v0, u0 + 1]
                                    + (1 - a) * b * src[n, v0 + 1, u0] + a * b * src[n, v0 + 1, u0 + 1])
            for y in range(H):
                for x in range(W):
                    ys, xs = slice(max(y - radius, 0), y + radius + 1), slice(max(x - radius, 0), x + radius + 1)
                    m = ins[ys, xs]
                    if m.sum() < 0.6 * (2 * radius + 1) ** 2:
                        continue
                    a, b = ref[ys, xs][m], wv[ys, xs][m]
                    cov = np.sum((a - a.mean()) * (b - b.mean()))
                    va, vb = np.sum((a - a.mean()) ** 2), np.sum((b - b.mean()) ** 2)
                    costs[k, n, y, x] = 1.0 - cov / np.sqrt(va * vb + eps)
    best = np.sort(costs, axis=1)[:, : min(n_best, N)]
    fin = np.isfinite(best)
    agg = np.where(fin.any(1), np.where(fin, best, 0).sum(1) / np.maximum(fin.sum(1), 1), np.inf)
    return agg, fac[np.argmin(agg, 0)]


def gaussian_blur(x: jnp.ndarray, sigma: float) -> jnp.ndarray:
    """``x [H, W]`` blurred by a separable Gaussian of ``sigma`` pixels, truncated at 3
    sigma (zero padding: use it for normalised convolution, where the same blur of the
    weights divides it out). The window sums of :func:`udgs_jax.slam.blur.window_sum`: at
    320x240 and sigma 19 px, 2.9 ms against 225 for ``lax.conv_general_dilated``."""
    r = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return window_sum(jnp.pad(x, r)[..., None], k / k.sum())[..., 0]


@functools.partial(jax.jit, static_argnames=("sigma", "keep_scale"))
def corrected_prior(prior: jnp.ndarray, valid: jnp.ndarray, sweep: SweepResult, sigma: float,
                    full_density: float = 0.02, keep_scale: bool = False) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The prior with its shape corrected by the sweep's confident pixels.

    The sweep is sparse (5-15 % of a TUM keyframe: textured, unoccluded, unambiguous), but
    a network's error is mostly of low frequency (a region's depth off by one factor), so
    the confident log-factors ``log(D_sweep / D_prior)`` are spread by normalised
    convolution with a Gaussian of ``sigma`` pixels, and applied in proportion to the local
    density of samples: a pixel with ``full_density`` or more of its neighbourhood
    confident takes the whole interpolated correction, one far from any sample keeps its
    prior. Confident pixels keep the sweep's own depth (with ``keep_scale``, divided by the
    median factor).

    With ``keep_scale`` the median of the confident log-factors is taken out first, so that
    the correction changes the prior's shape and not its overall scale. The sweep's depths
    have the scale of the poses it triangulates with: tracked poses whose translation runs
    a few percent short (the tracker's lag on fr3_teddy) would hand their scale to the
    keyframe, its Gaussians, the next alignment and the next tracked baseline, a loop that
    shrank the monocular map by 12 % over fr3_teddy with an exact prior
    (experiments/results/prior_study.md). The prior's scale is the alignment's business.

    prior: float32 [H, W]; valid: bool [H, W]. Returns ``(depth [H, W], correction
    [H, W])``, the latter the applied log factor (0 where the prior stands).
    """
    conf = sweep.confident & valid
    c = conf.astype(prior.dtype)
    logf = jnp.where(sweep.confident, jnp.log(sweep.factor), 0.0)
    if keep_scale:
        med = jnp.nanmedian(jnp.where(conf, logf, jnp.nan))
        logf = jnp.where(sweep.confident, logf - jnp.where(jnp.isfinite(med), med, 0.0), 0.0)
    num = gaussian_blur(c * logf, sigma)
    den = gaussian_blur(c, sigma)
    interp = num / jnp.maximum(den, 1e-6)
    corr = interp * jnp.clip(den / full_density, 0.0, 1.0)
    corr = jnp.where(sweep.confident, logf, corr)
    corr = jnp.where(valid, corr, 0.0)
    return prior * jnp.exp(corr), corr
