"""Write the tile stage's inputs for one bench_render scene to a raw file for ffi/bench/harness.cc.

    python ffi/bench/dump_scene.py OUT.bin [--n 50000] [--width 640] [--sigma 1.0 2.5] [--k 6]

Layout (little endian): int64 n, W, H, K; float32 means2d [n,2], conics [n,3], opac [n],
feats [n,4], depths [n]; int32 rects [n,4]; float32 g_out [H,W,4], g_alpha [H,W],
tangents [K,n,2], [K,n,3], [K,n], [K,n,4].
"""
import argparse

import jax.numpy as jnp
import numpy as np

from experiments.bench_render import TUM_FR3, make_scene
from udgs_jax.splatting import project


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--n", type=int, default=50_000)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--sigma", type=float, nargs=2, default=(1.0, 2.5))
    p.add_argument("--k", type=int, default=6)
    a = p.parse_args()
    cam = TUM_FR3.scaled(a.width / 640)
    means, scales, quats, colors, opac = make_scene(a.n, cam, sigma_px=tuple(a.sigma))
    proj = project(means, scales, quats, opac, cam, jnp.eye(4))
    feats = np.c_[np.asarray(colors), np.asarray(proj.depths)[:, None]].astype(np.float32)
    rng = np.random.default_rng(1)
    H, W, n, K = cam.height, cam.width, a.n, a.k
    f32 = lambda x: np.ascontiguousarray(np.asarray(x, np.float32))  # noqa: E731
    with open(a.out, "wb") as fh:
        np.array([n, W, H, K], np.int64).tofile(fh)
        for x in (proj.means2d, proj.conics, opac, feats, proj.depths):
            f32(x).tofile(fh)
        np.ascontiguousarray(np.asarray(proj.rects, np.int32)).tofile(fh)
        f32(np.sign(rng.normal(size=(H, W, 4))) / (H * W)).tofile(fh)
        f32(rng.normal(size=(H, W)) / (H * W)).tofile(fh)
        for shape in ((K, n, 2), (K, n, 3), (K, n), (K, n, 4)):
            f32(rng.normal(size=shape)).tofile(fh)


if __name__ == "__main__":
    main()
