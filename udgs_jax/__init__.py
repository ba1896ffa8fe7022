"""udgs-jax: monocular dense SLAM with 3D Gaussian splatting and a neural depth prior.

Public entry points, imported lazily so that the data, depth and eval layers can be used
without the compiled rasterizer:

* :class:`Camera` (``udgs_jax.geometry``) and :func:`render` (``udgs_jax.splatting``) --
  the differentiable tile rasterizer.
"""
from __future__ import annotations

from typing import Any

from udgs_jax.geometry import Camera

__all__ = ["Camera", "RenderOutput", "render"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in ("render", "RenderOutput"):
        from udgs_jax import splatting as _render_pkg

        return getattr(_render_pkg, name)
    raise AttributeError(f"module 'udgs_jax' has no attribute {name!r}")
