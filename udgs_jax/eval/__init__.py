"""Evaluation: trajectory error (ATE/RPE after Umeyama alignment) and image metrics."""
from udgs_jax.eval.image import psnr, ssim
from udgs_jax.eval.trajectory import (
    Alignment,
    AteResult,
    RpeResult,
    associate_trajectories,
    ate,
    evaluate_trajectory,
    rpe,
    umeyama,
)

# LPIPS is imported on first use, so that `python -m udgs_jax.eval.lpips` (fetch the
# weights) runs a module that the package has not already imported.
_LAZY = {"Lpips": "udgs_jax.eval.lpips", "default_lpips": "udgs_jax.eval.lpips"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'udgs_jax.eval' has no attribute {name!r}")


__all__ = [name for name in dir() if not name.startswith("_")] + list(_LAZY)
