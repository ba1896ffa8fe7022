"""A depth source against TUM sensor depth, before and after the IQR filter.

    python -m experiments.depth_eval --seq fr3_teddy --depth fastdepth [--stride 2] [--json OUT]

Metrics are computed per frame over the pixels where both the prediction and the sensor
have depth (and the undistortion mask is valid), then averaged over frames:
AbsRel, RMSE (m), delta < 1.25, median scale ratio sensor / prediction. After the filter:
AbsRel over the retained pixels and the fraction of pixels retained. The filter sees only
the prediction (as in SLAM), never the sensor depth. Splitting scale from shape error:
``absrel_aligned`` / ``delta1_aligned`` are AbsRel / delta < 1.25 after multiplying each
frame's prediction by its own median scale; ``scale_spread`` is the standard deviation over
frames of log(per-frame median scale) (a per-sequence constant scale error gives 0).

``--depth sim:...`` is the simulated prior (sensor depth degraded, udgs_jax/depth/simulate.py):
its rows are marked "simulated", never a network's result.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from udgs_jax.data.tum import SEQUENCES, open_sequence, resolve_sequence
from udgs_jax.depth import iqr as iqr_mod
from udgs_jax.depth.iqr import iqr_filter
from udgs_jax.depth.networks import make_depth_source

MAX_SENSOR_DEPTH = 10.0  # metres; Kinect readings beyond are unreliable


def default_cache_dir() -> Path:
    return Path(os.environ.get("UDGS_CACHE", Path.home() / ".cache" / "udgs_jax")) / "depth"


def frame_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> dict:
    """AbsRel, RMSE, delta1, scale of ``pred`` vs ``gt`` (float [H, W]) over ``mask``."""
    p, g = pred[mask].astype(np.float64), gt[mask].astype(np.float64)
    if p.size == 0:
        return {k: np.nan for k in ("absrel", "rmse", "delta1", "scale", "absrel_aligned", "delta1_aligned")}
    ratio = np.maximum(p / g, g / p)
    scale = float(np.median(g / p))
    pa = p * scale  # the frame's own median scale removed: what is left is shape error
    ratio_a = np.maximum(pa / g, g / pa)
    return {
        "absrel": float(np.mean(np.abs(p - g) / g)),
        "rmse": float(np.sqrt(np.mean((p - g) ** 2))),
        "delta1": float(np.mean(ratio < 1.25)),
        "scale": scale,
        "absrel_aligned": float(np.mean(np.abs(pa - g) / g)),
        "delta1_aligned": float(np.mean(ratio_a < 1.25)),
    }


def evaluate(seq, source, filters: dict[str, dict], progress: bool = False, per_frame: bool = False) -> dict:
    """Per-sequence means. ``filters`` maps a label to iqr_filter kwargs; label "" is the
    main one (keys ``absrel_filtered``, ``retained``), others get ``absrel_filtered@label``.
    ``per_frame``: also each frame's metrics under ``"per_frame"`` (with its ``index`` in the
    strided sequence and ``timestamp``), e.g. to see how a network's scale moves."""
    rows: list[dict] = []
    index: list[tuple[int, float]] = []
    t_pred = 0.0
    for i in range(len(seq)):
        if not seq.has_depth(i):
            continue
        f = seq[i]
        t0 = time.perf_counter()
        pred = source.predict_frame(f)
        t_pred += time.perf_counter() - t0
        gt_ok = (f.depth > 0) & (f.depth < MAX_SENSOR_DEPTH) & f.valid_mask
        pred_ok = (pred.depth > 0) & f.valid_mask
        both = gt_ok & pred_ok
        if both.sum() < 100:
            continue
        row = frame_metrics(pred.depth, f.depth, both)
        index.append((f.index, f.timestamp))
        for label, kw in filters.items():
            keep = np.asarray(iqr_filter(pred.depth, pred_ok, **kw))
            kept = keep & gt_ok
            suffix = "" if label == "" else f"@{label}"
            row["absrel_filtered" + suffix] = frame_metrics(pred.depth, f.depth, kept)["absrel"]
            row["retained" + suffix] = float(kept.sum() / both.sum())
        rows.append(row)
        if progress:
            print(f"\r{seq.name}: {len(rows)} frames", end="", file=sys.stderr)
    if progress:
        print(file=sys.stderr)
    if not rows:
        raise RuntimeError(f"{seq.name}: no frame with both sensor and predicted depth")
    out = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
    # Spread of the per-frame scale within the sequence (0 for a constant scale error).
    out["scale_spread"] = float(np.nanstd(np.log([r["scale"] for r in rows])))
    out["frames"] = len(rows)
    out["predict_s_per_frame"] = t_pred / len(rows)
    if per_frame:
        out["per_frame"] = [{"index": i, "timestamp": t, **r} for (i, t), r in zip(index, rows)]
    return out


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None, help="folder holding TUM sequence folders (else $UDGS_DATA, data/, shared)")
    ap.add_argument("--seq", required=True, help="short name(s) or folder(s), comma separated; 'all' = every one found")
    ap.add_argument("--depth", default="fastdepth", help="sensor | fastdepth | fastdepth-full | fastdepth-nyu | unidepth:PATH | sim:absrel=X,seed=N (simulated prior)")
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--scale", type=float, default=1.0, help="image scale (e.g. 0.5)")
    ap.add_argument("--iqr-k", type=float, default=iqr_mod.DEFAULT_K)
    ap.add_argument("--iqr-mode", default=iqr_mod.DEFAULT_MODE, choices=["global", "local"])
    ap.add_argument("--iqr-patch", type=int, default=iqr_mod.DEFAULT_PATCH)
    ap.add_argument("--sweep", action="store_true", help="also evaluate a grid of IQR settings")
    ap.add_argument("--cache", default=None, help=f"prediction cache folder (default {default_cache_dir()}); 'none' disables")
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads")
    ap.add_argument("--json", default=None, help="write the results as JSON here")
    ap.add_argument("--per-frame", action="store_true", help="the JSON also lists each frame's metrics")
    ap.add_argument("--markdown", default=None, help="write a markdown table here")
    return ap.parse_args(argv)


SWEEP = [
    (mode, k, patch)
    for mode, patch in (("global", 0), ("local", 32), ("local", 64))
    for k in (0.0, 0.5, 1.0, 1.5, 3.0)
]


def sweep_filters() -> dict[str, dict]:
    out = {}
    for mode, k, patch in SWEEP:
        label = f"{mode}{patch or ''}_k{k:g}"
        kw = {"k": k, "mode": mode}
        if patch:
            kw["patch"] = patch
        out[label] = kw
    return out


def sequence_names(spec: str, data_dir) -> list[str]:
    if spec != "all":
        return [s.strip() for s in spec.split(",") if s.strip()]
    found = []
    for short, (folder, _) in SEQUENCES.items():
        try:
            p = resolve_sequence(short, data_dir)
        except ValueError:
            continue
        if p.name not in [Path(f).name for f in found]:
            found.append(str(p))
    return found


def main(argv=None) -> int:
    args = parse_args(argv)
    filters = {"": {"k": args.iqr_k, "mode": args.iqr_mode, "patch": args.iqr_patch}}
    if args.sweep:
        filters.update(sweep_filters())
    cache = None if args.cache == "none" else Path(args.cache or default_cache_dir())
    results = {}
    for name in sequence_names(args.seq, args.data):
        seq = open_sequence(name, args.data, stride=args.stride, max_frames=args.max_frames, scale=args.scale)
        try:
            src = make_depth_source(args.depth, threads=args.threads, cache_dir=cache, sequence_key=seq.name)
        except ValueError as e:  # a bad --depth text (unknown source, sim: key or value)
            print(f"error: --depth {args.depth}: {e}", file=sys.stderr)
            return 2
        res = evaluate(seq, src, filters, progress=sys.stderr.isatty(), per_frame=args.per_frame)
        res["source"] = src.name
        res["simulated"] = bool(getattr(src, "simulated", False))
        results[seq.name] = res
        print(
            f"{seq.name:48s} {src.name:18s} frames {res['frames']:4d}  absrel {res['absrel']:.3f}  "
            f"rmse {res['rmse']:.3f}  delta1 {res['delta1']:.3f}  scale {res['scale']:.3f}  "
            f"absrel_filtered {res['absrel_filtered']:.3f}  retained {res['retained']:.3f}  "
            f"absrel_aligned {res['absrel_aligned']:.3f}  scale_spread {res['scale_spread']:.3f}"
        )
    meta = {
        "command": "python -m experiments.depth_eval " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{platform.machine()} {os.cpu_count()}-core CPU, {platform.system()}",
        "filter": filters[""],
    }
    payload = results[next(iter(results))] if len(results) == 1 else {"sequences": results}
    payload = {**payload, "meta": meta}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload, indent=2) + "\n")
    if args.markdown:
        Path(args.markdown).write_text(markdown_table(results, meta))
    return 0


def markdown_table(results: dict, meta: dict) -> str:
    lines = [
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}; IQR filter {meta['filter']}",
    ]
    if any(r.get("simulated") for r in results.values()):
        lines.append("")
        lines.append("**Simulated prior (sensor depth degraded), not a network's result.**")
    lines += [
        "",
        "| sequence | source | frames | AbsRel | RMSE (m) | delta<1.25 | scale (sensor/pred) | scale spread | "
        "AbsRel aligned | AbsRel filtered | retained |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} | {r['source']} | {r['frames']} | {r['absrel']:.3f} | {r['rmse']:.3f} | {r['delta1']:.3f} | "
            f"{r['scale']:.3f} | {r['scale_spread']:.3f} | {r['absrel_aligned']:.3f} | {r['absrel_filtered']:.3f} | "
            f"{r['retained']:.3f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
