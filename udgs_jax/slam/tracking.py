"""``track_step``: the whole per-frame pose optimisation in one compiled call.

Two optimisers of the pose (``T_cw = Exp(tau) T``, ``tau = [rho, theta]``) and the
per-frame affine exposure, each inside one ``lax.while_loop``, started from the
constant-velocity prediction (``track_method``):

* ``'gn'``: Levenberg-Marquardt on the per-pixel residuals of Eq. 10
  (:func:`~udgs_jax.slam.losses.tracking_residuals`) under a Huber cost whose L1 tail is
  the tracking loss itself (IRLS weights, a scale-adaptive threshold; with
  ``geo_kernel='cauchy'`` the depth channel's is Cauchy, whose pull falls off beyond the
  threshold, as in the monocular overlay's Adam loss). Each iteration is
  one linearisation: forward mode through ``render`` gives the six pose-tangent images in
  one kernel pass (the projection's tangents written out, ``project_pose_tangents``), the
  exposure derivatives are analytic (autodiff of the cheap residual function), and the
  8x8 normal equations ``J^T W J``, ``J^T W r`` are summed over the pixels. A step is
  tried by linearising at the candidate, whose primal gives the robust cost for the
  accept test; the damping follows Nielsen's rule, the step length a parabola fit (see
  :func:`track_gn`); stops when the pose step or the relative cost decrease is small.
  Optionally the last linearisations are made at full resolution (``track_gn_fine_iters``).
* ``'adam'``: Adam on ``tau`` and the exposure with per-group learning rates, stopping
  when the tangent update is small.

Optionally (``track_scale`` < 1) the renders of the loop are made at a reduced resolution
(block-averaged targets, a matching camera); the final render that decides visibility is
always at full resolution.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from udgs_jax.compile_options import jit
from udgs_jax.gaussians import activate
from udgs_jax.geometry import Camera, make_pose, pose_inverse, quat_to_rotmat, retract, rotmat_to_quat, se3_exp, se3_log
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.losses import rgb_gradient_mask, robust_cost, robust_weights, tracking_loss, tracking_residuals
from udgs_jax.slam.state import FrameData, SlamState
from udgs_jax.splatting import rasterize, render
from udgs_jax.splatting.projection import LOW_PASS, block_low_pass, project_pose_tangents


class TrackInfo(NamedTuple):
    """What ``track_step`` reports (device arrays).

    pose: [4, 4] tracked T_cw; loss: final tracking loss; iters: iterations run;
    ok: pose and loss finite and loss below ``max_track_loss``; visible: [C] bool
    Gaussians blended into the frame at the tracked pose; alpha, depth_render: [H, W]
    full-resolution render at the tracked pose; depth: [H, W] the depth used (after the
    optional alignment); depth_scale, depth_shift: the alignment applied (1, 0 if none);
    renders: renders made by the optimiser ('gn': linearisations, i.e. ``iters``, each a
    render with six tangents; 'adam': ``iters`` forward+backward passes).
    """

    pose: jnp.ndarray
    loss: jnp.ndarray
    iters: jnp.ndarray
    ok: jnp.ndarray
    visible: jnp.ndarray
    alpha: jnp.ndarray
    depth_render: jnp.ndarray
    color_render: jnp.ndarray
    depth: jnp.ndarray
    depth_scale: jnp.ndarray
    depth_shift: jnp.ndarray
    renders: jnp.ndarray = 0
    reliability: jnp.ndarray = 1.0


def block_camera(cam: Camera, f: int) -> Camera:
    """Intrinsics of the image block-averaged by an integer factor ``f`` (pixel centres)."""
    if f == 1:
        return cam
    return cam.resized(cam.width // f, cam.height // f)


def _blocks(x: jnp.ndarray, f: int) -> jnp.ndarray:
    H, W = x.shape[0] // f * f, x.shape[1] // f * f
    x = x[:H, :W]
    return x.reshape(H // f, f, W // f, f, *x.shape[2:]).mean(axis=(1, 3))


def downsample(frame: FrameData, f: int) -> FrameData:
    """Block-average by ``f``: colour averaged, depth averaged over fully valid blocks."""
    if f == 1:
        return frame
    rv = _blocks(frame.rgb_valid.astype(jnp.float32), f) > 0.999
    dv = _blocks(frame.depth_valid.astype(jnp.float32), f) > 0.999
    d = _blocks(jnp.where(frame.depth_valid, frame.depth, 0.0), f)
    w = None if frame.depth_weight is None else _blocks(frame.depth_weight, f)
    return FrameData(rgb=_blocks(frame.rgb, f), depth=d, depth_valid=dv, rgb_valid=rv, depth_weight=w)


ANCHOR_MIN_PX = 500  # opaque anchor-map pixels needed to measure the scale against the anchor alone
ANCHOR_FRONT_TOL = 0.05  # an anchor pixel is the visible surface where its depth is within this of the full map's


def measure_log_scale(out, depth, valid, alpha_min: float = 0.95, mask=None):
    """``(log median(D_map / D), n)`` over the ``n`` pixels with valid depth where the render
    ``out`` is opaque (> ``alpha_min``) and ``mask`` (bool [H, W], optional) holds: the
    scale mapping the prediction onto the map."""
    d_map = out.depth / jnp.maximum(out.alpha, 1e-6)
    m = valid & (out.alpha > alpha_min) & (depth > 0)
    if mask is not None:
        m = m & mask
    ratio = jnp.where(m, d_map / jnp.maximum(depth, 1e-6), jnp.nan)
    return jnp.log(jnp.nanmedian(ratio)), m.sum()


def smooth_log_scale(prev, meas, ok, gain: float, max_step: float, leak: float = 0.0):
    """The running log scale after one measurement: ``prev + gain (meas - prev)``, the step
    clipped to ``max_step`` (when > 0); ``prev`` where the measurement is not ``ok``; then,
    with ``leak`` > 0, that times ``1 - leak``.

    A per-frame scale fitted to the map and then fused into it is a random walk (each
    keyframe's Gaussians carry the last estimate's error into the next one's reference):
    damping and bounding the step makes the frame-to-frame scale a slowly varying
    quantity, which a network's scale error over a sequence mostly is."""
    step = gain * (meas - prev)
    if max_step > 0:
        step = jnp.clip(step, -max_step, max_step)
    new = jnp.where(ok, prev + step, prev)
    if leak > 0:
        # the network's own scale (log 0) is the one reference that does not drift: the map's
        # is a random walk of the measurements, so the running scale decays back towards it
        # with a time constant of 1 / leak frames
        new = (1.0 - leak) * new
    return new


def shape_basis(height: int, width: int, order: int) -> jnp.ndarray:
    """float32 [P, H, W]: the monomials ``u^i v^j``, ``1 <= i + j <= order``, of the pixel
    centres' normalised coordinates (``u, v`` in [-1/2, 1/2]), each with its mean over the
    image taken out, so that a field built from them leaves the image's mean log depth (the
    scale's business) alone. The same field at every resolution."""
    u = (jnp.arange(width, dtype=jnp.float32) + 0.5) / width - 0.5
    v = (jnp.arange(height, dtype=jnp.float32) + 0.5) / height - 0.5
    uu, vv = jnp.meshgrid(u, v)
    b = jnp.stack([uu ** i * vv ** (d - i) for d in range(1, order + 1) for i in range(d + 1)])
    return b - b.mean(axis=(1, 2), keepdims=True)


def measure_log_shape(out, depth, valid, order: int, alpha_min: float = 0.95, iters: int = 3):
    """The prediction's low-order shape error against the map: ``(c [P], field [H, W], n)``.

    Fits ``log(D_map / D) ~ c0 + c . B`` (``B = shape_basis``) over the ``n`` pixels with
    valid depth where the render ``out`` is opaque, by ``iters`` reweighted least squares
    with Cauchy weights (scale 2.385 x 1.4826 x the median absolute residual): occlusion
    edges, the map's holes and the prior's gross outliers barely weigh. ``field = c . B``
    (zero mean over the image; the offset ``c0`` is left to the scale alignment). Zeros
    with fewer than 1000 usable pixels or a non-finite fit.

    Why: a network's depth is wrong in shape as well as in scale (a tilted floor, a bent
    wall; experiments/results/prior_study.md: the simulated prior's smooth warp makes the
    trajectory's local scale wander by 5-6 % on fr3_teddy). A keyframe that seeds and fits
    its part of the map with its own bend disagrees with its neighbours' and the tracker
    follows whichever it sees; fitted to the map first, the keyframes agree. Measured worse
    there (1.39 -> 1.47-1.85 cm, prior_study.md, 2026-12-24 seventh): they then agree with
    the first keyframes' bend, which the map hands on; ``map_depth_fuse``, which averages
    the keyframes instead, took it to 1.05 cm.
    """
    h, w = depth.shape
    B = shape_basis(h, w, order)
    A = jnp.concatenate([jnp.ones((1, h, w), jnp.float32), B])  # [P + 1, H, W]
    d_map = out.depth / jnp.maximum(out.alpha, 1e-6)
    m = valid & (out.alpha > alpha_min) & (depth > 0) & (d_map > 0)
    r = jnp.where(m, jnp.log(jnp.maximum(d_map, 1e-6) / jnp.maximum(depth, 1e-6)), 0.0)
    Af = A.reshape(A.shape[0], -1)
    rf, mf = r.reshape(-1), m.reshape(-1).astype(jnp.float32)
    c = jnp.zeros((A.shape[0],), jnp.float32)
    for _ in range(iters):
        res = rf - c @ Af
        sig = 1.4826 * jnp.nanmedian(jnp.where(mf > 0, jnp.abs(res), jnp.nan))
        sig = jnp.maximum(jnp.where(jnp.isfinite(sig), sig, 1.0), 1e-4)
        wt = mf / (1.0 + (res / (2.385 * sig)) ** 2)
        N = (Af * wt) @ Af.T
        c = jnp.linalg.solve(N + 1e-6 * jnp.eye(N.shape[0]) * jnp.trace(N) / N.shape[0], (Af * wt) @ rf)
    n = m.sum()
    good = (n >= 1000) & jnp.all(jnp.isfinite(c))
    c = jnp.where(good, c[1:], 0.0)
    return c, jnp.tensordot(c, B, axes=1), n


def without_shape_error(out, depth, valid, cfg):
    """``depth`` [H, W] times ``exp(field)`` of :func:`measure_log_shape` against the render
    ``out`` (``align_shape_order``; the field clipped to ``+-align_shape_max``), 0 where invalid."""
    _, field, _ = measure_log_shape(out, depth, valid, cfg.align_shape_order)
    field = jnp.clip(field, -cfg.align_shape_max, cfg.align_shape_max)
    return jnp.where(valid, depth * jnp.exp(field), 0.0)


def shift_given_scale(out, depth, valid, s, alpha_min: float = 0.95):
    """Mean offset ``D_map - s D`` over the opaque pixels within 10 % of the scaled depth
    (0 with fewer than 100): the shift of ``scale_shift`` once the scale is fixed."""
    d_map = out.depth / jnp.maximum(out.alpha, 1e-6)
    m = valid & (out.alpha > alpha_min) & (depth > 0)
    inl = m & (jnp.abs(s * depth - d_map) < 0.1 * d_map)
    n = inl.sum()
    sh = jnp.sum(jnp.where(inl, d_map - s * depth, 0.0)) / jnp.maximum(n, 1)
    return jnp.where(n >= 100, sh, 0.0)


def prior_confidence(out, depth, valid, tau: float, alpha_min: float = 0.95):
    """Per-pixel confidence of the depth prior from its agreement with the map.

    Returns ``(w [H, W], q)``: where the render ``out`` is opaque (the map is confident),
    ``w = 1 / (1 + (e / tau)^2)`` with ``e = |D_map - D| / D_map`` (a Cauchy weight: 0.5 at a
    relative disagreement ``tau``); elsewhere 1 (no evidence against the prior; tracking
    uses the depth term only where the map is opaque anyway). ``q``: the mean of ``w`` over
    the opaque pixels (1 with fewer than 100), the prior's reliability in this frame.
    """
    d_map = out.depth / jnp.maximum(out.alpha, 1e-6)
    m = valid & (out.alpha > alpha_min) & (depth > 0)
    e = jnp.abs(d_map - depth) / jnp.maximum(d_map, 1e-6)
    w = jnp.where(m, 1.0 / (1.0 + (e / tau) ** 2), 1.0)
    n = m.sum()
    q = jnp.sum(jnp.where(m, w, 0.0)) / jnp.maximum(n, 1)
    return w.astype(depth.dtype), jnp.where(n >= 100, q, 1.0)


def align_depth(out, depth, valid, mode: str, alpha_min: float = 0.95):
    """Robust scale (and shift) mapping ``depth`` onto the map's expected depth.

    scale: median of ``D_map / D`` over pixels with opacity > ``alpha_min``; scale_shift:
    then a least-squares affine fit on the pixels within 10 % of the scaled depth. Falls
    back to (1, 0) with fewer than 100 usable pixels.
    """
    d_map = out.depth / jnp.maximum(out.alpha, 1e-6)
    m = valid & (out.alpha > alpha_min) & (depth > 0)
    n = m.sum()
    ratio = jnp.where(m, d_map / jnp.maximum(depth, 1e-6), jnp.nan)
    s = jnp.nanmedian(ratio)
    s = jnp.where((n >= 100) & jnp.isfinite(s), s, 1.0)
    sh = jnp.asarray(0.0, depth.dtype)
    if mode == "scale_shift":
        inl = m & (jnp.abs(s * depth - d_map) < 0.1 * d_map)
        w = inl.astype(depth.dtype)
        nw = jnp.maximum(w.sum(), 1.0)
        mx, my = (w * depth).sum() / nw, (w * d_map).sum() / nw
        cov = (w * (depth - mx) * (d_map - my)).sum()
        var = (w * (depth - mx) ** 2).sum()
        a = cov / jnp.maximum(var, 1e-12)
        good = (w.sum() >= 100) & (a > 0.5 * s) & (a < 2.0 * s)
        s2, sh2 = a, my - a * mx
        s, sh = jnp.where(good, s2, s), jnp.where(good, sh2, 0.0)
    return s, sh


def orthonormalize(T: jnp.ndarray) -> jnp.ndarray:
    """Project the rotation of ``T`` back onto SO(3) (float32 products drift off it)."""
    return make_pose(quat_to_rotmat(rotmat_to_quat(T[..., :3, :3])), T[..., :3, 3])


# ---------------------------------------------------------------------------------------
# Gauss-Newton / Levenberg-Marquardt

N_GN_PARAMS = 8  # pose tangent (6) + affine exposure (2)


def linearize_pose(gs, cam: Camera, T: jnp.ndarray, low_pass: float = LOW_PASS, rs_twist=None):
    """The render at ``T`` and its derivatives w.r.t. the left pose tangent at 0.

    ``gs``: ``(means, scales, quats, colors, opacities)`` as ``render`` takes them.
    Returns ``((color [H, W, 3], depth [H, W], alpha [H, W]), (d_color [6, H, W, 3],
    d_depth [6, H, W], d_alpha [6, H, W]))``: ``jax.jvp`` of ``render(*gs, cam, Exp(tau) T)``
    at ``tau = 0`` along the six unit tangents, composed here as ``render`` composes its two
    stages: the projection's tangents written out (``project_pose_tangents``, about 4x
    cheaper than autodiff through ``project`` on the CPU) and the tile stage's forward-mode
    kernel carrying all six in one pass (K = 6); the primal is computed once. ``rs_twist``:
    the render of a rolling-shutter frame (``render``'s), its tangents with the twist held.
    """
    means, scales, quats, colors, opacities = gs
    dt = jnp.result_type(means, scales, quats, colors, opacities, T)
    means, scales, quats, colors, opacities, T = (jnp.asarray(x, dt) for x in (means, scales, quats, colors, opacities, T))
    proj, (t_m2, t_con, t_z) = project_pose_tangents(means, scales, quats, opacities, cam, T, jnp.eye(6, dtype=dt),
                                                     low_pass, None if rs_twist is None else jnp.asarray(rs_twist, dt))
    features = jnp.concatenate([colors, proj.depths[:, None]], axis=-1)
    t_feat = jnp.concatenate([jnp.zeros((6, *colors.shape), dt), t_z[..., None]], axis=-1)
    depths, rects = jax.lax.stop_gradient(proj.depths), proj.rects

    def stage(m2, con, feat):
        ras = rasterize(m2, con, opacities, feat, depths, rects, cam.width, cam.height)
        return ras.features[..., :3], ras.features[..., 3], ras.alpha

    return jax.vmap(lambda a, b, c: jax.jvp(stage, (proj.means2d, proj.conics, features), (a, b, c)),
                    out_axes=(None, 0))(t_m2, t_con, t_feat)


MAD_TO_SIGMA = 1.4826  # sigma of a normal distribution = 1.4826 x its median absolute deviation


def masked_median(x: jnp.ndarray, m: jnp.ndarray, iters: int = 24) -> jnp.ndarray:
    """Median of the non-negative ``x`` over the mask ``m`` by bisection on the count
    (``iters`` masked reductions, to ``2^-iters`` of ``max x``): a sort of the ~80k
    residuals of each linearisation cost 10 ms on the CPU, this 1. NaN if ``m`` is empty."""
    n = jnp.sum(m)
    x = jnp.where(m, x, 0.0)

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        below = jnp.sum(m & (x <= mid)) * 2 >= n
        return jnp.where(below, lo, mid), jnp.where(below, mid, hi)

    lo, hi = jax.lax.fori_loop(0, iters, body, (jnp.zeros((), x.dtype), jnp.max(x)))
    return jnp.where(n > 0, hi, jnp.nan)


def huber_thresholds(r: jnp.ndarray, c: jnp.ndarray, cfg: SlamConfig, mult=None) -> jnp.ndarray:
    """``[4]`` Huber thresholds of the residual channels (colour x3, depth): ``mult``
    (default ``track_huber``) robust standard deviations (``1.4826 median |r|``) of each
    group on its mask.

    Scale-adaptive (as DVO's re-estimated weights): while the pose is off, residuals are
    large and the cost is close to least squares, whose basin is wide; near the optimum the
    threshold shrinks and outliers (occlusions, depth edges, specularities) get L1 weight.
    A fixed small threshold makes the cost L1 on misaligned texture, which is flat there.
    """
    a = jnp.abs(r)
    s_col = masked_median(a[..., :3], c[..., :3] > 0)
    s_dep = masked_median(a[..., 3], c[..., 3] > 0)
    mult = cfg.track_huber if mult is None else mult
    k = mult * MAD_TO_SIGMA * jnp.stack([s_col, s_col, s_col, s_dep])
    floor = jnp.array([1e-3] * 3 + [1e-4], r.dtype)  # 1/1000 of the colour range; 0.1 mm
    return jnp.maximum(jnp.where(jnp.isfinite(k), k, 0.0), floor).astype(r.dtype)


class GNSystem(NamedTuple):
    """Normal equations at one linearisation point.

    H: [8, 8] ``J^T W J``; g: [8] ``J^T W r`` (the gradient of ``cost``); k: [4] the Huber
    thresholds of this point (:func:`huber_thresholds`); cost: the Huber cost
    ``sum c h_k(r)`` (the GN objective); cost_ref: the same at the thresholds ``k_ref`` of
    the point this one is a candidate step from (the accept test compares one cost
    function); loss: ``sum c |r|`` (= ``tracking_loss``). Parameter order:
    ``[rho (3), theta (3), a, b]``.
    """

    H: jnp.ndarray
    g: jnp.ndarray
    k: jnp.ndarray
    cost: jnp.ndarray
    cost_ref: jnp.ndarray
    loss: jnp.ndarray


def rolling_shutter(images, d_images, xi: jnp.ndarray, readout: float):
    """The render of a rolling-shutter frame, to first order: row ``v`` (of ``H``) is seen at
    ``Exp(kappa(v) xi) T`` with ``kappa(v) = readout ((v + 1/2) / H - 1/2)``, where ``xi [6]``
    is the frame-to-frame motion (``T = Exp(xi) T_prev``) and ``T`` the middle row's pose.

    Args: ``images`` (color [H, W, 3], depth [H, W], alpha [H, W]) at ``T`` and their pose
    tangents ``d_images`` ([6, H, W, ...] each), as :func:`linearize_pose` returns them.
    Returns the same structure: ``images + kappa (xi . d_images)`` and, since ``xi`` moves
    with the pose, the tangents ``(1 + kappa) d_images``.
    """
    H = images[0].shape[0]
    kappa = row_kappa(H, readout, images[0].dtype)
    xi = xi.astype(images[0].dtype)
    shifted = tuple(im + kappa.reshape((H,) + (1,) * (im.ndim - 1)) * jnp.tensordot(xi, d, 1)
                    for im, d in zip(images, d_images))
    return shifted, shutter_tangents(d_images, readout)


def row_kappa(H: int, readout: float, dtype) -> jnp.ndarray:
    """``[H]`` ``kappa(v) = readout ((v + 1/2) / H - 1/2)``: row ``v``'s share of the motion."""
    return readout * ((jnp.arange(H, dtype=dtype) + 0.5) / H - 0.5)


def shutter_tangents(d_images, readout: float):
    """Pose tangents ``[6, H, ...]`` of a rolling-shutter render whose twist
    ``readout log(T T_prev^-1)`` moves with ``T``: row ``v`` by ``1 + kappa(v)``."""
    H = d_images[0].shape[1]
    kappa = row_kappa(H, readout, d_images[0].dtype)
    return tuple(d * (1.0 + kappa.reshape((1, H) + (1,) * (d.ndim - 2))) for d in d_images)


def residual_jacobian(images, d_images, exposure, fr: FrameData, rgb_mask, cfg: SlamConfig):
    """Residuals ``r``, weights ``c`` (``[H, W, 4]``) and ``J = dr / d[tau, a, b]`` ``[8, H, W, 4]``.

    The six pose columns push the render's tangent images through the residual function;
    the two exposure columns are that function's own derivative (the render does not
    depend on the exposure), so the expensive forward-mode pass carries six tangents, not 8.
    """
    color, depth, alpha = images
    dt = color.dtype

    def res(col, dep, al, ex):
        return tracking_residuals(col, dep, al, fr.rgb, fr.depth, fr.depth_valid, rgb_mask, ex,
                                  cfg.lambda_track, cfg.track_alpha_depth, fr.depth_weight, cfg.track_geo_form)

    z = lambda x: jnp.zeros((2, *x.shape), dt)  # noqa: E731
    t_img = [jnp.concatenate([d, z(p)], 0) for d, p in zip(d_images, images)]
    t_ex = jnp.concatenate([jnp.zeros((6, 2), dt), jnp.eye(2, dtype=dt)], 0)
    (r, c), (J, _) = jax.vmap(lambda a, b, d, e: jax.jvp(res, (color, depth, alpha, exposure), (a, b, d, e)),
                              out_axes=(None, 0))(*t_img, t_ex)
    # residuals off their masks are 0 with weight 0; keep non-finite values (a degenerate
    # Gaussian) out of the sums
    ok = jnp.isfinite(r) & jnp.all(jnp.isfinite(J), axis=0)
    c = jnp.where(ok, c, 0.0)
    return jnp.where(ok, r, 0.0), c, jnp.where(ok[None], J, 0.0)


def normal_equations(r, c, J, k, cauchy_depth: bool = False):
    """``(H [P, P], g [P])`` of the robust cost at thresholds ``k`` (IRLS): ``J^T W J`` and
    ``J^T W r`` with ``W = robust_weights`` (Huber; Cauchy on depth with ``cauchy_depth``);
    ``J [P, ...]`` stacks the residual derivatives."""
    w = robust_weights(r, c, k, cauchy_depth)
    Jf = J.reshape(J.shape[0], -1)
    return (Jf * w.reshape(-1)) @ Jf.T, Jf @ (w * r).reshape(-1)


HUBER_START = 4.0  # robust standard deviations of the first linearisation's Huber threshold


def huber_schedule(n_lin, cfg: SlamConfig):
    """Huber threshold (robust standard deviations) of linearisation ``n_lin`` (0-based):
    ``HUBER_START`` divided by 4 at each linearisation down to ``track_huber``.

    Continuation: IRLS with a small threshold weights the near-zero residuals by ``1 / k``,
    which overstates the curvature of the L1-like cost many times over (steps far too
    short while the pose is off); a threshold that starts at least-squares-like and shrinks
    converges in a few linearisations to the robust cost's minimum.
    """
    return jnp.maximum(cfg.track_huber, HUBER_START * 0.25 ** jnp.asarray(n_lin, jnp.float32))


def gn_system(gs, cam: Camera, T: jnp.ndarray, exposure: jnp.ndarray, fr: FrameData, rgb_mask,
              cfg: SlamConfig, huber_mult=None, k_ref=None, low_pass: float = LOW_PASS, T_prev=None) -> GNSystem:
    """Linearise the tracking problem at ``(T, exposure)``: one render with six pose tangents.
    ``huber_mult``: the Huber threshold in robust standard deviations (``track_huber``);
    ``k_ref``: thresholds for ``cost_ref`` (default: this point's own); ``low_pass``: the
    render's screen-space low-pass (pixels^2); ``T_prev``: the previous frame's pose, for
    the ``track_rolling_shutter`` model: with ``map_rolling_shutter`` the map's own (each
    Gaussian at its row's pose, :func:`linearize_pose` with ``rs_twist``), else the image's
    first-order one (:func:`rolling_shutter`)."""
    R = cfg.track_rolling_shutter
    if cfg.map_readout != 0 and T_prev is not None:
        # the map's own model (each splat at its row's pose), exact at any shift; the image
        # model's first-order Taylor step goes wrong at shifts of a few pixels
        images, d_images = linearize_pose(gs, cam, T, low_pass, R * se3_log(T @ pose_inverse(T_prev)))
        d_images = shutter_tangents(d_images, R)
    else:
        images, d_images = linearize_pose(gs, cam, T, low_pass)
        if R != 0 and T_prev is not None:
            images, d_images = rolling_shutter(images, d_images, se3_log(T @ pose_inverse(T_prev)), R)
    r, c, J = residual_jacobian(images, d_images, exposure, fr, rgb_mask, cfg)
    k = huber_thresholds(r, c, cfg, huber_mult)
    cauchy = cfg.geo_kernel == "cauchy"  # the geometric term's kernel, as in Adam's loss
    H, g = normal_equations(r, c, J, k, cauchy)
    cost = robust_cost(r, c, k, cauchy)
    cost_ref = cost if k_ref is None else robust_cost(r, c, k_ref, cauchy)
    return GNSystem(H, g, k, cost, cost_ref, jnp.sum(c * jnp.abs(r)))


def fix_exposure(sys: GNSystem) -> GNSystem:
    """The system with the exposure held: its rows and columns of ``H`` replaced by the
    identity and its gradient zeroed, so that the 8x8 solve is the 6x6 pose solve and
    returns a zero exposure step."""
    H = sys.H.at[6:, :].set(0.0).at[:, 6:].set(0.0).at[6:, 6:].set(jnp.eye(2, dtype=sys.H.dtype))
    return sys._replace(H=H, g=sys.g.at[6:].set(0.0))


def lm_step(H: jnp.ndarray, g: jnp.ndarray, mu) -> jnp.ndarray:
    """Solve ``(H + mu D) delta = -g`` with Marquardt's scaling ``D = diag(H)`` (floored, so
    that an unobserved parameter, e.g. the exposure with no colour pixels, gets no step)."""
    d = jnp.diag(H)
    d = jnp.maximum(d, 1e-6 * jnp.max(d)) + jnp.asarray(1e-30, H.dtype)
    return jnp.linalg.solve(H + mu * jnp.diag(d) + jnp.diag(1e-7 * d), -g)


T_MAX = 2.0  # longest trial step along the LM direction, in units of that step


def track_gn(gs, cam: Camera, T0: jnp.ndarray, exposure0: jnp.ndarray, fr: FrameData, rgb_mask,
             cfg: SlamConfig, max_lin: int | None = None, low_pass: float = LOW_PASS, T_prev=None):
    """Levenberg-Marquardt with step-length control from ``(T0, exposure0)``.

    Returns ``(T, exposure, loss, n_lin)``: the pose, exposure and tracking loss at the
    last accepted point and the linearisations made (at most ``max_lin``, default
    ``track_gn_iters``, the first at ``T0`` included); no other render is made.

    Each iteration solves the damped system of the current point for the step ``delta``
    and linearises at the candidate ``x + t delta``. The candidate's primal gives its Huber
    cost at the current point's thresholds; it is accepted if that is lower (and its normal
    equations are the next ones), else the damping grows tenfold and the linearisation was
    spent on the test. The step length ``t``: Gauss-Newton's curvature ``J^T W J``
    overstates the cost's wherever the map renders texture and edges the frame does not
    have (residuals correlated with the second derivative; on fr3_teddy the optimum along
    the LM step lay at 1.5-4 steps, on the exact synthetic map at 1), so the parabola through the cost at 0 (value, slope)
    and at the candidate gives the next trial length, in ``[1, T_MAX]`` after an accepted
    step and ``[0.25, 1]`` after a rejected one. The Huber threshold follows
    :func:`huber_schedule`. Stops when the accepted step is below ``track_gn_eps``, or
    lowered the cost by less than ``track_gn_rtol`` (relative) at the final threshold.
    """
    dt = T0.dtype
    max_lin = cfg.track_gn_iters if max_lin is None else max_lin
    hold = (lambda sys: sys) if cfg.track_gn_exposure else fix_exposure  # noqa: E731

    def cond(c):
        n_lin, done = c[0], c[-1]
        return (~done) & (n_lin < max_lin)

    def body(c):
        # The first pass linearises at (T0, exposure0) itself (a zero step, always taken):
        # one linearisation in the program instead of two copies of it, which cut the
        # compilation of track_step (experiments/results/speed.md).
        n_lin, T, ex, sys, mu, t, _ = c
        first = n_lin == 0
        delta = lm_step(sys.H, sys.g, mu)
        delta = jnp.where(jnp.all(jnp.isfinite(delta)) & ~first, delta, 0.0)
        # no orthonormalize here: a few retractions keep R orthonormal to float precision, and
        # that projection inside the loop slowed each iteration by ~90 ms on the CPU (measured;
        # track_step orthonormalizes the result)
        T_new = jnp.where(first, T, retract(t * delta[:6], T))
        ex_new = ex + t * delta[6:]
        new = hold(gn_system(gs, cam, T_new, ex_new, fr, rgb_mask, cfg, huber_schedule(n_lin, cfg), k_ref=sys.k,
                             low_pass=low_pass, T_prev=T_prev))
        new = new._replace(cost_ref=jnp.where(first, new.cost, new.cost_ref))
        slope, curv = t * (sys.g @ delta), t * t * (delta @ (sys.H @ delta))  # along t delta
        acc = first | (jnp.isfinite(new.cost_ref) & (new.cost_ref < sys.cost))
        # the cost along t delta: parabola through (0, cost, slope) and (1, new.cost_ref)
        k_act = 2.0 * (new.cost_ref - sys.cost - slope)
        s_opt = jnp.where(k_act > 0, -slope / jnp.maximum(k_act, 1e-30), T_MAX)  # in units of t delta
        t_next = jnp.where(acc, jnp.clip(t * s_opt, 1.0, T_MAX), jnp.clip(t * s_opt, 0.25, 1.0))
        gain = (sys.cost - new.cost_ref) / jnp.maximum(-(slope + 0.5 * curv), 1e-30)
        mu_acc = mu * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
        step = t * jnp.linalg.norm(delta[:6])
        final_k = huber_schedule(n_lin - 1, cfg) <= cfg.track_huber  # sys used the final threshold
        conv = acc & ((step < cfg.track_gn_eps) | (final_k & (sys.cost - new.cost_ref < cfg.track_gn_rtol * sys.cost)))
        conv = (conv | (~acc & (step < cfg.track_gn_eps))) & ~first  # nothing left to try
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(acc, x, y), a, b)  # noqa: E731
        return (n_lin + 1, jnp.where(acc, T_new, T), jnp.where(acc, ex_new, ex), pick(new, sys),
                jnp.where(first, mu, jnp.where(acc, mu_acc, 10.0 * mu)), jnp.where(first, t, t_next), conv)

    inf = jnp.asarray(jnp.inf, dt)
    sys_none = GNSystem(H=jnp.eye(8, dtype=dt), g=jnp.zeros((8,), dt), k=jnp.ones((4,), dt), cost=inf, cost_ref=inf,
                        loss=inf)
    c0 = (jnp.asarray(0, jnp.int32), T0, exposure0, sys_none, jnp.asarray(cfg.track_lm_damping, dt),
          jnp.asarray(1.0, dt), jnp.asarray(False))
    n_lin, T, ex, sys, _, _, _ = jax.lax.while_loop(cond, body, c0)
    return T, ex, sys.loss, n_lin


def track_adam(gs, cam: Camera, T_init: jnp.ndarray, exposure0: jnp.ndarray, fr: FrameData, rgb_mask,
               cfg: SlamConfig, low_pass: float = LOW_PASS):
    """Adam on ``(tau, exposure)``; returns ``(T, exposure, loss, iters)``."""

    def loss_fn(p):
        T = retract(p["tau"], T_init)
        out = render(*gs, cam, T, low_pass=low_pass)
        return tracking_loss(out, fr.rgb, fr.depth, fr.depth_valid, rgb_mask, p["exposure"],
                             cfg.lambda_track, cfg.track_alpha_depth, fr.depth_weight, cfg.geo_kernel,
                             cfg.geo_kernel_scale, cfg.track_geo_form)

    lr = {"tau": jnp.array([cfg.track_lr_trans] * 3 + [cfg.track_lr_rot] * 3, jnp.float32),
          "exposure": jnp.full((2,), cfg.track_lr_exposure, jnp.float32)}
    opt = optax.scale_by_adam()
    p0 = {"tau": jnp.zeros((6,), jnp.float32), "exposure": exposure0}
    grad_fn = jax.value_and_grad(loss_fn)

    def cond(c):
        i, _, _, unorm, _ = c
        return (i < cfg.track_iters) & ((i < cfg.track_min_iters) | (unorm >= cfg.track_stop_eps))

    def body(c):
        i, p, o, _, _ = c
        loss, gr = grad_fn(p)
        gr = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), gr)
        u, o = opt.update(gr, o, p)
        u = jax.tree.map(lambda a, b: -a * b, u, lr)
        p = optax.apply_updates(p, u)
        return i + 1, p, o, jnp.linalg.norm(u["tau"]), loss

    c0 = (jnp.asarray(0, jnp.int32), p0, opt.init(p0), jnp.asarray(jnp.inf, jnp.float32), jnp.asarray(0.0, jnp.float32))
    iters, p, _, _, loss = jax.lax.while_loop(cond, body, c0)
    return retract(p["tau"], T_init), p["exposure"], loss, iters


@functools.partial(jit, static_argnames=("cam", "cfg"))
def track_step(state: SlamState, frame: FrameData, cam: Camera, cfg: SlamConfig) -> tuple[SlamState, TrackInfo]:
    """Track one frame against the map; returns the new state and :class:`TrackInfo`.

    Updates the pose, velocity, exposure, the frame counter and the Gaussians'
    observation counts (``n_obs += visible``).
    """
    g = state.gmap
    gs = activate(g)
    T_prev = state.pose
    T_init = state.velocity @ T_prev if cfg.const_velocity else T_prev

    depth = frame.depth
    s = jnp.asarray(1.0, jnp.float32)
    sh = jnp.asarray(0.0, jnp.float32)
    log_s = state.depth_log_scale
    q = jnp.asarray(1.0, jnp.float32)
    out0 = render(*gs, cam, T_init) if (cfg.align_depth != "none" or cfg.prior_conf != "none") else None
    plain = cfg.align_gain == 1 and cfg.align_max_step == 0 and cfg.align_anchor_kfs == 0
    if cfg.align_depth != "none" and cfg.align_shape_order > 0 and cfg.align_shape_first:
        depth = without_shape_error(out0, depth, frame.depth_valid, cfg)
    if cfg.align_depth != "none" and plain:  # each frame on its own
        s, sh = align_depth(out0, depth, frame.depth_valid, cfg.align_depth)
        log_s = jnp.log(s)
    elif cfg.align_depth != "none":
        meas, n = measure_log_scale(out0, depth, frame.depth_valid)
        if cfg.align_anchor_kfs > 0:
            # the map's scale is the first keyframes': measured against their Gaussians alone
            # wherever they cover the view, the reference cannot drift with later insertions
            anchor = g.active & (g.kf_id >= 0) & (g.kf_id < cfg.align_anchor_kfs)
            out_a = render(*gs[:4], jnp.where(anchor, gs[4], jnp.nan), cam, T_init)
            front = None
            if cfg.align_anchor_visible:
                # rendered alone, the anchor Gaussians show through what later keyframes
                # put in front of them (the background behind the bear, seen from a new
                # side): only pixels where they are the map's visible surface measure it
                d_a = out_a.depth / jnp.maximum(out_a.alpha, 1e-6)
                d_full = out0.depth / jnp.maximum(out0.alpha, 1e-6)
                front = (out0.alpha > 0.95) & (jnp.abs(d_a - d_full) < ANCHOR_FRONT_TOL * d_full)
            meas_a, n_a = measure_log_scale(out_a, depth, frame.depth_valid, mask=front)
            use_a = (n_a >= ANCHOR_MIN_PX) & jnp.isfinite(meas_a)
            if cfg.align_unanchored == "hold":
                # measured against later keyframes, the scale would follow whatever drift the
                # map has taken on since; held, the network's own scale carries on
                n = jnp.where(use_a, n, 0)
            meas, n = jnp.where(use_a, meas_a, meas), jnp.where(use_a, n_a, n)
        ok = (n >= 100) & jnp.isfinite(meas)
        log_s = smooth_log_scale(state.depth_log_scale, meas, ok, cfg.align_gain, cfg.align_max_step, cfg.align_leak)
        s = jnp.exp(log_s)
        if cfg.align_depth == "scale_shift":
            sh = shift_given_scale(out0, depth, frame.depth_valid, s)
    if cfg.align_depth != "none":
        depth = jnp.where(frame.depth_valid, s * depth + sh, 0.0)
        if cfg.align_shape_order > 0 and not cfg.align_shape_first:
            depth = without_shape_error(out0, depth, frame.depth_valid, cfg)
    w = frame.depth_weight
    if out0 is not None:  # the prior's reliability q is reported (mvs_keep_scale_q) with or without its weights
        wc, q = prior_confidence(out0, depth, frame.depth_valid, cfg.prior_conf_tau)
    if cfg.prior_conf == "map":
        if cfg.lambda_adapt:  # the depth term weighs (1 - lambda) q against the colour term
            wc = wc * q
        w = wc if w is None else w * wc
    frame = frame.replace(depth=depth, depth_weight=w)

    def level(f: int):
        fr = downsample(frame, f)
        return block_camera(cam, f), fr, rgb_gradient_mask(fr.rgb, fr.rgb_valid, cfg.rgb_grad_mult)

    f = int(round(1.0 / cfg.track_scale))
    cam_t, fr, rgb_mask = level(f)
    lp = block_low_pass(f) if cfg.track_block_low_pass else LOW_PASS

    if cfg.track_method == "gn" and cfg.track_iters > 0:  # track_iters = 0: no tracking
        T, exposure, loss, iters = track_gn(gs, cam_t, T_init, state.exposure, fr, rgb_mask, cfg, low_pass=lp,
                                            T_prev=T_prev)
        renders = iters
        if f > 1 and cfg.track_gn_fine_iters > 0:
            # coarse to fine: the reduced-resolution objective is biased where the map's
            # Gaussians are smaller than its pixels (see experiments/results/tracking_gn.md),
            # so the last linearisations are made at full resolution
            T, exposure, loss, it2 = track_gn(gs, cam, T, exposure, *level(1)[1:], cfg, cfg.track_gn_fine_iters,
                                              T_prev=T_prev)
            iters, renders = iters + it2, renders + it2
    else:
        T, exposure, loss, iters = track_adam(gs, cam_t, T_init, state.exposure, fr, rgb_mask, cfg, low_pass=lp)
        renders = iters

    T = orthonormalize(T)
    # the render insertion and the tracking check compare with this frame: its own shutter
    tw = None
    if cfg.map_readout != 0:
        tw = cfg.map_readout * se3_log(T @ pose_inverse(orthonormalize(T_prev)))
    out = render(*gs, cam, T, rs_twist=tw)
    visible = out.visible & g.active
    ok = jnp.all(jnp.isfinite(T)) & jnp.isfinite(loss) & (loss < cfg.max_track_loss)
    new_state = state.replace(
        gmap=g.replace(n_obs=g.n_obs + visible.astype(jnp.int32)),
        pose=T,
        velocity=orthonormalize(T @ pose_inverse(orthonormalize(T_prev))),
        exposure=exposure,
        frame=state.frame + 1,
        depth_log_scale=jnp.asarray(log_s, jnp.float32),
    )
    info = TrackInfo(T, loss, iters, ok, visible, out.alpha, out.depth, out.color, depth, s, sh, renders, q)
    return new_state, info


@functools.partial(jit, static_argnames=("cam",))
def render_view(gmap, T_cw, cam: Camera, rs_twist=None):
    """Full render of the map at ``T_cw`` (for evaluation, insertion and debugging);
    ``rs_twist``: as :func:`~udgs_jax.splatting.render`'s (a rolling-shutter frame)."""
    return render(*activate(gmap), cam, T_cw, rs_twist=rs_twist)


def retrack_keyframes(state: SlamState, cam: Camera, cfg: SlamConfig, track_scale: float = 1.0) -> tuple[SlamState, int]:
    """Every keyframe but the first (the gauge) tracked again against the current map, at
    full resolution; returns ``(state with the new keyframe poses, keyframes re-tracked)``.

    The closing's motion-only adjustment (``final_retrack``). The map has changed since a
    keyframe was tracked (later keyframes' Gaussians, mapping), and the tracker saw it at
    ``track_scale``: the reduced-resolution objective has its own optimum where the map's
    Gaussians are smaller than its pixels, while mapping and the closing refinement fit the
    map at full resolution. Re-tracked at the reduced resolution instead, the keyframes
    moved away from the map's fit (keyframe PSNR 1-3 dB lower on fr1_xyz, fr3_long_office
    and the synthetic room; experiments/results/tracking_gn.md section 13), so this runs
    :func:`track_step` with ``track_scale = 1`` (a second compiled program, once per run;
    ``track_scale`` overrides it, for studies: experiments/closing_study.py).
    Each keyframe is tracked with its stored image and (aligned) depth, started from its
    pose: the previous-frame pose given to the tracker is the keyframe's pose less its
    stored motion, so that the constant-velocity prediction is the keyframe's pose and the
    rolling-shutter models see its motion (with ``const_velocity`` off the start is one
    frame's motion back). The depth is already in the map's scale, so the running depth
    alignment starts from 1. A keyframe whose tracking fails its check (``TrackInfo.ok``)
    keeps its pose; only poses change. A host loop: one compiled call per keyframe.

    Gauss-Newton tracking only (``track_method='gn'``; otherwise nothing is re-tracked and 0
    returned): Adam's fixed steps end a pose within about a step of the optimum, which is
    the imprecision this is meant to take out (on tests/test_prior_robust.py's jittering
    prior, tracked by Adam, re-tracking took the ATE from below 1 cm to 1.01 cm).
    """
    kfs = state.kfs
    used = np.asarray(kfs.used)
    slots = np.flatnonzero(used)
    if len(slots) < 2 or cfg.track_method != "gn":
        return state, 0
    first = slots[np.argmin(np.asarray(kfs.frame_index)[slots])]
    full = cfg.replace(track_scale=float(track_scale))
    poses = kfs.poses
    n = 0
    for k in slots:
        if k == first:
            continue
        V = se3_exp(kfs.motion[k])
        start = state.replace(pose=pose_inverse(V) @ kfs.poses[k], velocity=V, exposure=kfs.exposure[k],
                              depth_log_scale=jnp.zeros_like(state.depth_log_scale))
        fd = FrameData(rgb=kfs.rgb[k].astype(jnp.float32) / 255.0, depth=kfs.depth[k],
                       depth_valid=kfs.depth_valid[k], rgb_valid=kfs.rgb_valid[k])
        _, info = track_step(start, fd, cam, full)
        poses = poses.at[k].set(jnp.where(info.ok, info.pose, kfs.poses[k]))
        n += 1
    return state.replace(kfs=kfs.replace(poses=poses)), n
