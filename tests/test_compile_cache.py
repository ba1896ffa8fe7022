"""udgs_jax.compile_cache: JAX's persistent compilation cache, on by path, off by 'off'.

Each case runs in a fresh interpreter: JAX reads the cache directory once per process.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PROG = """
import sys
from udgs_jax.compile_cache import enable
print(enable(sys.argv[1] if len(sys.argv) > 1 else None))
import jax, jax.numpy as jnp
from udgs_jax.geometry import Camera
from udgs_jax.splatting import render
import numpy as np
cam = Camera(40.0, 40.0, 15.5, 11.5, 32, 24)
n = 16
r = np.random.default_rng(0)
means = jnp.asarray(np.c_[r.uniform(-0.3, 0.3, (n, 2)), r.uniform(1.5, 2.5, n)], jnp.float32)
out = jax.jit(lambda m: render(m, jnp.full((n, 3), 0.05), jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1)),
                               jnp.full((n, 3), 0.5), jnp.full((n,), 0.8), cam, jnp.eye(4)).color.sum())(means)
print(float(out))
"""


def _run(*args, env_cache=None):
    env = dict(os.environ)
    env.pop("UDGS_JAX_COMPILE_CACHE", None)
    if env_cache is not None:
        env["UDGS_JAX_COMPILE_CACHE"] = env_cache
    p = subprocess.run([sys.executable, "-c", PROG, *args], capture_output=True, text=True, cwd=REPO, env=env,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout.split()


def test_programs_are_written_and_reused(tmp_path):
    d = tmp_path / "cache"
    first = _run(str(d))
    files = sorted(f.name for f in d.iterdir())
    assert first[0] == str(d) and files, "nothing cached"
    second = _run(str(d))
    assert second[1] == first[1]  # the cached program (with the rasterizer's custom call) gives the same value
    assert sorted(f.name for f in d.iterdir()) == files  # loaded, not compiled and written again


def test_off_and_environment(tmp_path):
    assert _run("off")[0] == "None"
    d = tmp_path / "env"
    assert _run(env_cache=str(d))[0] == str(d)
    assert any(d.iterdir())
    assert _run(env_cache="off")[0] == "None"


@pytest.mark.parametrize("bad", ["/proc/udgs_no_such_dir"])
def test_unusable_directory_runs_uncached(bad):
    assert _run(bad)[0] == "None"
