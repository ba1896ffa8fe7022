"""Depth sources (sensor, FastDepth, UniDepth through ONNX, a simulated prior) and the IQR outlier filter."""
from udgs_jax.depth.iqr import iqr_filter
from udgs_jax.depth.networks import (
    CachedDepth,
    DepthPrediction,
    DepthSource,
    FastDepth,
    Letterbox,
    SensorDepth,
    UniDepthONNX,
    file_sha256,
    imagenet_normalise,
    make_depth_source,
    onnx_session,
    unidepth_rays,
)
from udgs_jax.depth.simulate import SimParams, SimulatedDepth, parse_sim_spec, simulate_depth

__all__ = [name for name in dir() if not name.startswith("_")]
