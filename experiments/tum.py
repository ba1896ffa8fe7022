"""Run UDGS-SLAM on a TUM RGB-D sequence and evaluate it.

    python -m experiments.tum --seq fr3_teddy [--data DIR] [--depth sensor|fastdepth|unidepth:PATH]
        [--no-filter] [--config FILE] [--max-frames N] [--stride S] [--scale F] [--out DIR] [--seed N]
        [--set key=value ...] [--help-config] [--checkpoint-every N] [--resume DIR]

Outputs in --out: trajectory.txt (TUM format, every frame that has a pose), tracking.txt
(every frame: timestamp and tracking state ok / lost / relocalised; lost frames have no
pose in trajectory.txt), frames.jsonl (one JSON object per frame: tracking state, keyframe,
iterations, losses, the prior's alignment scale and reliability, per-phase times),
keyframes.txt, metrics.json (ATE SE(3)/Sim(3) on keyframes and on
all posed frames, with the counts; PSNR/SSIM/LPIPS on every 5th non-keyframe, fps, wall
time, counts, peak memory, config), map.ply (3DGS layout), render_*.png (input | render |
depth) and trajectory.png. Every output is written to a temporary file and renamed: a
failed write (disk full) leaves no half-written file.

With --checkpoint-every N the whole run state is saved to --out/checkpoint.npz after every
N-th frame and after the last (atomically); --resume DIR continues the run saved in DIR
(same sequence and options; its outputs go to DIR unless --out says otherwise) and gives
the same trajectory and map as the uninterrupted run.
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


def trajectory_metrics(result, gt) -> dict:
    """ATE (SE(3) and Sim(3); all frames, keyframes, and the poses as tracked), Sim(3)
    scale, and RPE over 1 frame and 1 second with the 1-frame RPE ratio (translation RPE /
    RMS true per-frame motion, as ../shared/peers/ate.py reports for the peers)."""
    from udgs_jax.data.trajectory import Trajectory
    from udgs_jax.eval import associate_trajectories, ate, rpe

    m: dict = {}
    posed = result.posed
    # frames whose tracking was lost have no pose: the ATE is over the posed frames
    m.update(frames_posed=int(posed.sum()), frames_lost=int((~posed).sum()))
    est = Trajectory(result.timestamps[posed], result.poses_c2w[posed])
    kf = result.kf_frames
    est_kf = Trajectory(result.timestamps[kf], result.poses_c2w[kf])
    # 'tracked': the poses as the tracker returned them, before mapping and the closing
    # bundle adjustment refined them, so that the tracker's own lag (its scale) is seen apart
    tracked = np.asarray(result.tracked_c2w)
    tposed = posed & np.isfinite(tracked).all(axis=(1, 2))
    est_t = Trajectory(result.timestamps[tposed], tracked[tposed])
    for name, tr in (("all", est), ("keyframes", est_kf), ("tracked", est_t)):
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
    try:
        ie, ig = associate_trajectories(est, gt, 0.02)
        dt = float(np.median(np.diff(est.timestamps))) if len(est) > 1 else 1.0
        r1 = rpe(est, gt, delta=1, max_diff=0.02)
        step = np.sqrt(np.mean(np.sum(np.diff(gt.positions[ig], axis=0) ** 2, axis=1)))
        m.update(rpe_1frame_trans_cm=100 * r1.trans_rmse, rpe_1frame_rot_deg=r1.rot_rmse,
                 rpe_ratio_1frame=r1.trans_rmse / max(step, 1e-12), gt_motion_per_frame_cm=100 * step)
        m["rpe_ratio_1frame_tracked"] = rpe(est_t, gt, delta=1, max_diff=0.02).trans_rmse / max(step, 1e-12)
        d1s = max(1, int(round(1.0 / max(dt, 1e-6))))
        if len(ie) > d1s:
            rs = rpe(est, gt, delta=d1s, max_diff=0.02)
            m.update(rpe_1s_trans_cm=100 * rs.trans_rmse, rpe_1s_rot_deg=rs.rot_rmse, rpe_1s_frames=d1s)
    except Exception as e:
        m["rpe_error"] = str(e)
    return m


def _save_row(path: Path, rgb: np.ndarray, o) -> None:
    import cv2

    from udgs_jax.atomic import atomic_path

    img = np.clip(np.asarray(o.color), 0, 1)
    a = np.asarray(o.alpha)
    d = np.where(a > 0.5, np.asarray(o.depth) / np.maximum(a, 1e-6), 0)
    row = np.concatenate([rgb, (img * 255).astype(np.uint8), _depth_colormap(d)], 1)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), row[..., ::-1]):
            raise OSError(f"{path}: cv2.imwrite failed")


def render_metrics(result, seq, out: Path, every: int = 5, max_png: int = 8, worst: int = 3) -> tuple[dict, list]:
    """The rendering protocol (README, "Evaluation protocol").

    After the run, the final map is rendered (with the frame's rolling shutter where the map
    models it: ``SlamResult.render_frame``) at the estimated pose of every ``every``-th
    frame that is not a keyframe (MonoGS's protocol: views the map was not fitted to) and
    at every keyframe (at its mapping-refined pose: views it was fitted to), PSNR over the
    pixels with a valid input colour, SSIM, LPIPS. Map error and pose error are seen apart:
    a low keyframe PSNR is a map that underfits, a gap between keyframes and the other
    frames is pose error or overfitting. Writes ``render_XXXX.png`` (input | render |
    depth) for the first ``max_png`` evaluated frames and ``worst_N_XXXX.png`` for the
    ``worst`` lowest-PSNR non-keyframes. Returns ``(summary, per_frame)``.
    """
    from udgs_jax.eval import default_lpips, psnr, ssim

    lp = default_lpips()
    kfs = set(result.kf_frames)
    posed = result.posed
    jobs = [(i, "frame") for i in range(0, len(result.timestamps), every) if i not in kfs and posed[i]]
    jobs += [(i, "keyframe") for i in result.kf_frames]
    per_frame, renders = [], {}
    n_png = 0
    for i, kind in jobs:
        fr = seq[i]
        o = result.render_frame(i)
        img = np.clip(np.asarray(o.color), 0, 1)
        ref = fr.rgb.astype(np.float32) / 255.0
        e = {"frame": i, "timestamp": float(result.timestamps[i]), "kind": kind,
             "psnr": float(psnr(img, ref, fr.valid_mask)), "ssim": float(ssim(img, ref)),
             "lpips": lp(img, ref), "alpha_mean": float(np.asarray(o.alpha).mean())}
        per_frame.append(e)
        if kind == "frame" and n_png < max_png:
            _save_row(out / f"render_{i:04d}.png", fr.rgb, o)
            n_png += 1
    nonkf = sorted((e for e in per_frame if e["kind"] == "frame"), key=lambda e: e["psnr"])
    for rank, e in enumerate(nonkf[:worst]):
        _save_row(out / f"worst_{rank + 1}_{e['frame']:04d}.png", seq[e["frame"]].rgb, result.render_frame(e["frame"]))
    m: dict = {}
    for suffix, kind in (("", "frame"), ("_kf", "keyframe")):
        es = [e for e in per_frame if e["kind"] == kind]
        m[f"render_eval_frames{suffix}"] = len(es)
        for k in ("psnr", "ssim", "lpips"):
            v = [e[k] for e in es if e[k] is not None]
            m[f"{k}{suffix}"] = float(np.mean(v)) if v else None
    m["worst_frames"] = [e["frame"] for e in nonkf[:worst]]
    # the readout the evaluation renders modelled (0: each frame rendered at one pose)
    m["render_rolling_shutter"] = 0.0 if result.config is None else result.config.map_readout
    if m["lpips"] is None:
        m["lpips_note"] = lp.reason
    return m, per_frame


def plot_trajectory(result, seq, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from udgs_jax.data.trajectory import Trajectory
    from udgs_jax.eval import associate_trajectories, ate

    from udgs_jax.atomic import atomic_path

    gt = seq.gt_trajectory
    est = Trajectory(result.timestamps[result.posed], result.poses_c2w[result.posed])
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
    fig.suptitle(f"{seq.name}: ATE Sim(3) {100 * r.rmse:.2f} cm" + (
        f" ({len(est)} of {len(result.timestamps)} frames posed)" if len(est) < len(result.timestamps) else ""))
    fig.tight_layout()
    with atomic_path(out / "trajectory.png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def evaluate(result, seq, out: Path, every: int = 5, max_png: int = 8) -> dict:
    """Trajectory and rendering metrics of a SLAM result against the sequence; writes
    ``render_metrics.json`` (per evaluated frame), renders and ``trajectory.png``."""
    m: dict = {}
    gt = seq.gt_trajectory
    has_gt = gt is not None and len(gt) > 0
    if has_gt:
        m.update(trajectory_metrics(result, gt))
    summary, per_frame = render_metrics(result, seq, out, every, max_png)
    m.update(summary)
    write_json(out / "render_metrics.json", {
        "protocol": "final map rendered at the estimated pose of every %d-th non-keyframe (frames with a pose) and "
        "at every keyframe (refined pose); PSNR on valid pixels, SSIM 11x11 sigma 1.5, LPIPS AlexNet v0.1" % every,
        "frames": per_frame})
    if has_gt:
        try:
            plot_trajectory(result, seq, out)
        except OSError:
            raise
        except Exception as e:  # plotting is a convenience
            logging.warning("trajectory.png not written: %s", e)
    return m


def write_json(path: Path, obj) -> None:
    """``obj`` as indented JSON, atomically (temporary file, then rename)."""
    from udgs_jax.atomic import write_text

    write_text(path, json.dumps(obj, indent=1, default=float))


def write_outputs(res, out: Path) -> int:
    """trajectory.txt (posed frames), tracking.txt (every frame), frames.jsonl (every
    frame's info dict, :func:`udgs_jax.slam.step`'s, one JSON object a line), keyframes.txt,
    map.ply, each atomically. Returns the number of Gaussians written."""
    from udgs_jax import gaussians as G
    from udgs_jax.atomic import atomic_path, write_text
    from udgs_jax.data.trajectory import Trajectory, write_tum_trajectory

    posed = res.posed
    with atomic_path(out / "trajectory.txt") as tmp:
        write_tum_trajectory(tmp, Trajectory(res.timestamps[posed], res.poses_c2w[posed]))
    lines = ["# timestamp tracking_state (ok | lost: no pose, not in trajectory.txt | relocalised)"]
    lines += [f"{t:.6f} {s}" for t, s in zip(res.timestamps, res.tracking)]
    write_text(out / "tracking.txt", "\n".join(lines) + "\n")
    write_text(out / "frames.jsonl", "".join(json.dumps(info, default=float) + "\n" for info in res.frame_info))
    kf = res.kf_frames
    with atomic_path(out / "keyframes.txt") as tmp:
        write_tum_trajectory(tmp, Trajectory(res.timestamps[kf], res.poses_c2w[kf]))
    with atomic_path(out / "map.ply") as tmp:
        return G.save_ply(tmp, res.gmap)


def _resume_session(path: Path, seq, cfg):
    """The session saved in ``path``, checked against this command's frames and config."""
    from udgs_jax.slam.checkpoint import CheckpointError, load_checkpoint

    ss = load_checkpoint(path)
    n = ss.n_frames
    if n > len(seq):
        raise CheckpointError(f"{path}: the checkpoint has {n} frames, the sequence only {len(seq)}")
    if not np.array_equal(np.asarray(ss.host.timestamps), np.asarray(seq.timestamps[:n])):
        raise CheckpointError(f"{path}: its first {n} frames are not this command's (another sequence, --stride "
                              "or --max-frames?)")
    mine, theirs = cfg.to_dict(), ss.config.to_dict()
    diff = [f"{k} (checkpoint {theirs[k]!r}, now {mine[k]!r})" for k in mine if k != "progress" and mine[k] != theirs[k]]
    if diff:
        raise CheckpointError(f"{path}: the config differs from the checkpoint's: " + ", ".join(diff[:6])
                              + "; resume with the options that started the run")
    if ss.camera != seq.camera:
        raise CheckpointError(f"{path}: camera {ss.camera} differs from the sequence's {seq.camera} (--scale?)")
    return ss.replace(config=ss.config.replace(progress=cfg.progress))


def run_config(config, overrides: dict, depth: str, monocular: str = "auto"):
    """``(SlamConfig, monocular)`` of a run: ``config`` (None: the default YAML), then the
    monocular overlay where ``monocular`` is "on", or "auto" and ``depth`` is a network's,
    then ``overrides``. The one place experiments.tum and experiments.bench_slam load it."""
    from udgs_jax.slam.config import is_monocular_source, load_config

    mono = monocular == "on" or (monocular == "auto" and is_monocular_source(depth))
    return load_config(config or DEFAULT_CONFIG, overrides, monocular=mono), mono


def camera_settings(cfg, seq, overrides: dict):
    """The config with what the dataset knows of its camera: the RGB rolling-shutter readout
    (``TumSequence.rolling_shutter``) becomes ``track_rolling_shutter`` unless ``--set`` gives
    that key (GN tracking only); a config that holds 0 is taken for 'not said' (the default
    YAML lists every key)."""
    rs = float(getattr(seq, "rolling_shutter", 0.0))
    if "track_rolling_shutter" in overrides or cfg.track_rolling_shutter != 0 or rs == 0 or cfg.track_method != "gn":
        return cfg  # (Adam tracking, e.g. the monocular overlay's, has no shutter model)
    logging.info("rolling shutter: tracking models a readout of %.2f frame intervals (the %s camera; "
                 "--set track_rolling_shutter=0 turns it off)", rs, getattr(seq, "name", "dataset's"))
    return cfg.replace(track_rolling_shutter=rs)


# The pixel-sized settings of the default configuration were measured at 320x240. A wider
# image (--scale 1.0: 640x480) gets them scaled by f = width / 320 (a power of two >= 2):
# tracking renders at the same pixel count (track_scale / f) and seeding cells are f times
# as large in pixels, so the map has about as many Gaussians per surface as at 320x240
# (experiments/results/speed.md: fr3_teddy at 640x480 0.44 -> 0.66 FPS, ATE 0.63 -> 0.57 cm).
RESOLUTION_KEYS = ("track_scale", "insert_cell_max", "insert_cell_min")
BASE_WIDTH = 320


def resolution_settings(cfg, camera, overrides: dict):
    """The config with its pixel-sized settings scaled to ``camera``'s width (above): only
    where each still holds the default value and ``--set`` does not name it; logged."""
    from udgs_jax.slam import SlamConfig

    f = camera.width // BASE_WIDTH
    if f < 2 or f & (f - 1) or camera.width % BASE_WIDTH:
        return cfg
    base = SlamConfig()
    todo = {k: getattr(cfg, k) for k in RESOLUTION_KEYS if k not in overrides and getattr(cfg, k) == getattr(base, k)}
    new = {k: (v / f if k == "track_scale" else int(v * f)) for k, v in todo.items()}
    if new.get("track_scale", cfg.track_scale) < 1.0 / 8 or not new:
        return cfg
    logging.info("%dx%d images: %s (the defaults' pixel sizes were measured at %d wide; --set any of them to "
                 "choose it)", camera.width, camera.height, ", ".join(f"{k} {todo[k]} -> {v}" for k, v in new.items()),
                 BASE_WIDTH)
    return cfg.replace(**new)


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
    p.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="save the run state to OUT/checkpoint.npz after every N-th frame and the last (0 = never)")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run saved in DIR/checkpoint.npz (outputs to DIR unless --out is given)")
    p.add_argument("--monocular", choices=["auto", "on", "off"], default="auto",
                   help="the monocular overlay (udgs_jax.slam.config.MONOCULAR) over --config, before --set: "
                   "auto = on for every depth source but the sensor")
    p.add_argument("--compile-cache", default=None, metavar="DIR|off",
                   help="JAX's persistent compilation cache (udgs_jax.compile_cache): later runs skip most of "
                   "the 20-30 s of compilation (default $UDGS_JAX_COMPILE_CACHE, else ~/.cache/udgs_jax/jax)")
    from udgs_jax.viz import add_viewer_args, viewer_from_args

    add_viewer_args(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("jax").setLevel(logging.WARNING)
    from udgs_jax.compile_cache import enable as enable_compile_cache

    enable_compile_cache(args.compile_cache)

    from udgs_jax.slam.config import MONOCULAR, describe

    if args.help_config:
        print(describe())
        return 0
    from udgs_jax.data.tum import DataError, resolve_sequence
    from udgs_jax.data.dataset import open_dataset  # TUM, or a Replica scene (room0, ...) by its layout
    from udgs_jax.depth import make_depth_source
    from udgs_jax.slam import SlamError, run
    from udgs_jax.slam.checkpoint import save_checkpoint

    overrides = _parse_set(args.set)
    if args.no_filter:
        overrides["depth_filter"] = False
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.no_progress:
        overrides["progress"] = False
    try:
        cfg, mono = run_config(args.config, overrides, args.depth, args.monocular)
        if mono:
            logging.info("monocular overlay (depth %s): %s", args.depth, MONOCULAR)
    except (ValueError, OSError) as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    try:
        seq = open_dataset(args.seq, args.data, stride=args.stride, max_frames=args.max_frames, scale=args.scale)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = resolution_settings(camera_settings(cfg, seq, overrides), seq.camera, overrides)
    depth_name = args.depth
    out = Path(args.out or args.resume or REPO / "experiments" / "out" / f"{args.seq}_{depth_name.split(':')[0]}")
    out.mkdir(parents=True, exist_ok=True)
    session = None
    if args.resume:
        try:
            session = _resume_session(Path(args.resume), seq, cfg)
        except SlamError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        logging.info("resuming %s after frame %d of %d", args.resume, session.n_frames, len(seq))
    start = 0 if session is None else session.n_frames
    frames = (seq[i] for i in range(start, len(seq)))
    every = max(int(args.checkpoint_every), 0)

    def checkpoint(ss):
        if every and (ss.n_frames % every == 0 or ss.n_frames == len(seq)):
            save_checkpoint(out, ss)

    depth_fn = None
    if depth_name != "sensor":
        src = make_depth_source(depth_name, cache_dir=REPO / ".cache" / "depth", sequence_key=f"{seq.name}_s{args.scale}")
        depth_fn = lambda fr: src.predict_frame(fr).depth
    viewer = viewer_from_args(args, seq.name)  # --rerun / --rerun-save: the live view
    t0 = time.perf_counter()
    try:
        res = run(frames, cfg, depth_fn, total=len(seq) - start, on_view=viewer.on_view if viewer else None,
                  session=session, on_session=checkpoint if every else None)
    except (SlamError, DataError) as e:
        print(f"error: {e}", file=sys.stderr)
        if every and (out / "checkpoint.npz").is_file():
            print(f"the run up to the last checkpoint is in {out / 'checkpoint.npz'} (--resume {out})", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. disk full while writing a checkpoint: the previous one is intact
        print(f"error: {e}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    if viewer:
        viewer.finish(res)

    try:
        n_ply = write_outputs(res, out)
        t1 = time.perf_counter()
        metrics = evaluate(res, seq, out)
        n_run = len(res.timestamps) - start
        metrics.update({
            "sequence": seq.name, "frames": len(res.timestamps), "resolution": [res.camera.width, res.camera.height],
            "depth": depth_name, "filter": cfg.depth_filter, "fps": n_run / wall, "wall_s": wall,
            "eval_s": time.perf_counter() - t1, "keyframes": len(res.kf_frames), "gaussians": n_ply,
            "tracking": {s: res.tracking.count(s) for s in ("ok", "relocalised", "lost")},
            "diverged_frames": res.diverged, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "stats": res.stats, "config": cfg.to_dict(), "monocular": {"on": mono, "overlay": MONOCULAR if mono else {}},
            "resumed_after_frame": start if session is not None else None,
            "command": "python -m experiments.tum " + " ".join(sys.argv[1:] if argv is None else argv),
        })
        write_json(out / "metrics.json", metrics)
    except OSError as e:  # disk full: every output is whole or absent, never half-written
        print(f"error: writing the outputs to {out} failed: {e}", file=sys.stderr)
        if every:
            print(f"the finished run is in {out / 'checkpoint.npz'}: --resume {out} writes the outputs again",
                  file=sys.stderr)
        return 1
    keys = ["ate_sim3_all_cm", "ate_se3_all_cm", "sim3_scale_all", "rpe_ratio_1frame", "psnr", "ssim", "lpips",
            "psnr_kf", "ssim_kf", "lpips_kf", "fps", "keyframes", "gaussians"]
    print(json.dumps({k: metrics.get(k) for k in keys}, default=float))
    print(f"outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
