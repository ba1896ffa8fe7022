"""Study of the tracker's motion bias on a map built at ground-truth poses (issue 8).

    python -m experiments.tracking_bias track  --frames 40 [--set KEY=VALUE ...] [--out F.json]
    python -m experiments.tracking_bias objective --frames 40 [--set ...] [--out F.json]

Both run the SLAM with ``oracle_poses`` (a study tool: every tracked pose is replaced by the
ground truth, so the map is built at true poses and never drifts), fr3_teddy (or ``--seq``,
e.g. the synthetic room of experiments.synthetic_room, whose ground truth is exact),
320x240, sensor depth, the default configuration plus ``--set``.

``track``: each frame is still tracked first, from the constant-velocity prediction of the
true poses; per frame, the camera-centre error of the tracked pose and the *motion ratio*:
the tracked displacement from the previous (true) pose projected on the true displacement,
divided by its length (1 = the true motion; < 1 = the estimate lags).

``objective``: after the run, the tracking objective of each frame evaluated along the true
motion, ``T(a) = Exp(a log(T_t T_{t-1}^-1)) T_{t-1}`` for ``a`` in [0.5, 1.4], and its
minimiser ``a*`` (parabola through the best three samples) for variants of the objective:
the tracking loss as used (photometric, geometric, both; full and half resolution), with
masks frozen at the true pose, the mapping's depth form; and the rendered expected depth's
median ratio to the sensor depth at the true poses (is the map's geometry biased?). A
minimiser below 1 on a map built at true poses means the objective itself, not the
optimiser, places the camera short of its motion.

Results: experiments/results/tracking_gn.md. Never a SLAM result (oracle poses).
"""
from __future__ import annotations

import argparse
import functools
import json
import sys

import numpy as np


def _setup(frames: int, sets, seq_name: str = "fr3_teddy"):
    from experiments.tum import DEFAULT_CONFIG, _parse_set
    from udgs_jax.data.dataset import open_dataset
    from udgs_jax.slam.config import load_config

    ov = _parse_set(sets)
    ov.update(oracle_poses=True, progress=False)
    cfg = load_config(DEFAULT_CONFIG, ov)
    return cfg, open_dataset(seq_name, None, max_frames=frames, scale=0.5)


def _centre(T) -> np.ndarray:
    T = np.asarray(T, np.float64)
    return -T[:3, :3].T @ T[:3, 3]


def study_track(frames: int, sets, seq_name: str = "fr3_teddy") -> dict:
    from udgs_jax.slam import run
    from udgs_jax.slam import session as S

    cfg, seq = _setup(frames, sets, seq_name)
    rec = []
    oracle = S._oracle_pose

    def recording(state, info, host, frame, cam, T_prev):
        T_track = np.asarray(info.pose, np.float64)
        out = oracle(state, info, host, frame, cam, T_prev)
        if frame.pose_c2w is not None and host.oracle_M is not None:
            rec.append((T_track, np.asarray(out[1].pose, np.float64), np.asarray(T_prev, np.float64)))
        return out

    S._oracle_pose = recording
    try:
        run(seq, cfg.replace(final_refine_iters=0))
    finally:
        S._oracle_pose = oracle
    errs, ratios = [], []
    for T_track, T_true, T_prev in rec[1:]:
        c_true, c_track, c_prev = _centre(T_true), _centre(T_track), _centre(T_prev)
        d = c_true - c_prev
        errs.append(np.linalg.norm(c_track - c_true))
        if np.linalg.norm(d) > 5e-3:  # frames that move at least 5 mm
            ratios.append((c_track - c_prev) @ d / (d @ d))
    errs = np.asarray(errs)
    return {"frames": len(errs), "err_rms_cm": 100 * float(np.sqrt(np.mean(errs ** 2))),
            "err_median_cm": 100 * float(np.median(errs)), "motion_ratio_median": float(np.median(ratios)),
            "motion_ratio_mean": float(np.mean(ratios)), "frames_in_ratio": len(ratios)}


def study_objective(frames: int, sets, seq_name: str = "fr3_teddy") -> dict:
    import jax
    import jax.numpy as jnp

    from udgs_jax.gaussians import activate
    from udgs_jax.geometry import se3_exp, se3_log
    from udgs_jax.slam import prepare_frame, run
    from udgs_jax.slam.losses import rgb_gradient_mask
    from udgs_jax.slam.tracking import block_camera, downsample
    from udgs_jax.splatting import render

    cfg, seq = _setup(frames, sets, seq_name)
    res = run(seq, cfg.replace(final_refine_iters=0))
    gs = activate(res.gmap)
    cam = res.camera
    Ts = [np.linalg.inv(p) for p in res.poses_c2w]

    @functools.partial(jax.jit, static_argnums=(1,))
    def terms(T, f, fd, amask):
        c, fr = block_camera(cam, f), downsample(fd, f)
        am = amask if f == 1 else downsample(fd.replace(rgb_valid=amask), f).rgb_valid
        out = render(*gs, c, T)
        a = out.alpha
        rgbm = rgb_gradient_mask(fr.rgb, fr.rgb_valid, cfg.rgb_grad_mult)
        l1 = jnp.abs(out.color - fr.rgb).sum(-1) / 3.0
        de = jnp.abs(out.depth / jnp.maximum(a, 1e-6) - fr.depth)
        dm = fr.depth_valid & (a > cfg.track_alpha_depth)
        mean = lambda x, m: jnp.sum(x * m) / jnp.maximum(jnp.sum(m), 1)  # noqa: E731
        lam = cfg.lambda_color
        pho, geo = mean(l1 * a, rgbm), mean(de, dm)
        return jnp.stack([lam * pho + (1 - lam) * geo, pho, geo, mean(l1, rgbm & am), mean(de, fr.depth_valid & am),
                          mean(jnp.abs(out.depth - a * fr.depth), fr.depth_valid)])

    names = ["loss", "photometric", "geometric", "photometric_frozen_mask", "geometric_frozen_mask",
             "geometric_mapping_form"]
    alphas = np.linspace(0.5, 1.4, 19)
    h = alphas[1] - alphas[0]
    rows, depth_ratio = [], []
    for t in range(3, len(Ts)):
        frame = seq[t]
        if frame.depth is None:
            continue
        fd = prepare_frame(frame, frame.depth, cfg, allow_missing=True)
        if not bool(np.asarray(fd.depth_valid).any()):
            continue
        o = render(*gs, cam, jnp.asarray(Ts[t], jnp.float32))
        a = np.asarray(o.alpha)
        m = (a > 0.95) & np.asarray(fd.depth_valid)
        depth_ratio.append(float(np.median((np.asarray(o.depth) / np.maximum(a, 1e-6))[m] / np.asarray(fd.depth)[m])))
        amask = jnp.asarray(a > 0.95)
        d = np.asarray(se3_log(jnp.asarray(Ts[t] @ np.linalg.inv(Ts[t - 1]), jnp.float32)))
        row = []
        for f in (1, 2):
            L = np.array([np.asarray(terms(jnp.asarray(np.asarray(se3_exp(jnp.asarray(s * d))) @ Ts[t - 1], jnp.float32),
                                           f, fd, amask)) for s in alphas])
            for y in L.T:
                i = int(np.argmin(y))
                den = y[i - 1] - 2 * y[i] + y[i + 1] if 0 < i < len(y) - 1 else 0.0
                row.append(alphas[i] + (0.5 * h * (y[i - 1] - y[i + 1]) / den if den > 0 else 0.0))
        rows.append(row)
    rows = np.asarray(rows)
    out = {f"{res_name}_{n}": float(np.median(rows[:, k + 6 * j])) for j, res_name in enumerate(("full", "half"))
           for k, n in enumerate(names)}
    out.update(frames=len(rows), depth_ratio_median=float(np.median(depth_ratio)),
               depth_ratio_range=[float(np.min(depth_ratio)), float(np.max(depth_ratio))])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.tracking_bias", description=__doc__.split("\n")[0])
    p.add_argument("what", choices=["track", "objective"])
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--seq", default="fr3_teddy", help="sequence (short name or path, e.g. an experiments.synthetic_room folder)")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    r = (study_track if args.what == "track" else study_objective)(args.frames, args.set, args.seq)
    r["command"] = "python -m experiments.tracking_bias " + " ".join(sys.argv[1:] if argv is None else argv)
    print(json.dumps(r))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(r, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
