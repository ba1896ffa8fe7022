"""Run the SLAM result grid and write its table.

    python -m experiments.slam_grid [--only NAME ...] [--table-only] [--out-root DIR]
                                    [--results experiments/results/slam_grid.md]

Each run is one ``python -m experiments.tum`` command (listed in the table with its exact
arguments); its ``metrics.json`` feeds the table. ``--table-only`` rebuilds the table from
the runs already in ``--out-root`` (missing ones are listed as not run).
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

from experiments.bench_render import git_rev, machine

FAST = ["--config", "experiments/configs/fast.yaml"]

# name -> experiments.tum arguments (besides --out)
RUNS: dict[str, list[str]] = {
    "fr1_xyz-320-sensor": ["--seq", "fr1_xyz", *FAST],
    "fr1_xyz-320-sensor-nofilter": ["--seq", "fr1_xyz", *FAST, "--no-filter"],
    "fr1_xyz-320-fastdepth": ["--seq", "fr1_xyz", *FAST, "--depth", "fastdepth"],
    "fr1_xyz-320-fastdepth-nofilter": ["--seq", "fr1_xyz", *FAST, "--depth", "fastdepth", "--no-filter"],
    "fr1_xyz-320-fastdepth-align": ["--seq", "fr1_xyz", *FAST, "--depth", "fastdepth", "--set", "align_depth=scale"],
    "fr1_xyz-640-sensor": ["--seq", "fr1_xyz", *FAST, "--scale", "1.0"],
    "fr3_teddy-320-sensor": ["--seq", "fr3_teddy", *FAST],
    "fr3_teddy-320-sensor-nofilter": ["--seq", "fr3_teddy", *FAST, "--no-filter"],
    "fr3_teddy-320-fastdepth": ["--seq", "fr3_teddy", *FAST, "--depth", "fastdepth"],
    "fr3_teddy-320-fastdepth-nofilter": ["--seq", "fr3_teddy", *FAST, "--depth", "fastdepth", "--no-filter"],
    "fr3_teddy-320-fastdepth-align": ["--seq", "fr3_teddy", *FAST, "--depth", "fastdepth", "--set",
                                      "align_depth=scale"],
    "fr3_teddy-640-sensor": ["--seq", "fr3_teddy", *FAST, "--scale", "1.0"],
    # Rendering quality for a longer closing refinement (PSNR vs FPS trade-off).
    "fr3_teddy-320-sensor-refine2000": ["--seq", "fr3_teddy", *FAST, "--set", "final_refine_iters=2000"],
}


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def table(out_root: Path, names: list[str]) -> list[str]:
    lines = [
        "| run | frames | res | depth | filter | ATE Sim(3) all cm | ATE SE(3) all cm | ATE Sim(3) KF cm | PSNR | SSIM | "
        "LPIPS | FPS | KF | Gaussians |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in names:
        f = out_root / name / "metrics.json"
        if not f.exists():
            lines.append(f"| {name} | not run | | | | | | | | | | | | |")
            continue
        m = json.loads(f.read_text())
        res = "x".join(str(v) for v in m.get("resolution", []))
        lines.append(
            f"| {name} | {m.get('frames')} | {res} | {m.get('depth')} | {'on' if m.get('filter') else 'off'} | "
            f"{_fmt(m.get('ate_sim3_all_cm'), '.2f')} | {_fmt(m.get('ate_se3_all_cm'), '.2f')} | "
            f"{_fmt(m.get('ate_sim3_keyframes_cm'), '.2f')} | {_fmt(m.get('psnr'), '.2f')} | "
            f"{_fmt(m.get('ssim'), '.3f')} | {_fmt(m.get('lpips'), '.3f')} | {_fmt(m.get('fps'), '.2f')} | "
            f"{m.get('keyframes')} | {m.get('gaussians')} |"
        )
    return lines


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="*", choices=sorted(RUNS), help="run only these")
    p.add_argument("--table-only", action="store_true")
    p.add_argument("--out-root", type=Path, default=Path("experiments/out/grid"))
    p.add_argument("--results", type=Path, default=Path("experiments/results/slam_grid.md"))
    args = p.parse_args(argv)
    names = args.only or list(RUNS)
    if not args.table_only:
        for name in names:
            cmd = [sys.executable, "-m", "experiments.tum", *RUNS[name], "--out", str(args.out_root / name)]
            print(f"== {name}: {shlex.join(cmd[1:])}", flush=True)
            t0 = time.time()
            rc = subprocess.call(cmd)
            print(f"== {name}: exit {rc} after {time.time() - t0:.0f} s", flush=True)
    all_names = list(RUNS)
    lines = [
        "# SLAM results grid",
        "",
        f"Made by `python -m experiments.slam_grid` (commit {git_rev()}); machine: {machine()}.",
        "Every row is one `python -m experiments.tum` run (commands below); FPS is end to end",
        "(tracking, mapping, host work, depth network; compilation included), ATE over all",
        "frames and over keyframes after Umeyama alignment, PSNR/SSIM on every 5th non-keyframe",
        "rendered at its tracked pose. LPIPS is '-' where the AlexNet weights are not present.",
        "",
        *table(args.out_root, all_names),
        "",
        "Commands:",
        "",
    ]
    for name in all_names:
        lines.append(f"- {name}: `python -m experiments.tum {shlex.join(RUNS[name])} --out {args.out_root / name}`")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
