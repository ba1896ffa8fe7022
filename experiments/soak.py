"""Soak run: a sequence played forward and backward (ping-pong) for many frames through the
frame-at-a-time API, with checkpoints, logging memory and map size as it goes.

    python -m experiments.soak [--seq fr3_teddy] [--scale 0.25] [--frames 2000] [--checkpoint-every 100]
        [--log-every 100] [--out experiments/out/soak] [--resume] [--set key=value ...]

The k-th frame is frame ``i(k)`` of the sequence, ``i`` going 0, 1, ..., n-1, n-2, ..., 0,
1, ... (a camera that goes back and forth over the same scene, so the map should stop
growing); its timestamp is ``k / 30`` s. Every --log-every frames a line goes to
OUT/soak_log.jsonl: frames, wall time, resident and peak memory (MB), Gaussians (active,
capacity), keyframes (and the buffer's capacity), tracking states so far, checkpoint size
and write time. --resume continues from OUT/checkpoint.npz. The closing map refinement is
not run (the point is the loop, not the final map); OUT/soak_summary.json at the end.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def pingpong(n: int, k: int) -> int:
    """Index into an n-frame sequence of the k-th frame of the forward-backward loop."""
    if n == 1:
        return 0
    p = 2 * (n - 1)
    i = k % p
    return i if i < n else p - i


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.soak", description=__doc__.split("\n")[0])
    p.add_argument("--seq", default="fr3_teddy")
    p.add_argument("--data", default=None)
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--checkpoint-every", type=int, default=100)
    p.add_argument("--log-every", type=int, default=100)
    p.add_argument("--out", default=str(REPO / "experiments" / "out" / "soak"))
    p.add_argument("--resume", action="store_true")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    from experiments.tum import DEFAULT_CONFIG, _parse_set
    from udgs_jax import gaussians as G
    from udgs_jax.data.dataset import open_dataset
    from udgs_jax.slam import load_config, start, step
    from udgs_jax.slam.checkpoint import load_checkpoint, save_checkpoint

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seq = open_dataset(args.seq, args.data, scale=args.scale)
    n = len(seq)
    cfg = load_config(DEFAULT_CONFIG, {**_parse_set(args.set), "progress": False, "final_refine_iters": 0})
    ss = load_checkpoint(out) if args.resume else start(seq.camera, cfg)
    log_path = out / "soak_log.jsonl"
    logf = open(log_path, "a" if args.resume else "w")
    t_start = time.perf_counter()
    ck_s, ck_mb = None, None
    for k in range(ss.n_frames, args.frames):
        fr = seq[pingpong(n, k)]
        ss, _ = step(ss, dataclasses.replace(fr, index=k, timestamp=k / 30.0))
        done = k + 1
        if args.checkpoint_every and done % args.checkpoint_every == 0:
            t0 = time.perf_counter()
            path = save_checkpoint(out, ss)
            ck_s, ck_mb = time.perf_counter() - t0, path.stat().st_size / 2**20
        if done % args.log_every == 0 or done == args.frames:
            h = ss.host
            row = {"frames": done, "wall_s": round(time.perf_counter() - t_start, 1), "rss_mb": round(rss_mb(), 1),
                   "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                   "gaussians": G.num_active(ss.state.gmap), "capacity": ss.state.gmap.capacity,
                   "keyframes": h.n_keyframes, "kf_capacity": ss.state.kfs.capacity,
                   "ok": h.tracking.count("ok"), "lost": h.tracking.count("lost"),
                   "relocalised": h.tracking.count("relocalised"), "checkpoint_s": ck_s, "checkpoint_mb": ck_mb,
                   "resumed": bool(args.resume)}
            logf.write(json.dumps(row) + "\n")
            logf.flush()
            print(json.dumps(row), flush=True)
    logf.close()
    summary = {"command": "python -m experiments.soak " + " ".join(sys.argv[1:] if argv is None else argv),
               "sequence": seq.name, "sequence_frames": n, "resolution": [seq.camera.width, seq.camera.height],
               "frames": ss.n_frames, "finished": ss.n_frames >= args.frames,
               "stats": {k: ss.host.tracking.count(k) for k in ("ok", "lost", "relocalised")},
               "keyframes": ss.host.n_keyframes, "gaussians": G.num_active(ss.state.gmap),
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    (out / "soak_summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
