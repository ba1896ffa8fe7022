"""A frame as the jitted steps take it: input checks (clear errors naming the frame), the
depth range and the IQR filter."""
from __future__ import annotations

import logging
from typing import Optional

import jax.numpy as jnp
import numpy as np

from udgs_jax.data.tum import Frame
from udgs_jax.geometry import Camera
from udgs_jax.slam.config import SlamConfig
from udgs_jax.slam.state import FrameData

log = logging.getLogger(__name__)


class SlamError(RuntimeError):
    """The SLAM run cannot go on (bad input: the message names the frame and the problem)."""


def frame_name(frame: Frame) -> str:
    return f"frame {frame.index}" + (f" ({frame.rgb_path})" if frame.rgb_path else "")


def check_frame(frame: Frame, cam: Camera) -> None:
    """The frame fits the session's camera: image size and intrinsics (a frame of another
    calibration, or images not at the calibration's size, would be tracked with the wrong
    projection and silently drift)."""
    hw = tuple(np.shape(frame.rgb)[:2])
    if hw != (cam.height, cam.width):
        raise SlamError(f"{frame_name(frame)}: image size {hw[1]}x{hw[0]} differs from the camera's "
                        f"{cam.width}x{cam.height} (calibration for another resolution?)")
    if np.ndim(frame.rgb) != 3 or np.shape(frame.rgb)[2] != 3 or np.asarray(frame.rgb).dtype != np.uint8:
        raise SlamError(f"{frame_name(frame)}: expected uint8 RGB [H, W, 3], got {np.asarray(frame.rgb).dtype} "
                        f"{np.shape(frame.rgb)}")
    if frame.camera != cam:
        raise SlamError(f"{frame_name(frame)}: camera {frame.camera} differs from the session's {cam}")


def prepare_frame(frame: Frame, depth: Optional[np.ndarray], cfg: SlamConfig, allow_missing: bool = False) -> FrameData:
    """Checks the depth (clear errors naming the frame), applies range, edge mask and IQR filter.

    With ``allow_missing`` (every frame but the first), a frame without depth (``None``, as
    when no sensor depth lies within the association tolerance) or with almost no valid
    depth is returned with an all-invalid depth mask and a warning: it is tracked on colour
    alone and never becomes a keyframe. Non-finite depth is always an error.
    """
    rgb_valid = np.asarray(frame.valid_mask, bool)
    if depth is None:
        if not allow_missing:
            raise SlamError(f"{frame_name(frame)}: no depth (no sensor depth within tolerance, or the source gave none)")
        log.warning("%s: no depth; tracked on colour alone, not a keyframe candidate", frame_name(frame))
        return _without_depth(frame, rgb_valid)
    depth = np.asarray(depth, np.float32)
    if depth.shape != frame.rgb.shape[:2]:
        raise SlamError(f"{frame_name(frame)}: depth shape {depth.shape} differs from the image {frame.rgb.shape[:2]}")
    bad = ~np.isfinite(depth)
    if bad.any():
        raise SlamError(f"{frame_name(frame)}: depth has {int(bad.sum())} non-finite values (NaN/inf)")
    valid = rgb_valid & (depth > cfg.min_depth) & (depth < cfg.max_depth)
    if valid.mean() < 0.01 and allow_missing:
        log.warning("%s: only %d pixels of valid depth; tracked on colour alone", frame_name(frame), int(valid.sum()))
        return _without_depth(frame, rgb_valid)
    if valid.mean() < 0.01:
        raise SlamError(
            f"{frame_name(frame)}: only {int(valid.sum())} pixels of valid depth in "
            f"[{cfg.min_depth}, {cfg.max_depth}] m (empty depth?)"
        )
    dv = jnp.asarray(valid)
    d = jnp.asarray(depth)
    if cfg.depth_edge_mask > 0:
        from udgs_jax.depth.edges import discontinuity_mask

        # before the IQR filter: its quartiles are then those of the surfaces, not the ramps
        dv = dv & ~discontinuity_mask(d, dv, cfg.depth_edge_mask)
    if cfg.depth_filter:
        from udgs_jax.depth.iqr import iqr_filter

        dv = iqr_filter(d, dv, cfg.iqr_k, mode=cfg.iqr_mode, patch=cfg.iqr_patch)
    return FrameData(
        rgb=jnp.asarray(frame.rgb, jnp.float32) / 255.0,
        depth=jnp.asarray(np.where(valid, depth, 0.0)),
        depth_valid=dv,
        rgb_valid=jnp.asarray(rgb_valid),
    )


def _without_depth(frame: Frame, rgb_valid: np.ndarray) -> FrameData:
    h, w = frame.rgb.shape[:2]
    return FrameData(
        rgb=jnp.asarray(frame.rgb, jnp.float32) / 255.0,
        depth=jnp.zeros((h, w), jnp.float32),
        depth_valid=jnp.zeros((h, w), bool),
        rgb_valid=jnp.asarray(rgb_valid),
    )
