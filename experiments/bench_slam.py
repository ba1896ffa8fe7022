"""SLAM benchmark: where a run's time goes, per frame and per phase, and its FPS and memory.

    python -m experiments.bench_slam [--seq fr3_teddy] [--config FILE] [--set KEY=VALUE ...]
        [--depth sensor] [--scale 0.5] [--max-frames N] [--name NAME] [--repeats R]
        [--out experiments/results/bench_slam.md] [--no-write]

Runs ``udgs_jax.slam.run`` as ``experiments.tum`` does (same config loading, data and depth
sources; no rendering evaluation, no outputs but the table) and reports:

- FPS end to end (frames / wall time of ``run``, compilation included: what a user waits
  for) and FPS in the steady state (the median per-frame wall time over the second half of
  the run, compilation long over);
- seconds spent compiling (XLA backend compilation and tracing, from JAX's monitoring
  events) and the number of compilations (a growing map re-jits once per capacity step);
- milliseconds per frame in each phase the driver times: tracking (``track_step`` and the
  device wait for its result), mapping (``map_step`` at keyframes, the per-frame mapping
  iterations and the closing refinement), host work (depth checks and IQR filter,
  keyframe rule, insertion, pruning, growth, device-host copies) and the depth source;
- peak resident memory, and the resident memory at the end of each quarter of the run;
- ATE (Sim(3), all frames) and the Sim(3) scale, so that a speed-up that costs accuracy
  shows next to it.

With ``--repeats R`` the run is repeated R times in fresh processes and the median of each
figure is reported (timing on a shared machine is noisy; the machine's load is recorded).
Rows are compared with the table committed at HEAD (``git show HEAD:<out>``): a row whose
end-to-end or steady-state time per frame is more than 20 % above the committed one is
printed as a REGRESSION warning. The table keeps the rows of other benchmarks it already
holds (one row per sequence / resolution / frames / depth / name) and records the machine
and the commit.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REGRESSION = 1.2  # a time per frame more than this factor above the committed table: warn
KEY_COLS = ("sequence", "resolution", "frames", "depth", "config")
COLS = [
    ("sequence", "sequence"), ("resolution", "resolution"), ("frames", "frames"), ("depth", "depth"),
    ("config", "config"), ("fps", "FPS end to end"), ("fps_steady", "FPS steady"),
    ("compile_s", "compile s"), ("compiles", "compilations"), ("track_ms", "track ms/frame"),
    ("map_ms", "map ms/frame"), ("host_ms", "host ms/frame"), ("depth_ms", "depth ms/frame"),
    ("keyframes", "keyframes"), ("gaussians", "Gaussians"), ("peak_rss_mb", "peak RSS MB"),
    ("rss_quarters_mb", "RSS at 1/4, 1/2, 3/4, end MB"), ("ate_sim3_cm", "ATE Sim(3) cm"),
    ("sim3_scale", "Sim(3) scale"), ("load", "load (5 min)"),
]


def _rss_mb() -> float:
    """Resident set size now (MB), from /proc (ru_maxrss only gives the peak)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return float("nan")


def bench_once(args) -> dict:
    """One run in this process; returns the row's figures."""
    import jax
    import jax.monitoring

    from experiments.tum import _parse_set, camera_settings, resolution_settings, run_config, trajectory_metrics
    from udgs_jax.data.dataset import open_dataset
    from udgs_jax.depth import make_depth_source
    from udgs_jax.slam import run

    per_program: dict = {}  # fun_name -> [seconds traced + compiled, compilations]

    def on_event(event: str, duration: float, **kw) -> None:
        if event in ("/jax/core/compile/backend_compile_duration", "/jax/core/compile/jaxpr_trace_duration"):
            e = per_program.setdefault(str(kw.get("fun_name", "?")), [0.0, 0])
            e[0] += duration
            e[1] += event.endswith("backend_compile_duration")

    jax.monitoring.register_event_duration_secs_listener(on_event)
    overrides = _parse_set(args.set)
    overrides["progress"] = False
    cfg, _ = run_config(args.config, overrides, args.depth)  # a network's depth: the monocular overlay
    seq = open_dataset(args.seq, args.data, max_frames=args.max_frames, scale=args.scale)
    cfg = resolution_settings(camera_settings(cfg, seq, overrides), seq.camera, overrides)
    depth_fn = None
    if args.depth != "sensor":
        src = make_depth_source(args.depth, cache_dir=REPO / ".cache" / "depth", sequence_key=f"{seq.name}_s{args.scale}")
        depth_fn = lambda fr: src.predict_frame(fr).depth
    n_total = len(seq)
    stamps, rss = [], {}
    quarters = {max(1, round(n_total * q / 4)) - 1 for q in (1, 2, 3, 4)}

    def on_frame(i: int, _info: dict) -> None:
        stamps.append(time.perf_counter())
        if i in quarters:
            rss[i] = _rss_mb()

    t0 = time.perf_counter()
    res = run(seq, cfg, depth_fn, on_frame=on_frame)
    wall = time.perf_counter() - t0
    n = len(res.timestamps)
    per_frame = [b - a for a, b in zip([t0] + stamps[:-1], stamps)]
    steady = per_frame[n // 2:] or per_frame
    st = res.stats
    row = {
        "sequence": seq.name.replace("rgbd_dataset_", ""), "resolution": f"{res.camera.width}x{res.camera.height}",
        "frames": n, "depth": args.depth, "config": (args.name or _config_name(args))
        + (", warm compile cache" if os.environ.get("UDGS_JAX_COMPILE_CACHE", "off") != "off" else ""),
        "fps": n / wall, "fps_steady": 1.0 / statistics.median(steady), "compile_s": sum(v[0] for v in per_program.values()),
        "compiles": sum(v[1] for v in per_program.values()),
        "track_ms": 1e3 * st["time_track_s"] / n, "map_ms": 1e3 * st["time_map_s"] / n,
        "host_ms": 1e3 * st["time_host_s"] / n, "depth_ms": 1e3 * st["time_depth_s"] / n,
        "refine_s": st["time_refine_s"],
        # where the compile time goes: the programs that cost most, (name, seconds, compilations)
        "compile_top": [(k, round(v[0], 2), v[1]) for k, v in sorted(per_program.items(), key=lambda kv: -kv[1][0])[:10]],
        "keyframes": st["keyframes"], "gaussians": st["gaussians"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_quarters_mb": [rss[k] for k in sorted(rss)], "load": os.getloadavg()[1],
        "wall_s": wall,
    }
    gt = getattr(seq, "gt_trajectory", None)
    if gt is not None and len(gt) > 0:
        tm = trajectory_metrics(res, gt)
        row["ate_sim3_cm"] = tm.get("ate_sim3_all_cm")
        row["sim3_scale"] = tm.get("sim3_scale_all")
    return row


def _config_name(args) -> str:
    name = Path(args.config).stem if args.config else "default"
    return name + ("" if not args.set else " " + " ".join(args.set))


def _fmt(key: str, v) -> str:
    if v is None:
        return "-"
    if key == "rss_quarters_mb":
        return ", ".join(f"{x:.0f}" for x in v)
    if isinstance(v, float):
        if key in ("fps", "fps_steady", "sim3_scale", "load"):
            return f"{v:.3f}" if key == "sim3_scale" else f"{v:.2f}"
        return f"{v:.1f}" if abs(v) >= 10 else f"{v:.2f}"
    return str(v)


def median_row(rows: list[dict]) -> dict:
    """Median of every numeric figure over repeated runs (the first run's labels)."""
    out = dict(rows[0])
    for k, v in rows[0].items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = statistics.median(r[k] for r in rows)
        elif k == "rss_quarters_mb":
            out[k] = [statistics.median(r[k][i] for r in rows) for i in range(len(v))]
    out["repeats"] = len(rows)
    return out


def parse_table(text: str) -> list[dict]:
    """The rows of a table written by :func:`write_table` (as strings keyed by column key)."""
    labels = {label: key for key, label in COLS}
    labels["command"] = "note"  # the command and commit of each row, kept when another row is written
    rows, header = [], None
    for line in text.splitlines():
        if not line.startswith("|"):
            header = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = [labels.get(c) for c in cells]
            continue
        if set(line) <= set("|-: "):
            continue
        rows.append({k: c for k, c in zip(header, cells) if k})
    return rows


def regressions(row: dict, committed: list[dict]) -> list[str]:
    key = tuple(_fmt(k, row.get(k)) for k in KEY_COLS)
    out = []
    for old in committed:
        if tuple(old.get(k) for k in KEY_COLS) != key:
            continue
        for k, label in (("fps", "end-to-end"), ("fps_steady", "steady-state")):
            try:
                old_fps = float(old[k])
            except (KeyError, ValueError):
                continue
            if old_fps > REGRESSION * row[k]:
                out.append(f"REGRESSION: {' / '.join(key)}: {label} {1e3 / row[k]:.0f} ms/frame vs "
                           f"{1e3 / old_fps:.0f} in the committed table (+{100 * (old_fps / row[k] - 1):.0f} %)")
    return out


def write_table(path: Path, new: dict, cmd: str, machine: str, rev: str) -> None:
    """Replace (or add) ``new``'s row in the table at ``path``, keeping the other rows."""
    rows = parse_table(path.read_text()) if path.exists() else []
    key = tuple(_fmt(k, new.get(k)) for k in KEY_COLS)
    cells = {k: _fmt(k, new.get(k)) for k, _ in COLS}
    cells["note"] = f"`{cmd}` at {rev}, median of {new.get('repeats', 1)}"
    kept = [r for r in rows if tuple(r.get(k) for k in KEY_COLS) != key]
    lines = [
        "# SLAM benchmark",
        "",
        "Written by `python -m experiments.bench_slam` (see its docstring for what each column",
        "measures); one row per sequence / resolution / frames / depth / configuration, each with",
        "the command and commit that made it. FPS end to end includes compilation; 'steady' is",
        "the median per-frame time over the second half of the run. ms/frame columns are the",
        "driver's phase totals over the frames (the closing refinement is in 'map').",
        "",
        f"Machine of the latest row: {machine}.",
        "",
        "| " + " | ".join(label for _, label in COLS) + " | command |",
        "|" + "---|" * (len(COLS) + 1),
    ]
    for r in kept + [cells]:
        lines.append("| " + " | ".join(r.get(k, "-") for k, _ in COLS) + f" | {r.get('note', '-')} |")
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_slam", description=__doc__.split("\n")[0])
    p.add_argument("--seq", default="fr3_teddy")
    p.add_argument("--data", default=None)
    p.add_argument("--depth", default="sensor")
    p.add_argument("--config", default=None)
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE")
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--name", default=None, help="the row's configuration label (default: config file + --set)")
    p.add_argument("--repeats", type=int, default=1, help="runs, each in a fresh process; the median is reported")
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "bench_slam.md")
    p.add_argument("--no-write", action="store_true", help="print the row, leave the table alone")
    p.add_argument("--warm-cache", action="store_true",
                   help="measure with a warm persistent compilation cache (udgs_jax.compile_cache): one unmeasured "
                   "run fills a fresh cache first, as a user's second run of a configuration; without it every run "
                   "compiles from scratch (the cache off)")
    p.add_argument("--json", dest="json_out", default=None, help=argparse.SUPPRESS)  # a child's result
    args = p.parse_args(argv)

    from experiments.bench_render import git_rev, load_note, machine

    if args.json_out:  # a child process: one run, its row as JSON
        from udgs_jax.compile_cache import enable

        enable()  # the parent sets UDGS_JAX_COMPILE_CACHE: off, or the warm cache's folder
        Path(args.json_out).write_text(json.dumps(bench_once(args)))
        return 0
    print(f"machine: {machine()}; {load_note()}", flush=True)
    rows = []
    child_argv = [a for a in (argv if argv is not None else sys.argv[1:]) if a != "--warm-cache"]
    env = dict(os.environ, UDGS_JAX_COMPILE_CACHE="off")
    if args.warm_cache:
        import tempfile

        env["UDGS_JAX_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="bench_slam_cache_")
        print(f"filling the compilation cache {env['UDGS_JAX_COMPILE_CACHE']} (one unmeasured run)", flush=True)
        tmp = Path(f"/tmp/bench_slam_{os.getpid()}_fill.json")
        subprocess.run([sys.executable, "-m", "experiments.bench_slam", *child_argv, "--json", str(tmp)],
                       check=True, cwd=REPO, env=env)
        tmp.unlink()
    for k in range(args.repeats):
        tmp = Path(f"/tmp/bench_slam_{os.getpid()}_{k}.json")
        # a fresh process per repeat: compilation counted every time (or loaded from the warm cache)
        subprocess.run([sys.executable, "-m", "experiments.bench_slam", *child_argv, "--json", str(tmp)],
                       check=True, cwd=REPO, env=env)
        rows.append(json.loads(tmp.read_text()))
        tmp.unlink()
        r = rows[-1]
        print(f"run {k + 1}/{args.repeats}: {r['fps']:.2f} FPS end to end, {r['fps_steady']:.2f} steady; "
              f"track {r['track_ms']:.0f} / map {r['map_ms']:.0f} / host {r['host_ms']:.0f} / depth "
              f"{r['depth_ms']:.0f} ms per frame; compile {r['compile_s']:.1f} s; peak {r['peak_rss_mb']:.0f} MB; "
              f"ATE Sim(3) {_fmt('ate_sim3_cm', r.get('ate_sim3_cm'))} cm; closing refinement {r['refine_s']:.1f} s",
              flush=True)
        print("  compile time by program (s, compilations): "
              + ", ".join(f"{name} {sec:.1f} ({n})" for name, sec, n in r["compile_top"]), flush=True)
    row = median_row(rows)
    try:
        committed = parse_table(subprocess.check_output(
            ["git", "show", f"HEAD:{args.out.resolve().relative_to(REPO).as_posix()}"], text=True,
            stderr=subprocess.DEVNULL, cwd=REPO))
    except (subprocess.CalledProcessError, ValueError):
        committed = []
    warnings = regressions(row, committed)
    for w in warnings:
        print(f"WARNING {w}", flush=True)
    if not committed:
        print("(no committed table to compare with)")
    elif not warnings:
        print(f"no more than {100 * (REGRESSION - 1):.0f} % slower than the committed table (or no such row there)")
    print(json.dumps({k: row.get(k) for k, _ in COLS}, default=float))
    if not args.no_write:
        cmd = "python -m experiments.bench_slam " + " ".join(child_argv)
        write_table(args.out, row, cmd, f"{machine()}; {load_note()}", git_rev())
        print(f"table: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
