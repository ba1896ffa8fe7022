"""What a render costs per slot of the map's capacity: forward+backward of a map with
``--active`` Gaussians in buffers of several capacities, this revision's projection beside
another revision's (the rasterizer is the same in both).

    python -m experiments.bench_projection [--baseline REV] [--active 16000] [--repeats 15]

The loss is an L1 colour + depth loss of ``render`` at 320x240 (freiburg3 intrinsics),
differentiated w.r.t. every map parameter as mapping does; random anisotropic Gaussians
1.5-4 m in front of the camera; the two projections' calls alternate, medians. Prints a
markdown table (ms).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from experiments.baseline import module_at


def _scene(capacity: int, n: int, seed: int = 0):
    from udgs_jax import gaussians as G

    rng = np.random.default_rng(seed)
    z = rng.uniform(1.5, 4, n)
    new = dict(means=np.stack([rng.uniform(-1, 1, n) * z * 0.5, rng.uniform(-1, 1, n) * z * 0.4, z], 1).astype(np.float32),
               log_scales=np.log(rng.uniform(0.003, 0.03, (n, 3))).astype(np.float32),
               quats=rng.normal(size=(n, 4)).astype(np.float32), colors=rng.uniform(0, 1, (n, 3)).astype(np.float32),
               opacity_logits=np.full((n,), 1.0, np.float32))
    return G.insert(G.empty_map(capacity), new, 0, 0)[0]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_projection", description=__doc__.split("\n")[0])
    p.add_argument("--baseline", default="HEAD~1", metavar="REV", help="the revision whose projection.py to compare")
    p.add_argument("--active", type=int, default=16000)
    p.add_argument("--capacities", type=int, nargs="+", default=[16384, 65536])
    p.add_argument("--repeats", type=int, default=15)
    a = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import udgs_jax.splatting as S
    from udgs_jax import gaussians as G
    from udgs_jax.data.tum import calibration

    old = module_at(a.baseline, "udgs_jax/splatting/projection.py", "projection_baseline")

    cam = calibration("freiburg3")[0].resized(320, 240)
    T = jnp.eye(4)
    current = S.project

    def make(project):
        def loss(params, g):
            S.project = project  # render() looks the projection up in its module at trace time
            try:
                o = S.render(*G.activate(g.with_params(params)), cam, T)
            finally:
                S.project = current
            return jnp.abs(o.color - 0.5).mean() + jnp.abs(o.depth - 2.0).mean()
        return jax.jit(jax.value_and_grad(loss))

    fns = {"this revision": make(current), a.baseline: make(old.project)}
    maps = {c: _scene(c, a.active) for c in a.capacities}
    times = {(c, k): [] for c in maps for k in fns}
    for c, g in maps.items():
        for f in fns.values():
            jax.block_until_ready(f(g.params(), g))
    for _ in range(a.repeats):
        for c, g in maps.items():
            for k, f in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(g.params(), g))
                times[(c, k)].append(time.perf_counter() - t0)
    print(f"| capacity ({a.active} active) | {a.baseline} ms | this revision ms |")
    print("|---|---|---|")
    for c in maps:
        med = {k: 1e3 * float(np.median(times[(c, k)])) for k in fns}
        print(f"| {c} | {med[a.baseline]:.1f} | {med['this revision']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
