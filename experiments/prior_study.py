"""The prior-error study: SLAM accuracy and map size as the depth prior gets worse.

    python -m experiments.prior_study --seq fr1_xyz fr3_teddy \\
        --levels sensor,sim:0.04,sim:0.08,sim:0.15,sim:0.3,fastdepth \\
        --features base,robust,anchor,mono [--max-frames fr3_teddy=100] [--scale 0.5] \\
        [--seeds 3] [--out-root experiments/out/prior_study] [--results experiments/results/prior_study_runs.md] [--force]

Runs ``python -m experiments.tum`` once per (sequence, prior level, feature set), one at a
time (each its own process: a crash fails a row, not the study), and writes a Markdown
table, a JSON of every row and a PNG (ATE Sim(3) and Gaussian count against the prior's
measured AbsRel, one line per feature set) next to ``--results``. A run whose folder holds
a ``metrics.json`` and a ``study.json`` with the same arguments is not repeated (resume).

Levels: ``sensor``; ``sim:X`` = the simulated prior at AbsRel X (``sim:absrel=X,seed=0``,
udgs_jax/depth/simulate.py: sensor depth degraded, a study tool, **never a network's
result**; labelled "(simulated)" in the table and the plot); ``fastdepth``; or any other
``--depth`` text of experiments.tum (``sim:preset=fastdepth``, ``unidepth:PATH``). With
``--seeds N`` each ``sim:X`` level runs with seeds 0 .. N-1 (other draws of the same error
mix; one SLAM run is one sample of a chaotic system, and on fr3_teddy three seeds of the
0.08 prior gave 1.07x, 2.0x and 2.7x the sensor run's ATE at e8e28cc: results/prior_study.md),
and a second table gives each level's
median and range over the seeds and the median's ratio to the sensor run. The x axis
is the AbsRel that experiments.depth_eval measures for the level on the run's frames
(sensor: 0), with the per-frame-scale-aligned AbsRel and the scale spread in the table.

Feature sets (:data:`FEATURES`, combine with ``+``, e.g. ``robust+anchor``): each is a set
of config overrides; every run but ``mono`` has the monocular overlay off
(``--monocular off``), so ``base`` is the default configuration as a sensor run gets it and
``mono`` is what ``--depth fastdepth`` gets without flags.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

REPO = Path(__file__).resolve().parents[1]

#: feature name -> config overrides (the robustness options of issue 10; see
#: udgs_jax/slam/config.py DOCS for each key)
FEATURES: dict[str, dict] = {
    "base": {},
    "align": {"align_depth": "scale"},  # the per-frame alignment as it was (runs away on fr3_teddy)
    "anchor": {"align_depth": "scale", "align_anchor_kfs": 3, "align_gain": 0.3, "align_max_step": 0.02},
    "conf": {"prior_conf": "map"},
    "lam": {"prior_conf": "map", "lambda_adapt": True},
    "robust": {"geo_kernel": "cauchy"},
    "huber": {"geo_kernel": "huber"},
    "fuse": {"kf_depth_fuse": True},
    "insert": {"insert_depth_err": 0.25},  # seed new Gaussians only where the prior disagrees with the map by > 25 %
    "colour": {"lambda_color": 0.8},  # tracking and mapping lean on colour
    "follow": {"align_gain": 1.0, "align_max_step": 0.1},  # the anchored scale follows each frame more
    "mono": {},  # the monocular overlay (udgs_jax.slam.config.MONOCULAR), as --depth NETWORK gets it
}


def _short_sim(level: str) -> bool:
    """``sim:X``, the simulated prior named by its AbsRel alone (its seed the study's)."""
    return level.startswith("sim:") and "=" not in level


def level_depth(level: str, seed: int = 0) -> str:
    """The experiments.tum ``--depth`` text of a study level (``sim:0.08`` -> the simulated
    prior at AbsRel 0.08 drawn with ``seed``; a full ``sim:...`` text keeps its own seed)."""
    if _short_sim(level):
        return f"sim:absrel={float(level[4:]):g},seed={int(seed)}"
    return level


def level_seeds(level: str, n_seeds: int) -> list[Optional[int]]:
    """The seeds a level runs with: ``0 .. n_seeds - 1`` for a short ``sim:X`` level, ``[None]``
    (one run, the level's own text) for anything else."""
    if n_seeds < 1:
        raise SystemExit(f"error: --seeds must be >= 1, got {n_seeds}")
    if _short_sim(level):
        return list(range(n_seeds))
    return [None]


def is_simulated(level: str) -> bool:
    return level.startswith("sim:")


def level_label(level: str, seed: Optional[int] = None) -> str:
    if is_simulated(level):
        return f"{level}{'' if seed is None else f' seed {seed}'} (simulated)"
    return level


def feature_overrides(name: str) -> tuple[dict, bool]:
    """``(overrides, monocular overlay on)`` of a feature set ``a+b+...``."""
    out: dict = {}
    mono = False
    for part in name.split("+"):
        if part not in FEATURES:
            raise SystemExit(f"error: unknown feature {part!r}; known: {', '.join(FEATURES)}")
        out.update(FEATURES[part])
        mono = mono or part == "mono"
    return out, mono


def default_kind(config: Optional[dict], level: str) -> str:
    """'default' when a run's config is what experiments.tum gives its depth source without
    flags (the monocular overlay for a prediction), '' otherwise (the run's own flags aside:
    ``progress``; keys newer than the run are not compared)."""
    from udgs_jax.slam.config import is_monocular_source, load_config

    if not config:
        return ""
    want = load_config(REPO / "experiments" / "configs" / "default.yaml",
                       monocular=is_monocular_source(level_depth(level))).to_dict()
    # keys added after a run (absent from its config) are not compared
    same = all(config[k] == v for k, v in want.items() if k in config and k != "progress")
    return "default" if same else ""


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def run_argv(seq: str, level: str, feature: str, frames: Optional[int], scale: float, seed: Optional[int] = None) -> list[str]:
    over, mono = feature_overrides(feature)
    argv = ["--seq", seq, "--depth", level_depth(level, seed or 0), "--scale", str(scale), "--no-progress",
            "--monocular", "on" if mono else "off"]
    if frames:
        argv += ["--max-frames", str(frames)]
    if over:
        argv += ["--set"] + [f"{k}={json.dumps(v) if isinstance(v, bool) else v}" for k, v in over.items()]
    return argv


def prior_error(seq: str, level: str, frames: Optional[int], scale: float, cache: Path, seed: Optional[int] = None) -> dict:
    """experiments.depth_eval's metrics of a level (drawn with ``seed``) on the study's frames
    (cached as JSON)."""
    tag = _safe(level) + ("" if not seed else f"_seed{seed}")
    f = cache / f"prior_{_safe(seq)}_n{frames or 'all'}_s{scale:g}_{tag}.json"
    if f.exists():
        return json.loads(f.read_text())
    if level == "sensor":
        res = {"absrel": 0.0, "absrel_aligned": 0.0, "scale_spread": 0.0, "delta1": 1.0}
    else:
        from experiments.depth_eval import evaluate
        from udgs_jax.data.tum import open_sequence
        from udgs_jax.depth import make_depth_source

        s = open_sequence(seq, None, max_frames=frames, scale=scale)
        src = make_depth_source(level_depth(level, seed or 0), cache_dir=REPO / ".cache" / "depth", sequence_key=f"{s.name}_s{scale}")
        r = evaluate(s, src, {"": {}})
        res = {k: r[k] for k in ("absrel", "absrel_aligned", "scale_spread", "delta1", "frames")}
        res["source"] = src.name
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text(json.dumps(res, indent=1))
    return res


def run_one(argv: list[str], out: Path, force: bool) -> dict:
    """Run (or reuse) one experiments.tum run; returns its metrics (or an error row)."""
    key = {"argv": argv}
    mf, sf = out / "metrics.json", out / "study.json"
    if not force and mf.exists() and sf.exists() and json.loads(sf.read_text()) == key:
        return json.loads(mf.read_text())
    out.mkdir(parents=True, exist_ok=True)
    for p in (mf, sf):
        p.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "experiments.tum", *argv, "--out", str(out)]
    print("run:", " ".join(cmd[1:]), flush=True)
    t0 = time.time()
    with open(out / "log.txt", "w") as log:
        rc = subprocess.call(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    if rc != 0 or not mf.exists():
        lines = (out / "log.txt").read_text().splitlines()
        err = next((ln for ln in reversed(lines) if ln.startswith("error")), lines[-1] if lines else "")
        return {"error": f"exit {rc}: {err}"}
    sf.write_text(json.dumps(key))
    print(f"  done in {time.time() - t0:.0f} s", flush=True)
    return json.loads(mf.read_text())


def _fmt(v, f="{:.2f}"):
    return "-" if v is None else f.format(v)


def write_results(rows: list[dict], path: Path, command: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    path.with_suffix(".json").write_text(json.dumps({"command": command, "commit": commit, "rows": rows}, indent=1))
    lines = [f"Command: `{command}`  ", f"Commit: {commit}; 2-core CPU shared with other jobs (timings unreliable).  ",
             "Levels marked (simulated) are the simulated prior (sensor depth degraded, "
             "udgs_jax/depth/simulate.py), never a network's result. **(default)**: the run's configuration is "
             "what `python -m experiments.tum --depth LEVEL` gives without flags (the monocular overlay for a "
             "prediction).", "",
             "| sequence | frames | prior | AbsRel | AbsRel aligned | scale spread | features | ATE Sim(3) cm | "
             "ATE SE(3) cm | GT pairs | diverged | Gaussians | keyframes | PSNR | FPS |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m, pe = r["metrics"], r["prior"]
        if "error" in m:
            lines.append(f"| {r['seq']} | {r['frames'] or 'all'} | {level_label(r['level'], r.get('seed'))} | {_fmt(pe.get('absrel'), '{:.3f}')} "
                         f"| | | {r['feature']} | failed: {m['error']} | | | | | | | |")
            continue
        div = m.get("diverged_frames") or []
        lines.append(
            f"| {r['seq']} | {m.get('frames')} | {level_label(r['level'], r.get('seed'))} | {_fmt(pe.get('absrel'), '{:.3f}')} | "
            f"{_fmt(pe.get('absrel_aligned'), '{:.3f}')} | {_fmt(pe.get('scale_spread'), '{:.3f}')} | {r['feature']}"
            f"{' **(default)**' if r.get('default') else ''} | "
            f"{_fmt(m.get('ate_sim3_all_cm'))} | {_fmt(m.get('ate_se3_all_cm'))} | {m.get('ate_sim3_all_pairs')} | "
            f"{len(div)} | {m.get('gaussians')} | {m.get('keyframes')} | {_fmt(m.get('psnr'))} | {_fmt(m.get('fps'))} |")
    summary = summarise(rows)
    if any(g["n"] > 1 for g in summary):
        lines += ["", "Over the seeds (a level's runs with the same sequence and features; ratio: the median "
                  "ATE Sim(3) over the sensor level's `base` run, the sensor default, else its run with the same features):", "",
                  "| sequence | prior | features | runs | ATE Sim(3) cm median | min - max | ratio to sensor | "
                  "Gaussians median | diverged frames (all runs) |", "|---|---|---|---|---|---|---|---|---|"]
        for g in summary:
            lines.append(f"| {g['seq']} | {level_label(g['level'])} | {g['feature']} | {g['n']} | {_fmt(g['ate_median'])} | "
                         f"{_fmt(g['ate_min'])} - {_fmt(g['ate_max'])} | {_fmt(g['ratio'])} | "
                         f"{_fmt(g['gaussians_median'], '{:.0f}')} | {g['diverged']} |")
    path.write_text("\n".join(lines) + "\n")
    plot(rows, path.with_suffix(".png"))


def summarise(rows: list[dict]) -> list[dict]:
    """Per (sequence, frames, level, features): the finished runs' count, the median, min and
    max ATE Sim(3), the median Gaussian count, the diverged frames summed over the runs, the
    prior's mean AbsRel, and the median's ratio to the sensor level's median: its ``base``
    run (the sensor default, issue 10's reference) if the study ran it, else its run with the
    same features; None without a sensor run."""
    import numpy as np

    groups: dict = {}
    for r in rows:
        if "error" in r["metrics"] or r["metrics"].get("ate_sim3_all_cm") is None:
            continue
        groups.setdefault((r["seq"], r["frames"], r["level"], r["feature"]), []).append((r["metrics"], r["prior"]))
    out = []
    for (seq, frames, level, feat), mp in groups.items():
        ms = [m for m, _ in mp]
        ate = [m["ate_sim3_all_cm"] for m in ms]
        gs = [m["gaussians"] for m in ms if m.get("gaussians") is not None]
        out.append({"seq": seq, "frames": frames, "level": level, "feature": feat, "n": len(ms),
                    "ate_median": float(np.median(ate)), "ate_min": min(ate), "ate_max": max(ate),
                    "gaussians_median": float(np.median(gs)) if gs else None,
                    "absrel": float(np.mean([pe.get("absrel", 0.0) for _, pe in mp])),
                    "diverged": sum(len(m.get("diverged_frames") or []) for m in ms)})
    med = {(g["seq"], g["frames"], g["level"], g["feature"]): g["ate_median"] for g in out}
    for g in out:
        key = (g["seq"], g["frames"], "sensor")
        ref = med.get(key + ("base",), med.get(key + (g["feature"],)))
        g["ratio"] = g["ate_median"] / ref if ref else None
    return out


def plot(rows: list[dict], path: Path) -> None:
    """ATE Sim(3) (log) and the Gaussian count against the prior's AbsRel, a line per feature
    set through each level's median over its seeds, the seeds' range as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = summarise(rows)
    seqs = list(dict.fromkeys(r["seq"] for r in rows))
    feats = list(dict.fromkeys(r["feature"] for r in rows))
    fig, ax = plt.subplots(2, len(seqs), figsize=(5.5 * len(seqs), 7.5), squeeze=False)
    for j, seq in enumerate(seqs):
        for fi, feat in enumerate(feats):
            pts = sorted((g["absrel"], g["level"], g) for g in groups if g["seq"] == seq and g["feature"] == feat)
            if not pts:
                continue
            x = [p[0] for p in pts]
            c = f"C{fi}"
            for i, key in enumerate(("ate_median", "gaussians_median")):
                y = [p[2][key] for p in pts]
                ax[i, j].plot(x, y, "-", color=c, label=feat)
                for xx, yy, (_, level, g) in zip(x, y, pts):
                    sim = is_simulated(level)
                    if key == "ate_median" and g["n"] > 1:
                        ax[i, j].errorbar([xx], [yy], yerr=[[yy - g["ate_min"]], [g["ate_max"] - yy]], color=c, capsize=3)
                    ax[i, j].plot(xx, yy, "o" if sim else "s", color=c, mfc="none" if sim else c)
        frames = next((r["metrics"].get("frames") for r in rows if r["seq"] == seq and "frames" in r["metrics"]), "?")
        ax[0, j].set_title(f"{seq} ({frames} frames)")
        ax[0, j].set_ylabel("ATE Sim(3) [cm] (median over seeds; bars: range)")
        ax[1, j].set_ylabel("Gaussians (median)")
        ax[1, j].set_xlabel("prior AbsRel (depth_eval; sensor = 0)")
        ax[0, j].set_yscale("log")
        ax[0, j].legend(fontsize=8)
    fig.suptitle("open circles: simulated prior (sensor depth degraded, not a network); "
                 "filled squares: sensor / FastDepth", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _frames_map(items) -> dict:
    out = {}
    for it in items or []:
        if "=" in it:
            k, v = it.split("=", 1)
            out[k] = int(v)
        else:
            out["*"] = int(it)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.prior_study", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--seq", nargs="+", default=["fr1_xyz", "fr3_teddy"])
    p.add_argument("--levels", default="sensor,sim:0.04,sim:0.08,sim:0.15,sim:0.3,fastdepth")
    p.add_argument("--features", default="base,mono")
    p.add_argument("--max-frames", nargs="*", default=None, metavar="[SEQ=]N",
                   help="frames per sequence (N for all, SEQ=N for one)")
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--seeds", type=int, default=1, help="seeds 0 .. N-1 of each short sim:X level (default 1: seed 0)")
    p.add_argument("--out-root", default=str(REPO / "experiments" / "out" / "prior_study"))
    p.add_argument("--results", default=str(REPO / "experiments" / "results" / "prior_study_runs.md"))
    p.add_argument("--force", action="store_true", help="repeat finished runs")
    p.add_argument("--table-only", action="store_true", help="only collect finished runs")
    args = p.parse_args(argv)
    command = "python -m experiments.prior_study " + " ".join(sys.argv[1:] if argv is None else argv)
    nmap = _frames_map(args.max_frames)
    levels = [s for s in args.levels.split(",") if s]
    for level in levels:
        level_seeds(level, args.seeds)  # a bad --seeds fails before any run
    feats = [s for s in args.features.split(",") if s]
    for f in feats:
        feature_overrides(f)  # unknown names fail before any run
    root = Path(args.out_root)
    rows = []
    for seq in args.seq:
        n = nmap.get(seq, nmap.get("*"))
        for level in levels:
            for seed in level_seeds(level, args.seeds):
                pe = prior_error(seq, level, n, args.scale, root, seed)
                for feat in feats:
                    # seed 0 keeps the folder of the runs made before --seeds existed
                    out = root / f"{_safe(seq)}_n{n or 'all'}" / (_safe(level) + (f"_seed{seed}" if seed else "")) / _safe(feat)
                    a = run_argv(seq, level, feat, n, args.scale, seed)
                    if args.table_only:
                        mf = out / "metrics.json"
                        if not mf.exists():
                            continue
                        m = json.loads(mf.read_text())
                    else:
                        m = run_one(a, out, args.force)
                    rows.append({"seq": seq, "frames": n, "level": level, "seed": seed, "simulated": is_simulated(level),
                                 "feature": feat, "prior": pe, "metrics": {k: v for k, v in m.items() if k != "config"},
                                 "monocular": m.get("monocular"), "default": default_kind(m.get("config"), level)})
                    write_results(rows, Path(args.results), command)
    print(f"results in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
