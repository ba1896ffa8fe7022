"""UDGS-SLAM: state pytrees, jitted ``track_step`` / ``map_step``, keyframes, the session
(``start`` / ``step`` / ``finish``), checkpoints, the driver ``run``."""
from udgs_jax.slam.config import SlamConfig, config_from_dict, describe, load_config
from udgs_jax.slam.driver import FrameView, run
from udgs_jax.slam.host import HostState
from udgs_jax.slam.inputs import SlamError, prepare_frame
from udgs_jax.slam.mapping import map_step
from udgs_jax.slam.session import Session, SlamResult, finish, start, step
from udgs_jax.slam.state import FrameData, Keyframes, SlamState, init_state
from udgs_jax.slam.tracking import TrackInfo, render_view, track_step

__all__ = [
    "SlamConfig", "config_from_dict", "describe", "load_config", "FrameView", "run", "HostState", "SlamError",
    "prepare_frame", "map_step", "Session", "SlamResult", "finish", "start", "step", "FrameData", "Keyframes",
    "SlamState", "init_state", "TrackInfo", "render_view", "track_step",
]
