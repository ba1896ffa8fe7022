"""JAX's persistent compilation cache for udgs-jax runs.

A SLAM run compiles about 130 XLA programs (``track_step`` and ``map_step`` once per map
capacity, the closing refinement, seeding, rendering for evaluation, ...): 20-30 s of a
200-frame run on two CPU cores, before the first frame is tracked. With the cache on, a
later run with the same shapes loads them from disk instead (measured on fr1_xyz, 12
frames: 17.9 s of compilation -> 1.9 s, the same trajectory).

    from udgs_jax.compile_cache import enable
    enable()            # $UDGS_JAX_COMPILE_CACHE, else ~/.cache/udgs_jax/jax (XDG_CACHE_HOME)
    enable("off")       # leave it off

Call it before the first compilation (``experiments.tum`` does, ``--compile-cache``).
The cache is keyed by JAX on the program, the jax/jaxlib version, the backend and its
flags; the rasterizer's custom call is looked up by name when a program runs, so a cached
program calls the extension module that is installed now. A cache directory runs code
from whoever can write to it: keep it private (JAX's own warning).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

ENV = "UDGS_JAX_COMPILE_CACHE"
OFF = ("off", "none", "0", "false", "")


def default_dir() -> Path:
    """``$XDG_CACHE_HOME/udgs_jax/jax`` (``~/.cache/udgs_jax/jax``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "udgs_jax" / "jax"


def enable(path: Optional[str | os.PathLike] = None) -> Optional[Path]:
    """Turn the persistent cache on at ``path`` (None: ``$UDGS_JAX_COMPILE_CACHE`` if set,
    else :func:`default_dir`; ``'off'`` leaves it off). Every program is cached, however
    quick to compile (the run's many small ones add up). Returns the directory, or None
    when off. An unusable directory (not creatable) is reported and the run goes on
    uncached rather than failing."""
    import jax

    if path is None:
        path = os.environ.get(ENV, None)
        if path is None:
            path = default_dir()
    if str(path).strip().lower() in OFF:
        return None
    p = Path(path).expanduser()
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        import logging

        logging.getLogger("udgs_jax").warning("compilation cache %s unusable (%s): compiling without it", p, e)
        return None
    jax.config.update("jax_compilation_cache_dir", str(p))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return p
