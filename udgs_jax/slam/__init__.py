"""UDGS-SLAM: state pytrees, jitted ``track_step`` / ``map_step``, keyframes, the driver."""
from udgs_jax.slam.config import SlamConfig, config_from_dict, describe, load_config
from udgs_jax.slam.driver import SlamError, SlamResult, prepare_frame, run
from udgs_jax.slam.mapping import map_step
from udgs_jax.slam.state import FrameData, Keyframes, SlamState, init_state
from udgs_jax.slam.tracking import TrackInfo, render_view, track_step

__all__ = [
    "SlamConfig", "config_from_dict", "describe", "load_config", "SlamError", "SlamResult", "prepare_frame", "run",
    "map_step", "FrameData", "Keyframes", "SlamState", "init_state", "TrackInfo", "render_view", "track_step",
]
