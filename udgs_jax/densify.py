"""Adaptive density control of the Gaussian map (3DGS Sec. 5, as MonoGS runs it in SLAM).

Mapping accumulates, per Gaussian, the norm of the view-space positional gradient over the
renders it was visible in (``GaussianMap.grad2d_sum / grad2d_count``, 3DGS's statistic in
its NDC units). A large average means the Gaussian is pulled in different directions by
different pixels: the region it covers is under-reconstructed. Between compiled calls,
on the host (like insertion), :func:`densify` then

* **clones** the small ones (projected size at most ``split_px`` pixels in the keyframe
  that sees them): a copy at the same place, which the next iterations pull apart;
* **splits** the large ones into two samples of the Gaussian itself, with scales divided
  by 1.6 (3DGS's factor), removing the original;

and the statistics restart. Pruning of transparent, huge and under-observed Gaussians
stays in :mod:`udgs_jax.gaussians` (``prune_mask``).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from udgs_jax import gaussians as G
from udgs_jax.geometry import Camera, quat_wxyz_to_rotmat_np

SPLIT_SHRINK = 1.6  # 3DGS: each of the two halves gets the scales / 1.6


class DensifyInfo(NamedTuple):
    """What :func:`densify` did: counts and the slots that were (re)written."""

    cloned: int
    split: int
    slots: np.ndarray


def densify(
    g: G.GaussianMap,
    cam: Camera,
    T_cw: np.ndarray,
    rng: np.random.Generator,
    *,
    grad_thresh: float,
    split_px: float = 2.0,
    min_count: float = 1.0,
    max_new: int = 0,
    kf_id: int = -1,
    frame: int = 0,
    growth: int = 2,
) -> tuple[G.GaussianMap, DensifyInfo, bool]:
    """Clone or split the Gaussians whose average view-space gradient exceeds ``grad_thresh``.

    Args:
        g: the map, with its accumulated ``grad2d_sum``/``grad2d_count``.
        cam, T_cw: the keyframe that decides small vs large (projected standard deviation
            ``max_scale * f / z`` at most ``split_px`` pixels: clone, else split).
        rng: numpy generator (the split samples; seeded by the caller for determinism).
        grad_thresh: average gradient norm above which a Gaussian is densified (3DGS 2e-4).
        min_count: only Gaussians seen in at least this many renders since the last call.
        max_new: at most this many new Gaussians (the largest gradients first; 0 = no cap).
        kf_id, frame: bookkeeping written to the new Gaussians.
        growth: capacity factor when the map is full (:func:`udgs_jax.gaussians.insert`).
    Returns:
        ``(map, DensifyInfo, grown)``: the statistics are zeroed; ``grown`` when the
        capacity had to double (the caller re-sizes its optimiser state).
    """
    d = G.to_numpy(g)
    act = d["active"]
    cnt = d["grad2d_count"]
    avg = np.where(cnt > 0, d["grad2d_sum"] / np.maximum(cnt, 1e-12), 0.0)
    cand = np.flatnonzero(act & (cnt >= min_count) & (avg >= grad_thresh))
    if max_new and len(cand) > max_new:
        cand = cand[np.argsort(-avg[cand])[:max_new]]
    T_cw = np.asarray(T_cw, np.float64)
    z = d["means"][cand].astype(np.float64) @ T_cw[2, :3] + T_cw[2, 3]
    f = 0.5 * (cam.fx + cam.fy)
    s = np.exp(d["log_scales"][cand].astype(np.float64))
    small = s.max(-1) * f / np.maximum(z, 1e-3) <= split_px
    clone, split = cand[small], cand[~small]

    new = {k: [] for k in G.PARAM_FIELDS}
    for k in G.PARAM_FIELDS:
        new[k].append(d[k][clone])
    if len(split):
        # two samples of each Gaussian: x = mu + R diag(s) eps
        R = quat_wxyz_to_rotmat_np(d["quats"][split])
        sc = np.exp(d["log_scales"][split].astype(np.float64))
        for _ in range(2):
            eps = rng.standard_normal((len(split), 3))
            new["means"].append((d["means"][split] + np.einsum("nij,nj->ni", R, sc * eps)).astype(np.float32))
            new["log_scales"].append((d["log_scales"][split] - np.log(SPLIT_SHRINK)).astype(np.float32))
            for k in ("quats", "colors", "opacity_logits"):
                new[k].append(d[k][split])
    new = {k: np.concatenate(v, 0) for k, v in new.items()}
    g = G.remove(g, np.isin(np.arange(g.capacity), split))
    g, slots, grown = G.insert(g, new, kf_id, frame, growth=growth)
    g = g.replace(grad2d_sum=g.grad2d_sum * 0, grad2d_count=g.grad2d_count * 0)
    return g, DensifyInfo(int(len(clone)), int(len(split)), slots), grown
