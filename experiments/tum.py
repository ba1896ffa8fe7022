"""Run UDGS-SLAM on a TUM RGB-D sequence and evaluate it.

    python -m experiments.tum --seq fr3_teddy [--data DIR] [--depth sensor|fastdepth|unidepth:PATH]
        [--no-filter] [--config FILE] [--max-frames N] [--stride S] [--scale F] [--out DIR] [--seed N]
        [--set key=value ...] [--help-config]

Outputs in --out: trajectory.txt (TUM format, every frame), keyframes.txt, metrics.json
(ATE SE(3)/Sim(3) on keyframes and all frames, PSNR/SSIM/LPIPS on every 5th non-keyframe,
fps, wall time, counts, peak memory, config), map.ply (3DGS layout), render_*.png (input |
render | depth) and trajectory.png.
"""
from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO / "experiments" / "configs" / "default.yaml"


def _parse_set(items):
    import yaml

    out = {}
    for it in items or []:
        k, _, v = it.partition("=")
        out[k.strip()] = yaml.safe_load(v)
    return out


def _depth_colormap(d: np.ndarray) -> np.ndarray:
    import cv2

    v = d[d > 0]
    lo, hi = (np.percentile(v, 2), np.percentile(v, 98)) if v.size else (0.0, 1.0)
    x = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    img[d <= 0] = 0
    return img


def evaluate(result, seq, out: Path, every: int = 5, max_png: int = 8) -> dict:
    """Trajectory and rendering metrics of a SLAM result against the sequence."""
    import cv2

    from udgs_jax.data.trajectory import Trajectory
    from udgs_jax.eval import ate, default_lpips, psnr, ssim

    m: dict = {}
    gt = seq.gt_trajectory
    est = Trajectory(result.timestamps, result.poses_c2w)
    kf = result.kf_frames
    est_kf = Trajectory(result.timestamps[kf], result.poses_c2w[kf])
    if gt is not None and len(gt):
        for name, tr in (("all", est), ("keyframes", est_kf)):
            for al in ("se3", "sim3"):
                try:
                    r = ate(tr, gt, align=al, max_diff=0.02)
                    m[f"ate_{al}_{name}_cm"] = 100 * r.rmse
                    m[f"ate_{al}_{name}_pairs"] = r.num_pairs
                    if al == "sim3":
                        m[f"sim3_scale_{name}"] = r.scale
                except Exception as e:  # too few pairs
                    m[f"ate_{al}_{name}_cm"] = None
                    m[f"ate_{al}_{name}_error"] = str(e)
    lp = default_lpips()
    kfs = set(kf)
    eval_idx = [i for i in range(0, len(seq), every) if i not in kfs]
    ps, ss, ls = [], [], []
    for n, i in enumerate(eval_idx):
        fr = seq[i]
        o = result.render(result.poses_c2w[i])
        img = np.clip(np.asarray(o.color), 0, 1)
        ref = fr.rgb.astype(np.float32) / 255.0
        mask = fr.valid_mask
        ps.append(float(psnr(img, ref, mask)))
        ss.append(float(ssim(img, ref)))
        l = lp(img, ref)
        if l is not None:
            ls.append(l)
        if n < max_png:
            a = np.asarray(o.alpha)
            d = np.where(a > 0.5, np.asarray(o.depth) / np.maximum(a, 1e-6), 0)
            row = np.concatenate([fr.rgb, (img * 255).astype(np.uint8), _depth_colormap(d)], 1)
            cv2.imwrite(str(out / f"render_{i:04d}.png"), row[..., ::-1])
    m["render_eval_frames"] = len(eval_idx)
    m["psnr"] = float(np.mean(ps)) if ps else None
    m["ssim"] = float(np.mean(ss)) if ss else None
    m["lpips"] = float(np.mean(ls)) if ls else None
    if not ls:
        m["lpips_note"] = lp.reason
    if gt is not None and len(gt):
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            from udgs_jax.eval import associate_trajectories

            r = ate(est, gt, align="sim3", max_diff=0.02)
            ie, ig = associate_trajectories(est, gt, 0.02)
            pe = r.alignment.apply_points(est.positions[ie])
            pg = gt.positions[ig]
            fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
            for a_, (x, y) in zip(ax, ((0, 1), (0, 2))):
                a_.plot(pg[:, x], pg[:, y], "k-", label="ground truth")
                a_.plot(pe[:, x], pe[:, y], "r-", label="estimate (Sim(3) aligned)")
                a_.set_xlabel("xyz"[x] + " [m]")
                a_.set_ylabel("xyz"[y] + " [m]")
                a_.axis("equal")
            ax[0].legend()
            fig.suptitle(f"{seq.name}: ATE Sim(3) {100 * r.rmse:.2f} cm")
            fig.tight_layout()
            fig.savefig(out / "trajectory.png", dpi=100)
            plt.close(fig)
        except Exception as e:  # plotting is a convenience
            logging.warning("trajectory.png not written: %s", e)
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.tum", description=__doc__.split("\n")[0])
    p.add_argument("--seq", default="fr3_teddy", help="short name (fr1_desk, fr3_teddy, ...), TUM folder name or path")
    p.add_argument("--data", default=None, help="folder holding TUM sequence folders")
    p.add_argument("--depth", default="sensor", help="sensor | fastdepth | unidepth:PATH.onnx")
    p.add_argument("--no-filter", action="store_true", help="disable the IQR depth filter")
    p.add_argument("--config", default=None, help=f"YAML config (default {DEFAULT_CONFIG.relative_to(REPO)})")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override config keys")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--scale", type=float, default=0.5, help="image scale (0.5 -> 320x240)")
    p.add_argument("--out", default=None, help="output folder (default experiments/out/<seq>_<depth>)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--help-config", action="store_true", help="list every config key and exit")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("jax").setLevel(logging.WARNING)

    from udgs_jax.slam.config import describe, load_config

    if args.help_config:
        print(describe())
        return 0
    from udgs_jax.data.tum import DataError, open_sequence, resolve_sequence
    from udgs_jax.data.trajectory import Trajectory, write_tum_trajectory
    from udgs_jax.depth import make_depth_source
    from udgs_jax import gaussians as G
    from udgs_jax.slam import SlamError, run

    overrides = _parse_set(args.set)
    if args.no_filter:
        overrides["depth_filter"] = False
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.no_progress:
        overrides["progress"] = False
    try:
        cfg = load_config(args.config or DEFAULT_CONFIG, overrides)
    except (ValueError, OSError) as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    try:
        seq = open_sequence(args.seq, args.data, stride=args.stride, max_frames=args.max_frames, scale=args.scale)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    depth_name = args.depth
    out = Path(args.out or REPO / "experiments" / "out" / f"{args.seq}_{depth_name.split(':')[0]}")
    out.mkdir(parents=True, exist_ok=True)
    depth_fn = None
    if depth_name != "sensor":
        src = make_depth_source(depth_name, cache_dir=REPO / ".cache" / "depth", sequence_key=f"{seq.name}_s{args.scale}")
        depth_fn = lambda fr: src.predict_frame(fr).depth
    t0 = time.perf_counter()
    try:
        res = run(seq, cfg, depth_fn)
    except (SlamError, DataError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0

    write_tum_trajectory(out / "trajectory.txt", Trajectory(res.timestamps, res.poses_c2w))
    kf = res.kf_frames
    write_tum_trajectory(out / "keyframes.txt", Trajectory(res.timestamps[kf], res.poses_c2w[kf]))
    n_ply = G.save_ply(out / "map.ply", res.gmap)
    t1 = time.perf_counter()
    metrics = evaluate(res, seq, out)
    metrics.update({
        "sequence": seq.name, "frames": len(res.timestamps), "resolution": [res.camera.width, res.camera.height],
        "depth": depth_name, "filter": cfg.depth_filter, "fps": len(res.timestamps) / wall, "wall_s": wall,
        "eval_s": time.perf_counter() - t1, "keyframes": len(kf), "gaussians": n_ply,
        "diverged_frames": res.diverged, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "stats": res.stats, "config": cfg.to_dict(),
        "command": "python -m experiments.tum " + " ".join(sys.argv[1:] if argv is None else argv),
    })
    with open(out / "metrics.json", "w") as f:
        json.dump(metrics, f, indent=1, default=float)
    keys = ["ate_sim3_keyframes_cm", "ate_se3_keyframes_cm", "ate_sim3_all_cm", "ate_se3_all_cm", "psnr", "ssim", "lpips", "fps", "keyframes", "gaussians"]
    print(json.dumps({k: metrics.get(k) for k in keys}, default=float))
    print(f"outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
