"""How fast a freshly seeded map fits the frame it was seeded from (issue 9's seeding test).

    python -m experiments.seed_study [--seq fr3_teddy] [--frame 0] [--scale 0.5]
        [--config experiments/configs/default.yaml] [--set KEY=VALUE ...] [--iters 0 1 30 100 300]

Seeds the map from one frame (sensor depth, IQR filter as configured) exactly as the SLAM
initialisation does, then runs mapping iterations on that single keyframe and renders it
at its own pose after each count: PSNR (valid pixels), SSIM, mean accumulated opacity, the
number of Gaussians, and the mapping time. Prints a Markdown table.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def study(seq_name: str, frame: int, scale: float, config, overrides: dict, iters: list[int], data=None) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from udgs_jax.data.tum import open_sequence
    from udgs_jax.eval import psnr, ssim
    from udgs_jax.slam.config import load_config
    from udgs_jax.slam.driver import _Mapper, prepare_frame
    from udgs_jax.slam.mapping import map_step
    from udgs_jax.slam.state import init_state
    from udgs_jax.slam.tracking import render_view

    cfg = load_config(config, dict(progress=False, **overrides))
    seq = open_sequence(seq_name, data, scale=scale, max_frames=frame + 1)
    f = seq[frame]
    cam = f.camera
    fd = prepare_frame(f, f.depth, cfg)
    st = init_state(cam, cfg, np.eye(4))
    st, n = _Mapper(cam, cfg).add_keyframe(st, fd, fd.depth, 0, np.eye(4), None, None)
    ref = f.rgb.astype(np.float32) / 255.0
    rows, done, t_map = [], 0, 0.0
    for it in sorted(iters):
        if it > done:
            t0 = time.perf_counter()
            st, _ = map_step(st, it - done, cam, cfg)
            jax.block_until_ready(st)
            t_map += time.perf_counter() - t0
            done = it
        o = render_view(st.gmap, jnp.eye(4), cam)
        img = np.clip(np.asarray(o.color), 0, 1)
        rows.append({"iters": it, "psnr": float(psnr(img, ref, f.valid_mask)), "ssim": float(ssim(img, ref)),
                     "alpha": float(np.asarray(o.alpha).mean()), "gaussians": int(n), "map_s": t_map})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.seed_study", description=__doc__.split("\n")[0])
    p.add_argument("--seq", default="fr3_teddy")
    p.add_argument("--data", default=None)
    p.add_argument("--frame", type=int, default=0)
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--config", default=str(REPO / "experiments" / "configs" / "default.yaml"))
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", default=[])
    p.add_argument("--iters", nargs="*", type=int, default=[0, 1, 30, 100, 300])
    args = p.parse_args(argv)
    from experiments.tum import _parse_set

    rows = study(args.seq, args.frame, args.scale, args.config, _parse_set(args.set), args.iters, args.data)
    print(f"{args.seq} frame {args.frame}, scale {args.scale}, config {args.config} {' '.join(args.set)}")
    print("| iterations | PSNR | SSIM | mean alpha | Gaussians | mapping s (incl. compile) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['iters']} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['alpha']:.3f} | {r['gaussians']} | {r['map_s']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
