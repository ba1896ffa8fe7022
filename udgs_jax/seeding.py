"""Seeding new Gaussians from an RGB-D keyframe (paper Sec. 4.3.2 and 4.4).

A freshly inserted patch should render close to its image at once, because a SLAM run
can afford only a few dozen mapping iterations per keyframe. Three choices get it there
(measured on the first fr3_teddy frame at 320x240, rendered at that frame with no
optimisation at all: experiments/results/map_fidelity.md):

* **An adaptive quadtree of cells** instead of a uniform grid: a cell of ``cell_max``
  pixels is split into four while its colours vary by more than ``color_tol`` (standard
  deviation) or its depths by more than ``depth_tol`` (relative range), down to
  ``cell_min`` (depth edges down to single pixels). Flat walls get a few large Gaussians,
  texture and depth edges many small ones. Each Gaussian takes the *mean* colour and the *median* depth of its cell, sits at
  the back-projected centroid of the cell's pixels and has an isotropic scale of
  ``scale_mult * cell * z / f``, so that neighbouring splats overlap and leave no dots.
* **Opaque splats** (``opacity`` 0.95 rather than the paper's 0.5): at 0.5 the patch
  renders at half brightness, and mapping spends its first hundred iterations raising
  opacities instead of fitting the image.
* **Holes in the depth filled** (:func:`fill_depth_holes`): the far walls of an office,
  which the sensor does not reach, and the shadows next to silhouettes would otherwise
  get no Gaussian and render black. Their depth is borrowed from the farthest valid
  neighbour (background, not the occluder). Only colour constrains them: the depth
  terms of tracking and mapping see valid sensor/network depth only.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from udgs_jax.geometry import Camera


def fill_depth_holes(
    depth: np.ndarray, valid: np.ndarray, region: Optional[np.ndarray] = None, *, radius: Optional[int] = None
) -> tuple[np.ndarray, np.ndarray]:
    """Fill the invalid pixels of ``region`` with the largest depth within ``radius`` pixels.

    The *largest*, because holes beside a silhouette (the sensor's shadow) and beyond the
    sensor's range belong to the background, not to the object in front. Pixels farther
    than ``radius`` from any valid depth are filled in further rounds from the pixels
    filled before them.

    Args:
        depth: float [H, W] metres.
        valid: bool [H, W] pixels whose depth is trusted.
        region: bool [H, W] pixels to fill (default: every pixel).
        radius: half-width of the square window (default ``max(H, W) // 40``, at least 2).
    Returns:
        ``(depth [H, W] float32, filled [H, W] bool)``: the completed depth (0 where
        nothing could be filled) and the pixels that were filled rather than measured.
    """
    import cv2

    d = np.where(valid, depth, 0.0).astype(np.float32)
    have = np.asarray(valid, bool).copy()
    todo = ~have if region is None else (np.asarray(region, bool) & ~have)
    filled = np.zeros_like(have)
    if not have.any():
        return d, filled
    r = max(2, max(depth.shape) // 40) if radius is None else int(radius)
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    while todo.any():
        grown = cv2.dilate(d, k)  # pixels without depth hold 0, so the max ignores them
        new = todo & (cv2.dilate(have.astype(np.uint8), k) > 0)
        if not new.any():
            break
        d[new] = grown[new]
        have |= new
        filled |= new
        todo &= ~new
    return d, filled


def _cell_stats(x: np.ndarray, w: np.ndarray, s: int):
    """Per ``s x s`` cell: weighted mean and std (max over channels) of ``x [H, W, C]``.

    ``w`` is the bool [H, W] of pixels that count; H and W are multiples of ``s``."""
    H, W = w.shape
    hb, wb = H // s, W // s
    xb = x.reshape(hb, s, wb, s, -1)
    wb_ = w.reshape(hb, s, wb, s, 1).astype(np.float32)
    n = wb_.sum((1, 3))
    mean = (xb * wb_).sum((1, 3)) / np.maximum(n, 1.0)
    var = ((xb - mean[:, None, :, None]) ** 2 * wb_).sum((1, 3)) / np.maximum(n, 1.0)
    return mean, np.sqrt(var).max(-1), n[..., 0]


def _nan_median_min_max(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median, min and max over the last axis of ``z [..., K]`` ignoring NaN (NaN where a row
    has none): ``np.nanmedian`` with ``nanmin``/``nanmax``, from one sort (NaN sorts last, so
    a row without values reads NaN at index 0), faster on the seeding's many short rows."""
    zs = np.sort(z, -1)
    n = np.sum(~np.isnan(zs), -1)
    at = lambda i: np.take_along_axis(zs, i[..., None], -1)[..., 0]  # noqa: E731
    last = np.maximum(n - 1, 0)
    return (0.5 * (at(last // 2) + at(n // 2))).astype(z.dtype), zs[..., 0], at(last)


def seed_gaussians(
    rgb: np.ndarray,
    depth: np.ndarray,
    valid: np.ndarray,
    cam: Camera,
    T_cw: np.ndarray,
    *,
    need: Optional[np.ndarray] = None,
    rgb_valid: Optional[np.ndarray] = None,
    cell_max: int = 4,
    cell_min: int = 1,
    color_tol: float = 0.03,
    depth_tol: float = 0.05,
    scale_mult: float = 0.6,
    opacity: float = 0.95,
    fill_holes: bool = True,
    edges_to_pixels: bool = True,
    rs_twist: Optional[np.ndarray] = None,
) -> dict:
    """New Gaussians for the pixels of a keyframe that ``need`` them, on a quadtree of cells.

    Args:
        rgb: [H, W, 3] uint8 or float in [0, 1].
        depth: float [H, W] metres; ``valid``: bool [H, W] pixels whose depth is trusted.
        cam: the camera of the image; ``T_cw``: [4, 4] world-to-camera pose of the keyframe.
        need: bool [H, W] pixels the map does not explain yet (default: all).
        rgb_valid: bool [H, W] pixels with a valid colour (undistortion mask; default all).
        cell_max, cell_min: largest and smallest cell size in pixels (powers of two apart).
        color_tol: split a cell whose colour standard deviation exceeds this.
        depth_tol: split a cell whose depth range exceeds this fraction of its median.
        scale_mult: isotropic scale = ``scale_mult * cell * z / f``.
        opacity: initial opacity.
        fill_holes: seed invalid-depth pixels too, at depths from :func:`fill_depth_holes`.
        edges_to_pixels: cells across a depth edge keep splitting below ``cell_min``, down to
            single pixels.
        rs_twist: [6] a rolling-shutter camera's motion over its readout (as ``render``'s):
            each point is placed from its row's pose (to first order), so the map that
            ``render(..., rs_twist=)`` draws reproduces the keyframe; None: a global shutter.
    Returns:
        numpy arrays ``means [M, 3], log_scales [M, 3], quats [M, 4], colors [M, 3],
        opacity_logits [M]`` (float32) and ``filled [M]`` bool (seeded at a filled depth).
    """
    if cell_max < cell_min or cell_min < 1 or (cell_max // cell_min) & (cell_max // cell_min - 1):
        raise ValueError(f"cell_max ({cell_max}) must be cell_min ({cell_min}) times a power of two")
    img = np.asarray(rgb, np.float32)
    if img.max() > 1.5:
        img = img / 255.0
    H, W = depth.shape
    usable = np.ones((H, W), bool) if rgb_valid is None else np.asarray(rgb_valid, bool)
    measured = np.asarray(valid, bool) & np.isfinite(depth) & (depth > 0) & usable
    d = np.where(measured, depth, 0.0).astype(np.float32)
    filled = np.zeros((H, W), bool)
    if fill_holes:
        d, filled = fill_depth_holes(d, measured, usable)
    ok = (measured | filled) & usable
    if need is not None:
        ok &= np.asarray(need, bool)

    # pad to whole top-level cells; padding pixels never count
    Hp, Wp = -(-H // cell_max) * cell_max, -(-W // cell_max) * cell_max
    pad = lambda a, v: np.pad(a, ((0, Hp - H), (0, Wp - W)) + ((0, 0),) * (a.ndim - 2), constant_values=v)
    img_p, d_p, ok_p, fill_p = pad(img, 0.0), pad(d, 0.0), pad(ok, False), pad(filled, False)
    jj, ii = np.mgrid[0:Hp, 0:Wp].astype(np.float32)
    geo = np.stack([ii, jj], -1)

    out = {k: [] for k in ("u", "v", "z", "size", "color", "filled")}
    open_ = np.ones((Hp // cell_max, Wp // cell_max), bool)  # cells not yet emitted
    s = cell_max
    while True:
        last = s == 1 or (s == cell_min and not edges_to_pixels)
        mean, std, n = _cell_stats(img_p, ok_p, s)
        uv, _, _ = _cell_stats(geo, ok_p, s)
        hb, wb = Hp // s, Wp // s
        zb = np.where(ok_p, d_p, np.nan).reshape(hb, s, wb, s).transpose(0, 2, 1, 3).reshape(hb, wb, s * s)
        has = n > 0
        zmed, zmin, zmax = _nan_median_min_max(zb)
        with np.errstate(all="ignore"):
            zrng = (zmax - zmin) / np.maximum(zmed, 1e-6)
        fb = fill_p.reshape(hb, s, wb, s).any((1, 3))
        depth_split = np.nan_to_num(zrng) > depth_tol
        # colour splits stop at cell_min; depth edges go on down to single pixels, so that
        # no Gaussian mixes a silhouette's colours at one of its depths (a floater elsewhere)
        split = depth_split if s <= cell_min else (std > color_tol) | depth_split
        emit = open_ & has & (last | ~split)
        jb, ib = np.nonzero(emit)
        out["u"].append(uv[jb, ib, 0])
        out["v"].append(uv[jb, ib, 1])
        out["z"].append(zmed[jb, ib])
        out["size"].append(np.full(len(jb), float(s)))
        out["color"].append(mean[jb, ib])
        out["filled"].append(fb[jb, ib])
        if last:
            break
        open_ = np.repeat(np.repeat(open_ & has & ~emit, 2, 0), 2, 1)
        s //= 2

    u, v, z = (np.concatenate(out[k]).astype(np.float64) for k in ("u", "v", "z"))
    size = np.concatenate(out["size"])
    m = len(z)
    xc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], -1)
    if rs_twist is not None:
        # seen at Exp(kappa tw) T, the point is Exp(-kappa tw) x in the middle row's frame
        tw = np.asarray(rs_twist, np.float64)
        kappa = np.clip((v + 0.5) / cam.height - 0.5, -0.5, 0.5)[:, None]
        xc = xc - kappa * (tw[:3] + np.cross(tw[3:], xc))
    T_cw = np.asarray(T_cw, np.float64)
    xw = (xc - T_cw[:3, 3]) @ T_cw[:3, :3]  # R^T (x - t)
    f = 0.5 * (cam.fx + cam.fy)
    scale = np.maximum(scale_mult * size * z / f, 1e-6)
    logit = np.log(opacity / (1.0 - opacity))
    return {
        "means": xw.astype(np.float32),
        "log_scales": np.repeat(np.log(scale)[:, None], 3, 1).astype(np.float32),
        "quats": np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (m, 1)),
        "colors": np.concatenate(out["color"]).reshape(m, 3).astype(np.float32),
        "opacity_logits": np.full((m,), logit, np.float32),
        "filled": np.concatenate(out["filled"]).astype(bool),
    }


def insertion_mask(
    depth_obs: np.ndarray, valid: np.ndarray, alpha: np.ndarray, depth_render: np.ndarray,
    alpha_thresh: float = 0.5, depth_err: float = 0.1, rgb_valid: Optional[np.ndarray] = None,
    behind: bool = True, color_obs: Optional[np.ndarray] = None, color_render: Optional[np.ndarray] = None,
    color_err: float = 0.0,
) -> np.ndarray:
    """bool [H, W]: where the map does not explain the frame.

    Rendered opacity below ``alpha_thresh`` (anywhere with a usable colour: holes in the
    depth are seeded too), or, where the depth is valid, an expected depth ``D_hat /
    alpha`` off by more than ``depth_err`` (relative). With ``behind=False`` only an
    observation in front of the map counts: a point seeded behind the map's surface is
    hidden from the view that seeds it.

    With ``color_err > 0`` (``color_obs``, ``color_render``: float [H, W, 3] in [0, 1]) a
    depth disagreement counts only where the map's colour is off too: the mean absolute
    colour residual over the channels, after a per-channel gain fitted over the opaque
    pixels (the frame's exposure) and a 5x5 box average (a wrong surface shows where its
    texture lands, the average carries that to the flat pixels beside it), above
    ``color_err``. A prediction off a map whose render already matches the frame is more
    likely the prediction's error than new surface."""
    alpha = np.asarray(alpha, np.float32)
    d_hat = np.asarray(depth_render, np.float32) / np.maximum(alpha, 1e-6)
    d = np.asarray(depth_obs, np.float32)
    valid = np.asarray(valid, bool)
    off = (d_hat - d) if not behind else np.abs(d_hat - d)
    err = valid & (off > depth_err * np.maximum(d, 1e-6))
    if color_err > 0:
        if color_obs is None or color_render is None:
            raise ValueError("insertion_mask: color_err > 0 needs color_obs and color_render")
        err &= color_residual(color_obs, color_render, alpha >= alpha_thresh) > color_err
    usable = np.ones_like(valid) if rgb_valid is None else np.asarray(rgb_valid, bool)
    return usable & ((alpha < alpha_thresh) | err)


def color_residual(color_obs: np.ndarray, color_render: np.ndarray, fit: np.ndarray) -> np.ndarray:
    """float32 [H, W]: 5x5 box average of the mean absolute colour residual over the channels
    between ``color_obs`` and ``color_render`` (float [H, W, 3]) after a least-squares gain per
    channel fitted on the pixels ``fit`` (bool [H, W]; gain 1 where none)."""
    import cv2

    obs = np.asarray(color_obs, np.float32)
    ren = np.asarray(color_render, np.float32)
    fit = np.asarray(fit, bool)
    if fit.any():
        o, r = obs[fit], ren[fit]
        gain = (o * r).sum(0) / np.maximum((r * r).sum(0), 1e-6)
    else:
        gain = np.ones(3, np.float32)
    res = np.abs(obs - ren * gain.astype(np.float32)).mean(-1)
    return cv2.blur(res, (5, 5), borderType=cv2.BORDER_REPLICATE)
