"""Evaluation: trajectory error (ATE/RPE after Umeyama alignment) and image metrics."""
from udgs_jax.eval.image import Lpips, default_lpips, psnr, ssim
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

__all__ = [name for name in dir() if not name.startswith("_")]
