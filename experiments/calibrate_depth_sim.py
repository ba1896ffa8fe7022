"""Calibrate the simulated depth prior (udgs_jax/depth/simulate.py) against what
experiments.depth_eval measures, on the development sequences at 320x240.

    python -m experiments.calibrate_depth_sim fit        # level -> AbsRel: ABSREL_CALIBRATION
    python -m experiments.calibrate_depth_sim fastdepth  # FastDepth's error -> FASTDEPTH_PRESET
    python -m experiments.calibrate_depth_sim table --markdown experiments/results/depth_prior_sim.md

``fit`` measures the mean AbsRel (equal weight per sequence, seeds 0-2) of the mix
``level_params(level)`` over a grid of levels and prints the table to paste into
simulate.py. ``fastdepth`` runs FastDepth (depth_eval's definitions) and fits, per
sequence, the warp that gives FastDepth's AbsRel with its measured median scale and scale
variation. ``table`` evaluates the asked AbsRel values and the presets with depth_eval's
``evaluate`` (the IQR filter included) and writes the markdown. Every number here is of a
*simulated* prior (sensor depth degraded), never a network's result.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

from experiments.depth_eval import default_cache_dir, evaluate
from udgs_jax.data.tum import open_sequence
from udgs_jax.depth import iqr as iqr_mod
from udgs_jax.depth.networks import make_depth_source
from udgs_jax.depth.simulate import SimParams, SimulatedDepth, SimSpec, level_params, presets, scale_sign

DEV_SEQUENCES = ("fr1_xyz", "fr1_desk", "fr3_office", "fr3_teddy")
TABLE_ABSREL = (0.02, 0.05, 0.08, 0.10, 0.15, 0.25, 0.5)
FIT_LEVELS = (0.0, 0.02, 0.04, 0.07, 0.1, 0.14, 0.2, 0.28, 0.4, 0.55, 0.75, 1.0, 1.2, 1.4)
DEFAULT_FILTER = {"k": iqr_mod.DEFAULT_K, "mode": iqr_mod.DEFAULT_MODE, "patch": iqr_mod.DEFAULT_PATCH}


class FrameCache:
    """The frames with depth of a sequence, loaded once and held in memory (RGB dropped:
    the simulated prior reads only depth, timestamp and path). Quacks like the
    TumSequence that ``depth_eval.evaluate`` reads (name, len, has_depth, [i])."""

    def __init__(self, seq):
        self.name = seq.name
        self.frames = [
            dataclasses.replace(seq[i], rgb=np.zeros((1, 1, 3), np.uint8)) for i in range(len(seq)) if seq.has_depth(i)
        ]

    def __len__(self):
        return len(self.frames)

    def has_depth(self, i):
        return True

    def __getitem__(self, i):
        return self.frames[i]


def load(names=DEV_SEQUENCES, scale=0.5, max_frames=None, stride=1) -> list[FrameCache]:
    return [FrameCache(open_sequence(n, scale=scale, max_frames=max_frames, stride=stride)) for n in names]


def measure(seqs, spec: SimSpec, filters=None) -> dict[str, dict]:
    src = SimulatedDepth(spec)
    return {s.name: {**evaluate(s, src, filters or {}), "source": src.name, "simulated": True} for s in seqs}


def params_spec(p: SimParams) -> SimSpec:
    """A SimSpec that resolves to exactly ``p`` (every field as an explicit key)."""
    return SimSpec(overrides=tuple((f.name, getattr(p, f.name)) for f in dataclasses.fields(p)))


#: Five seeds of each scale sign (scale_sign: seeds 0, 3, 5, 8, 10 give -1; 1, 2, 4, 6, 7 give +1).
FIT_SEEDS = {+1: (1, 2, 4, 6, 7), -1: (0, 3, 5, 8, 10)}


def fit(seqs, levels=FIT_LEVELS) -> dict[int, list[tuple[float, float]]]:
    tables = {}
    for sign, seeds in FIT_SEEDS.items():
        assert all(scale_sign(s) == sign for s in seeds)
        print(f"scale sign {sign:+d}, seeds {seeds}")
        tables[sign] = fit_one(seqs, levels, seeds)
    print("ABSREL_CALIBRATION = {")
    for sign, t in tables.items():
        print(f"    {sign:+d}: (" + ", ".join(f"({L:g}, {a:.4f})" for L, a in t) + "),")
    print("}")
    return tables


def fit_one(seqs, levels, seeds) -> list[tuple[float, float]]:
    table = []
    for L in levels:
        vals = []
        for seed in seeds:
            res = measure(seqs, params_spec(level_params(L, seed)))
            vals.append(np.mean([r["absrel"] for r in res.values()]))
        per = {n.replace("rgbd_dataset_", ""): round(r["absrel"], 4) for n, r in res.items()}
        table.append((L, float(np.mean(vals))))
        print(f"level {L:.3f}: AbsRel {np.mean(vals):.4f} (seeds {np.round(vals, 4).tolist()}; last seed per sequence {per})", flush=True)
    # A monotone table for the inverse (the measured one is; this guards against noise).
    out, best = [], -1.0
    for L, a in table:
        best = max(best, a + 1e-6 if out else a)
        out.append((L, round(best, 4)))
    return out


def fastdepth_measured(names, scale=0.5) -> dict[str, dict]:
    out = {}
    for n in names:
        seq = open_sequence(n, scale=scale)
        src = make_depth_source("fastdepth", threads=1, cache_dir=default_cache_dir(), sequence_key=seq.name)
        res = evaluate(seq, src, {"": DEFAULT_FILTER})
        # Split the per-frame scale into a slow part and a jitter: frame-to-frame
        # differences of a smooth drift are ~0, of an independent jitter sqrt(2) sigma.
        logs = []
        for i in range(len(seq)):
            if seq.has_depth(i):
                f = seq[i]
                p = src.predict_frame(f).depth
                m = (f.depth > 0) & (f.depth < 10) & (p > 0) & f.valid_mask
                logs.append(np.log(np.median(f.depth[m] / p[m])))
        res["scale_jitter"] = float(np.std(np.diff(logs)) / np.sqrt(2)) if len(logs) > 2 else 0.0
        res["source"] = src.name
        out[seq.name] = res
    return out


FASTDEPTH_SHAPE = dict(warp_order=4, warp_jitter=0.25, blur=8.0, outliers=0.02, drift_period=2.0)


def fit_fastdepth(names=DEV_SEQUENCES, seeds=(0, 1, 2)):
    fd = fastdepth_measured(names)
    print(json.dumps({k: {m: round(v[m], 4) for m in ("absrel", "delta1", "scale", "scale_spread", "scale_jitter", "absrel_aligned")} for k, v in fd.items()}, indent=1))
    entries = []
    for n in names:
        (seq,) = load([n])
        r = fd[seq.name]
        drift = float(np.sqrt(max(r["scale_spread"] ** 2 - r["scale_jitter"] ** 2, 0.0)))
        base = SimParams(bias=1.0 / r["scale"], scale_drift=drift, scale_jitter=r["scale_jitter"], **FASTDEPTH_SHAPE)

        def absrel(warp):
            p = dataclasses.replace(base, warp=warp)
            return np.mean([measure([seq], params_spec(dataclasses.replace(p, seed=s)))[seq.name]["absrel"] for s in seeds])

        lo, hi = 0.0, 1.5
        if absrel(lo) >= r["absrel"]:
            hi = 0.0
        for _ in range(14):  # bisection on the warp: AbsRel grows with it
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if absrel(mid) < r["absrel"] else (lo, mid)
        warp = round(0.5 * (lo + hi), 3)
        fields = dict(bias=round(base.bias, 4), scale_drift=round(drift, 4), scale_jitter=round(r["scale_jitter"], 4), warp=warp)
        entries.append((seq.name.replace("rgbd_dataset_", ""), fields))
        print(f"{seq.name}: FastDepth AbsRel {r['absrel']:.3f} -> {fields} (AbsRel {absrel(warp):.3f})", flush=True)
    print("by_sequence=(" + ", ".join(f"({n!r}, ({', '.join(f'({k!r}, {v})' for k, v in f.items())}))" for n, f in entries) + ")")
    return fd, entries


# ---------------------------------------------------------------------------------------
# The results table


def _row(name, asked, r):
    return (
        f"| {name} | {asked} | {r['frames']} | {r['absrel']:.3f} | {r['delta1']:.3f} | {r['scale']:.3f} | "
        f"{r['scale_spread']:.3f} | {r['absrel_aligned']:.3f} | {r['absrel_filtered']:.3f} | {r['retained']:.3f} |"
    )


HEADER = [
    "| sequence | asked | frames | AbsRel | delta<1.25 | scale (sensor/pred) | scale spread | AbsRel aligned | "
    "AbsRel filtered | retained |",
    "|---|---|---|---|---|---|---|---|---|---|",
]


def table(seqs, detail_seeds=(0, 1), seeds=(0, 1, 2, 3, 4, 5)) -> str:
    """Per-sequence rows (IQR filter included) for ``detail_seeds`` (0: scale sign -1, 1:
    +1), and the mean / range over sequences x ``seeds``."""
    filters = {"": DEFAULT_FILTER}
    lines = [
        f"### Simulated prior: asked AbsRel -> measured, per sequence (seeds {', '.join(map(str, detail_seeds))}: "
        f"scale sign {', '.join(f'{scale_sign(s):+.0f}' for s in detail_seeds)})",
        "",
        *HEADER,
    ]
    summary = []
    for a in TABLE_ABSREL:
        per_seed = []
        for seed in seeds:
            spec = SimSpec(absrel=a, overrides=(("seed", seed),))
            res = measure(seqs, spec, filters if seed in detail_seeds else None)
            if seed in detail_seeds:
                for n, r in res.items():
                    lines.append(_row(n.replace("rgbd_dataset_", ""), f"absrel={a:g},seed={seed}", r))
            per_seed.append(res)
        ab = np.array([[r["absrel"] for r in res.values()] for res in per_seed])      # [seeds, seqs]
        d1 = np.array([[r["delta1"] for r in res.values()] for res in per_seed])
        sp = np.array([[r["scale_spread"] for r in res.values()] for res in per_seed])
        summary.append((a, ab.mean(), ab.min(), ab.max(), d1.mean(), sp.mean()))
        print(f"absrel={a}: measured mean {ab.mean():.4f} range [{ab.min():.4f}, {ab.max():.4f}]", flush=True)
    lines += [
        "",
        f"### Simulated prior: asked AbsRel -> measured, over the 4 sequences x seeds {', '.join(map(str, seeds))}",
        "",
        "| asked AbsRel | measured AbsRel (mean) | min over sequences x seeds | max | mean / asked | delta<1.25 (mean) | "
        "scale spread (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for a, m, lo, hi, d1, sp in summary:
        lines.append(f"| {a:g} | {m:.3f} | {lo:.3f} | {hi:.3f} | {m / a:.2f} | {d1:.3f} | {sp:.3f} |")
    return "\n".join(lines) + "\n"


def preset_table(seqs, fd: dict | None = None) -> str:
    filters = {"": DEFAULT_FILTER}
    lines = ["### Simulated prior: presets (seed 0, per sequence)", "", *HEADER]
    for name in presets():
        res = measure(seqs, SimSpec(preset=name, overrides=(("seed", 0),)), filters)
        for n, r in res.items():
            lines.append(_row(n.replace("rgbd_dataset_", ""), f"preset={name}", r))
    if fd:
        lines += ["", "FastDepth itself (a network, for comparison with `preset=fastdepth`):", "", *HEADER]
        for n, r in fd.items():
            lines.append(_row(n.replace("rgbd_dataset_", ""), "fastdepth (network)", r))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["fit", "fastdepth", "table"])
    ap.add_argument("--seq", default=",".join(DEV_SEQUENCES))
    ap.add_argument("--scale", type=float, default=0.5, help="image scale (0.5 = 320x240)")
    ap.add_argument("--markdown", default=None, help="table: write the markdown here")
    args = ap.parse_args(argv)
    names = [s for s in args.seq.split(",") if s]
    if args.what == "fit":
        fit(load(names, args.scale))
    elif args.what == "fastdepth":
        fit_fastdepth(names)
    else:
        seqs = load(names, args.scale)
        fd = fastdepth_measured(names, args.scale)
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        head = [
            "Command: `python -m experiments.calibrate_depth_sim " + " ".join(argv if argv is not None else sys.argv[1:]) + "`  ",
            f"Commit: {commit}; machine: {platform.machine()} {os.cpu_count()}-core CPU; {args.scale:g} x 640x480; "
            f"IQR filter {DEFAULT_FILTER}; metrics as experiments.depth_eval defines them.",
            "",
            "**Simulated prior (sensor depth degraded), not a network's result.**",
            "",
        ]
        text = "\n".join(head) + table(seqs) + "\n" + preset_table(seqs, fd)
        print(text)
        if args.markdown:
            Path(args.markdown).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
