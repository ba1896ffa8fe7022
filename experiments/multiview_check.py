"""How well the multi-view depth sweep (udgs_jax.depth.multiview) does on real frames, with
the ground-truth poses (a study of the sweep itself, apart from tracking).

    python -m experiments.multiview_check --seq fr3_teddy --frames 30,60,90,120,150 --gap 5

For each reference frame ``i`` the sources are frames ``i - gap, i - 2 gap, i - 3 gap`` (as
a keyframe's previous keyframes would be on fr3_teddy, whose keyframes come about every 5
frames). Two priors: the sensor's depth times 1.5 on the near half of the scene and 0.7 on
the far half (a shape error of known size: "sensor x1.5/0.7", a simulation), and FastDepth
scaled to the sensor's median (the real network). Per frame: the fraction of valid pixels
the sweep is sure of, their error against the sensor (median, and the share within 10 %),
and the AbsRel of the prior before and after :func:`corrected_prior`.
"""
from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax.data.tum import open_sequence
from udgs_jax.depth import multiview as MV
from udgs_jax.depth.networks import make_depth_source
from udgs_jax.slam.config import SlamConfig


def absrel(d, g, m) -> float:
    return float(np.mean(np.abs(d[m] - g[m]) / g[m])) if m.any() else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seq", default="fr3_teddy")
    ap.add_argument("--data", default=None)
    ap.add_argument("--frames", default="30,60,90,120,150")
    ap.add_argument("--gap", type=int, default=5)
    ap.add_argument("--scale", type=float, default=0.5)
    args = ap.parse_args(argv)
    frames = [int(x) for x in args.frames.split(",")]
    seq = open_sequence(args.seq, args.data, scale=args.scale, max_frames=max(frames) + 1)
    fd = make_depth_source("fastdepth")
    cfg = SlamConfig()
    print(f"# {args.seq}, sources i-{args.gap}, i-{2 * args.gap}, i-{3 * args.gap}; ground-truth poses; "
          f"{cfg.mvs_hypotheses} hypotheses over x[1/{cfg.mvs_range}, {cfg.mvs_range}]\n")
    print("| frame | prior | confident | median error on confident | within 10 % | AbsRel prior | AbsRel corrected |")
    print("|---|---|---|---|---|---|---|")
    for i in frames:
        f = seq[i]
        srcs = [seq[i - k * args.gap] for k in (1, 2, 3)]
        if f.pose_c2w is None or f.depth is None or any(s.pose_c2w is None for s in srcs):
            print(f"| {i} | (no ground truth or depth) | | | | | |")
            continue
        g = f.depth
        T = np.stack([np.linalg.inv(s.pose_c2w) @ f.pose_c2w for s in srcs]).astype(np.float32)
        ims = jnp.asarray(np.stack([s.rgb for s in srcs]).astype(np.float32) / 255.0)
        ref = jnp.asarray(f.rgb.astype(np.float32) / 255.0)
        m0 = (g > 0) & f.valid_mask
        med = np.median(g[m0])
        pred = fd.predict_frame(f).depth
        mp = m0 & (pred > 0)
        priors = {"sensor x1.5/0.7 (simulated)": np.where(g < med, g * 1.5, g * 0.7),
                  "FastDepth (median-scaled)": pred * med / np.median(pred[mp])}
        for name, prior in priors.items():
            m = m0 & (prior > 0)
            prior = np.where(m, prior, 0).astype(np.float32)
            r = MV.sweep_depth(ref, ims, jnp.asarray(T), jnp.asarray(prior), jnp.asarray(m), f.camera,
                               n_hyp=cfg.mvs_hypotheses, s_max=cfg.mvs_range)
            fixed, _ = MV.corrected_prior(jnp.asarray(prior), jnp.asarray(m), r, sigma=cfg.mvs_sigma * f.camera.width)
            r, fixed = jax.device_get((r, fixed))
            c = r.confident & m
            e = np.abs(r.depth - g) / np.where(m, g, 1.0)
            print(f"| {i} | {name} | {c.sum() / max(m.sum(), 1):.3f} | {np.median(e[c]) if c.any() else float('nan'):.3f} "
                  f"| {(e[c] < 0.1).mean() if c.any() else float('nan'):.3f} | {absrel(prior, g, m):.3f} "
                  f"| {absrel(fixed, g, m):.3f} |")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
