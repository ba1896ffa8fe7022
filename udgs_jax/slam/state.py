"""The SLAM state: frozen pytree dataclasses with fixed capacities (static shapes)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from typing import Optional

from udgs_jax._pytree import pytree_dataclass
from udgs_jax.gaussians import PARAM_FIELDS, GaussianMap, empty_map
from udgs_jax.geometry import Camera
from udgs_jax.slam.config import SlamConfig


@pytree_dataclass
class FrameData:
    """One frame as the jitted steps take it.

    rgb: float32 [H, W, 3] in [0, 1]; depth: float32 [H, W] metres (aligned/filtered
    separately through ``depth_valid``); depth_valid: bool [H, W] (filter, range and
    undistortion mask); rgb_valid: bool [H, W] (undistortion mask); depth_weight: float32
    [H, W] per-pixel confidence of the depth in [0, 1] weighting the geometric term, or None
    (all 1): set inside ``track_step`` (``prior_conf``), or by a source with its own confidence.
    """

    rgb: jnp.ndarray
    depth: jnp.ndarray
    depth_valid: jnp.ndarray
    rgb_valid: jnp.ndarray
    depth_weight: Optional[jnp.ndarray] = None


@pytree_dataclass
class Keyframes:
    """The keyframe buffer (K = capacity). ``poses`` are world-to-camera ``T_cw``; ``rgb`` is
    uint8 to halve the memory; ``used`` marks filled slots; ``fused`` marks keyframes whose
    depth target has been replaced by the prior fused with the map (``kf_depth_fuse``);
    ``motion`` is the tangent ``log(T_k T_{k-1}^-1)`` of the frame-to-frame motion into each
    keyframe as tracked, what a rolling-shutter model moves its rows along."""

    poses: jnp.ndarray  # [K, 4, 4]
    rgb: jnp.ndarray  # [K, H, W, 3] uint8
    depth: jnp.ndarray  # [K, H, W]
    depth_valid: jnp.ndarray  # [K, H, W] bool
    rgb_valid: jnp.ndarray  # [K, H, W] bool
    exposure: jnp.ndarray  # [K, 2]
    used: jnp.ndarray  # [K] bool
    frame_index: jnp.ndarray  # [K] int32
    fused: jnp.ndarray  # [K] bool
    motion: jnp.ndarray  # [K, 6] [rho, theta]

    @property
    def capacity(self) -> int:
        return int(self.poses.shape[0])


@pytree_dataclass
class SlamState:
    """Everything the jitted steps read and write.

    gmap: the Gaussian map; kfs: keyframe buffer; window: [window_size] int32 keyframe slots
    of the local window (-1 empty), ``window[0]`` the newest; latest_kf: int32 slot of the
    newest keyframe; gauss_opt / kf_opt: optax states of the mapping optimiser (Gaussians;
    keyframe pose tangents and exposures); pose: T_cw of the last tracked frame; velocity:
    ``T_k T_{k-1}^-1``; exposure: [2] of the last frame; frame: int32 frames processed;
    key: PRNG key; depth_log_scale: float32 running log scale of the depth alignment
    (``align_gain`` / ``align_max_step`` smooth it over frames; 0 = the first frame's scale).
    """

    gmap: GaussianMap
    kfs: Keyframes
    window: jnp.ndarray
    latest_kf: jnp.ndarray
    gauss_opt: optax.OptState
    kf_opt: optax.OptState
    pose: jnp.ndarray
    velocity: jnp.ndarray
    exposure: jnp.ndarray
    frame: jnp.ndarray
    key: jnp.ndarray
    depth_log_scale: jnp.ndarray


def gauss_optimizer(cfg: SlamConfig) -> optax.GradientTransformation:
    """Per-parameter-group Adam (``optax.partition``) for the Gaussians."""
    lrs = {"means": cfg.lr_means, "log_scales": cfg.lr_scales, "quats": cfg.lr_quats,
           "colors": cfg.lr_colors, "opacity_logits": cfg.lr_opacity}
    return optax.partition({k: optax.adam(v) for k, v in lrs.items()}, {k: k for k in PARAM_FIELDS})


KF_FIELDS = ("rho", "theta", "exposure")


def kf_optimizer(cfg: SlamConfig) -> optax.GradientTransformation:
    """Adam on the window keyframes' pose tangents and exposures (``optax.partition``).
    The closing bundle adjustment scales its steps to fall linearly to zero
    (``mapping._iterate``'s ``kf_decay``: Adam's steps stay near the rate however small the
    gradient, so a constant rate leaves every pose jittering by about that much at the end)."""
    m = cfg.lr_kf_pose_mult
    lrs = {"rho": cfg.track_lr_trans * m, "theta": cfg.track_lr_rot * m, "exposure": cfg.track_lr_exposure * m}
    return optax.partition({k: optax.adam(v) for k, v in lrs.items()}, {k: k for k in KF_FIELDS})


def kf_params(kfs: Keyframes) -> dict:
    K = kfs.capacity
    return {"rho": jnp.zeros((K, 3), jnp.float32), "theta": jnp.zeros((K, 3), jnp.float32), "exposure": kfs.exposure}


def empty_keyframes(capacity: int, cam: Camera) -> Keyframes:
    K, H, W = int(capacity), cam.height, cam.width
    return Keyframes(
        poses=jnp.tile(jnp.eye(4, dtype=jnp.float32), (K, 1, 1)),
        rgb=jnp.zeros((K, H, W, 3), jnp.uint8),
        depth=jnp.zeros((K, H, W), jnp.float32),
        depth_valid=jnp.zeros((K, H, W), bool),
        rgb_valid=jnp.zeros((K, H, W), bool),
        exposure=jnp.zeros((K, 2), jnp.float32),
        used=jnp.zeros((K,), bool),
        frame_index=jnp.full((K,), -1, jnp.int32),
        fused=jnp.zeros((K,), bool),
        motion=jnp.zeros((K, 6), jnp.float32),
    )


def init_state(cam: Camera, cfg: SlamConfig, pose_cw: np.ndarray | None = None) -> SlamState:
    gmap = empty_map(cfg.capacity)
    kfs = empty_keyframes(cfg.kf_capacity, cam)
    pose = jnp.eye(4, dtype=jnp.float32) if pose_cw is None else jnp.asarray(pose_cw, jnp.float32)
    return SlamState(
        gmap=gmap,
        kfs=kfs,
        window=jnp.full((cfg.window_size,), -1, jnp.int32),
        latest_kf=jnp.asarray(-1, jnp.int32),
        gauss_opt=gauss_optimizer(cfg).init(gmap.params()),
        kf_opt=kf_optimizer(cfg).init(kf_params(kfs)),
        pose=pose,
        velocity=jnp.eye(4, dtype=jnp.float32),
        exposure=jnp.zeros((2,), jnp.float32),
        frame=jnp.asarray(0, jnp.int32),
        key=jax.random.PRNGKey(cfg.seed),
        depth_log_scale=jnp.asarray(0.0, jnp.float32),
    )


def grow_opt_state(opt: optax.GradientTransformation, old_state, new_params):
    """Optimizer state for ``new_params`` (larger leading dims) keeping the old moments."""
    fresh = opt.init(new_params)

    def f(n, o):
        if hasattr(n, "shape") and n.ndim >= 1 and n.shape != o.shape:
            return n.at[: o.shape[0]].set(o)
        return o

    return jax.tree.map(f, fresh, old_state)
