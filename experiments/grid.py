"""Run a grid of SLAM runs (sequences x depth sources x configs x seeds) as Ray tasks.

    python -m experiments.grid GRID.yaml [--address auto|ray://HOST:10001] [--sequential]
        [--only NAME ...] [--force] [--table-only] [--dry-run] [--out-root DIR] [--results FILE.md]
        [--cpus-per-run N] [--gpus-per-run N] [--num-cpus N]

Each run is one ``python -m experiments.tum ARGS --out <out_root>/<name>`` subprocess (its
own JAX, memory and log: a crash fails one run, not the grid), launched as a Ray task with
the resources the grid declares (``num_cpus``, ``num_gpus``). By default Ray starts a local
instance; ``--address`` joins a cluster (every node needs this repository and the data at
the same paths, e.g. a shared file system). ``--sequential`` runs the same tasks one after
another in this process, without Ray.

A run whose ``metrics.json`` carries the same grid hash (its experiments.tum arguments,
environment and config file contents) is not repeated (``--force`` repeats it). A run
that fails is a row that says why (the last ``error:`` line of its log, or the exit
status). Results: one Markdown table (``results``) and a JSON with every row next to it.

Grid file (YAML)::

    title: SLAM results grid
    out_root: experiments/out/grid          # run outputs: <out_root>/<name>/
    results: experiments/out/grid/grid.md   # table; grid.json beside it
    resources: {cpus: 1, gpus: 0}           # per run (Ray task); a config may override
    env: {UDGS_NUM_THREADS: 1}              # environment of every run
    args: [--max-frames, 50]                # experiments.tum arguments of every run
    name: "{seq}-{depth}-{config}"          # run name ('-s{seed}' added when seeds are listed)
    grid:                                   # one product, or a list of products (their union)
      - sequences: [fr1_xyz, fr3_teddy]
        depths: [sensor, fastdepth]
        configs:
          - {name: default, file: experiments/configs/default.yaml}
          - {name: default-nofilter, file: experiments/configs/default.yaml, args: [--no-filter],
             set: {iqr_k: 1.5}, resources: {cpus: 2}}
        seeds: [0, 1]                       # optional
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Optional

REPO = Path(__file__).resolve().parents[1]
LOG_NAME = "grid_log.txt"


class GridError(ValueError):
    """A grid file that cannot be expanded (names the file and the key)."""


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One SLAM run of a grid.

    argv: the experiments.tum arguments without ``--out``; out: its output folder; env:
    extra environment; cpus / gpus: the Ray task's resources; hash: what decides whether a
    finished run can be reused.
    """

    name: str
    seq: str
    depth: str
    config: str
    seed: Optional[int]
    argv: tuple
    out: str
    env: tuple
    cpus: float
    gpus: float
    hash: str

    def command(self) -> list[str]:
        return [sys.executable, "-m", "experiments.tum", *self.argv, "--out", self.out, "--no-progress"]


def _set_arg(key: str, value: Any) -> str:
    # experiments.tum reads each value with yaml.safe_load: emit YAML that reads back equal.
    import yaml

    text = value if isinstance(value, str) and yaml.safe_load(value) == value else json.dumps(value)
    return f"{key}={text}"


def _as_list(v, what: str, path: Path) -> list:
    if v is None:
        return []
    if isinstance(v, (str, int, float)):
        return [v]
    if not isinstance(v, list):
        raise GridError(f"{path}: '{what}' must be a list, got {type(v).__name__}")
    return v


def _file_digest(p: Path) -> str:
    try:
        return hashlib.sha256(p.read_bytes()).hexdigest()
    except OSError:
        return "missing"


def run_hash(argv: list[str], env: dict, repo: Path) -> str:
    """sha256 (16 hex) of the run's arguments, environment and the contents of the config
    file it names: a changed argument or config file reruns; code changes do not (--force)."""
    cfg = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--config"]
    blob = json.dumps({"argv": list(argv), "env": sorted(env.items()),
                       "config_files": {c: _file_digest(repo / c if not Path(c).is_absolute() else Path(c)) for c in cfg}},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_grid(path: Path, out_root: Optional[Path] = None, cpus: Optional[float] = None,
              gpus: Optional[float] = None, repo: Path = REPO) -> tuple[dict, list[RunSpec]]:
    """Expand a grid file into run specs (in file order; duplicates of a name are errors).

    Raises:
        GridError: a missing file, an unknown key, a config entry without ``name``, or two
            runs with one name.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise GridError(f"{path}: grid file not found")
    try:
        g = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise GridError(f"{path}: not YAML: {str(e).splitlines()[0]}") from None
    known = {"title", "out_root", "results", "resources", "env", "args", "name", "grid", "notes"}
    unknown = set(g) - known
    if unknown:
        raise GridError(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    root = Path(out_root or g.get("out_root", "experiments/out/grid"))
    res = g.get("resources") or {}
    base_cpus = float(cpus if cpus is not None else res.get("cpus", 1))
    base_gpus = float(gpus if gpus is not None else res.get("gpus", 0))
    env = {str(k): str(v) for k, v in (g.get("env") or {}).items()}
    common = [str(a) for a in _as_list(g.get("args"), "args", path)]
    template = g.get("name", "{seq}-{depth}-{config}")
    blocks = g.get("grid")
    if blocks is None:
        raise GridError(f"{path}: no 'grid' (sequences x depths x configs [x seeds])")
    blocks = blocks if isinstance(blocks, list) else [blocks]
    specs: list[RunSpec] = []
    seen: dict[str, int] = {}
    for bi, b in enumerate(blocks):
        if not isinstance(b, dict):
            raise GridError(f"{path}: grid entry {bi} is not a mapping")
        bad = set(b) - {"sequences", "depths", "configs", "seeds"}
        if bad:
            raise GridError(f"{path}: grid entry {bi}: unknown keys {sorted(bad)}")
        seqs = _as_list(b.get("sequences"), "sequences", path)
        depths = _as_list(b.get("depths", ["sensor"]), "depths", path)
        configs = _as_list(b.get("configs", [{"name": "default"}]), "configs", path)
        seeds = _as_list(b.get("seeds"), "seeds", path) or [None]
        if not seqs:
            raise GridError(f"{path}: grid entry {bi} has no sequences")
        cfgs = []
        for c in configs:
            if isinstance(c, str):
                c = {"name": Path(c).stem, "file": c}
            if not isinstance(c, dict) or "name" not in c:
                raise GridError(f"{path}: grid entry {bi}: each config needs a 'name' (and 'file', 'args', 'set')")
            badc = set(c) - {"name", "file", "args", "set", "resources"}
            if badc:
                raise GridError(f"{path}: config {c['name']!r}: unknown keys {sorted(badc)}")
            cfgs.append(c)
        for seq in seqs:
            for depth in depths:
                for c in cfgs:
                    for seed in seeds:
                        argv = ["--seq", str(seq), "--depth", str(depth)]
                        if c.get("file"):
                            argv += ["--config", str(c["file"])]
                        argv += common + [str(a) for a in _as_list(c.get("args"), "args", path)]
                        if c.get("set"):
                            argv += ["--set", *(_set_arg(k, v) for k, v in c["set"].items())]
                        if seed is not None:
                            argv += ["--seed", str(int(seed))]
                        # a sequence given as a path is named by its folder (the run's output
                        # folder is out_root/name: a path there would put it beside the data)
                        name = template.format(seq=Path(str(seq)).name, depth=Path(str(depth).split(":")[0]).name,
                                               config=c["name"])
                        if seed is not None:
                            name += f"-s{int(seed)}"
                        if name in seen:
                            raise GridError(f"{path}: two runs named {name!r} (grid entries {seen[name]} and {bi})")
                        seen[name] = bi
                        r = c.get("resources") or {}
                        n_cpus = float(cpus if cpus is not None else r.get("cpus", base_cpus))
                        # The rasterizer's threads follow the task's CPUs unless the grid
                        # sets them; its sums are deterministic per thread count, so the
                        # count is part of the run (and of its hash).
                        run_env = {"UDGS_NUM_THREADS": str(max(1, int(n_cpus))), **env}
                        specs.append(RunSpec(
                            name=name, seq=str(seq), depth=str(depth), config=str(c["name"]), seed=seed,
                            argv=tuple(argv), out=str(root / name), env=tuple(sorted(run_env.items())),
                            cpus=n_cpus, gpus=float(gpus if gpus is not None else r.get("gpus", base_gpus)),
                            hash=run_hash(argv, run_env, repo),
                        ))
    # Rows grouped by sequence (in order of first appearance), file order within.
    first = {}
    for s_ in specs:
        first.setdefault(s_.seq, len(first))
    specs.sort(key=lambda s_: first[s_.seq])
    meta = {"title": g.get("title", path.stem), "file": str(path), "out_root": str(root),
            "results": str(g.get("results", root / f"{path.stem}.md")), "notes": g.get("notes")}
    return meta, specs


# ---------------------------------------------------------------------------------------
# Running one run (in a Ray worker or in this process)


def finished(spec: RunSpec) -> Optional[dict]:
    """The metrics of a finished run with the same hash, else None."""
    f = Path(spec.out) / "metrics.json"
    try:
        m = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    return m if (m.get("grid") or {}).get("hash") == spec.hash else None


def _reason(log: Path, rc: int) -> str:
    """Why a run failed: its last 'error:' line, else the last line of the log."""
    try:
        lines = [s.strip() for s in log.read_text(errors="replace").splitlines() if s.strip()]
    except OSError:
        lines = []
    errs = [s for s in lines if s.startswith(("error:", "config error:")) or "Error:" in s]
    last = errs[-1] if errs else (lines[-1] if lines else "no output")
    return f"exit {rc}: {last[:300]}"


def execute(spec: RunSpec, repo: str, timeout: Optional[float] = None) -> dict:
    """Run one spec as a subprocess; returns its row (never raises for a failed run)."""
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / LOG_NAME
    env = dict(os.environ)
    env.update(dict(spec.env))
    env["PYTHONPATH"] = os.pathsep.join([repo, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t0 = time.perf_counter()
    try:
        with open(log, "w") as f:
            f.write("$ " + shlex.join(spec.command()[1:]) + "\n")
            f.flush()
            rc = subprocess.run(spec.command(), cwd=repo, env=env, stdout=f, stderr=subprocess.STDOUT,
                                timeout=timeout).returncode
    except subprocess.TimeoutExpired:
        return _row(spec, "failed", f"timed out after {timeout:.0f} s", None, time.perf_counter() - t0)
    except OSError as e:
        return _row(spec, "failed", f"could not start: {e}", None, time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    if rc != 0:
        return _row(spec, "failed", _reason(log, rc), None, wall)
    f = out / "metrics.json"
    try:
        m = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        return _row(spec, "failed", f"exit 0 but no readable metrics.json ({e})", None, wall)
    m["grid"] = {"name": spec.name, "hash": spec.hash, "argv": list(spec.argv), "task_wall_s": wall,
                 "host": platform.node()}
    tmp = f.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(m, indent=1, default=float))
    os.replace(tmp, f)
    return _row(spec, "ok", None, m, wall)


SUMMARY_KEYS = ("frames", "resolution", "depth", "filter", "ate_sim3_all_cm", "ate_se3_all_cm", "ate_sim3_keyframes_cm",
                "sim3_scale_all", "rpe_ratio_1frame", "ate_se3_tracked_cm", "sim3_scale_tracked",
                "rpe_ratio_1frame_tracked", "psnr", "ssim", "lpips", "psnr_kf", "ssim_kf", "lpips_kf", "fps",
                "wall_s", "keyframes", "gaussians")


def _row(spec: RunSpec, status: str, reason: Optional[str], m: Optional[dict], wall: Optional[float]) -> dict:
    row = {"name": spec.name, "status": status, "reason": reason, "seq": spec.seq, "depth": spec.depth,
           "config": spec.config, "seed": spec.seed, "hash": spec.hash, "task_wall_s": wall,
           "command": "python -m experiments.tum " + shlex.join([*spec.argv, "--out", spec.out])}
    if m is not None:
        row["metrics"] = {k: m.get(k) for k in SUMMARY_KEYS}
    return row


# ---------------------------------------------------------------------------------------
# Executors


def run_sequential(specs: list[RunSpec], repo: Path, timeout: Optional[float] = None, echo=print) -> list[dict]:
    rows = []
    for s in specs:
        echo(f"== {s.name}: started")
        rows.append(execute(s, str(repo), timeout))
        echo(_progress(rows[-1]))
    return rows


def run_ray(specs: list[RunSpec], repo: Path, address: Optional[str] = None, num_cpus: Optional[int] = None,
            timeout: Optional[float] = None, echo=print) -> list[dict]:
    """Each spec as one Ray task; rows in the order of ``specs``. A task that dies (worker
    crash, node lost) becomes a failed row."""
    try:
        import ray
    except ImportError:
        raise SystemExit("error: Ray is not installed: pip install 'udgs-jax[grid]' (or run with --sequential)") from None
    started_here = not ray.is_initialized()
    if started_here:
        kw: dict = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            kw["address"] = address
            # Workers on other nodes import this module from the same path (shared FS).
            kw["runtime_env"] = {"env_vars": {"PYTHONPATH": str(repo)}}
        else:
            # A fresh local instance: never join a cluster someone else started with
            # `ray start` on this machine (what address=None would do).
            kw["address"] = "local"
            if num_cpus:
                kw["num_cpus"] = num_cpus
        ray.init(**kw)
    # Rows are built by execute() inside the worker; resources are per task.
    task = ray.remote(max_retries=0)(execute)
    refs = {}
    for s in specs:
        opts = {"num_cpus": s.cpus, "name": s.name}
        if s.gpus:
            opts["num_gpus"] = s.gpus
        refs[task.options(**opts).remote(s, str(repo), timeout)] = s
    rows: dict[str, dict] = {}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                s = refs[r]
                try:
                    rows[s.name] = ray.get(r)
                except Exception as e:  # RayTaskError, WorkerCrashedError, ...
                    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                    rows[s.name] = _row(s, "failed", f"Ray task failed: {type(e).__name__}: {first[:300]}", None, None)
                echo(_progress(rows[s.name]))
    finally:
        if started_here:
            ray.shutdown()
    return [rows[s.name] for s in specs]


def _progress(row: dict) -> str:
    if row["status"] == "ok":
        m = row.get("metrics") or {}
        return f"== {row['name']}: ok in {row['task_wall_s']:.0f} s (ATE Sim(3) {_fmt(m.get('ate_sim3_all_cm'), '.2f')} cm)"
    return f"== {row['name']}: {row['status']}" + (f" ({row['reason']})" if row.get("reason") else "")


# ---------------------------------------------------------------------------------------
# Table


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def table(rows: list[dict]) -> list[str]:
    lines = [
        "| run | status | frames | res | depth | filter | ATE Sim(3) all cm | ATE SE(3) all cm | ATE Sim(3) KF cm | "
        "PSNR | SSIM | LPIPS | FPS | KF | Gaussians |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["status"] not in ("ok", "cached"):
            why = (r.get("reason") or "").replace("|", "\\|")
            lines.append(f"| {r['name']} | {r['status']}{': ' + why if why else ''} | | | {r['depth']} | | | | | | | | | | |")
            continue
        m = r.get("metrics") or {}
        res = "x".join(str(v) for v in m.get("resolution") or [])
        lines.append(
            f"| {r['name']} | {r['status']} | {m.get('frames')} | {res} | {m.get('depth')} | "
            f"{'on' if m.get('filter') else 'off'} | {_fmt(m.get('ate_sim3_all_cm'), '.2f')} | "
            f"{_fmt(m.get('ate_se3_all_cm'), '.2f')} | {_fmt(m.get('ate_sim3_keyframes_cm'), '.2f')} | "
            f"{_fmt(m.get('psnr'), '.2f')} | {_fmt(m.get('ssim'), '.3f')} | {_fmt(m.get('lpips'), '.3f')} | "
            f"{_fmt(m.get('fps'), '.2f')} | {m.get('keyframes')} | {m.get('gaussians')} |"
        )
    return lines


def _git_rev(repo: Path) -> str:
    try:
        return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], cwd=repo, text=True,
                                       stderr=subprocess.DEVNULL).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    from importlib.metadata import PackageNotFoundError, version

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        jv = version("jax")
    except PackageNotFoundError:
        jv = "?"
    return f"{cpu}, {os.cpu_count()} cores visible, jax {jv}"


def write_results(meta: dict, rows: list[dict], results: Path, executor: str, wall: Optional[float]) -> None:
    results.parent.mkdir(parents=True, exist_ok=True)
    head = [f"# {meta['title']}", "",
            f"Made by `python -m experiments.grid {meta['file']}` ({executor}; commit {_git_rev(REPO)}); machine: "
            f"{machine()}." + (f" Grid wall time {wall:.0f} s." if wall is not None else ""),
            "Every row is one `python -m experiments.tum` run (commands below); 'cached' rows were finished",
            "earlier with the same arguments and config file. FPS is end to end (compilation included).", ""]
    if meta.get("notes"):
        head += [str(meta["notes"]).strip(), ""]
    body = table(rows) + ["", "Commands:", ""] + [f"- {r['name']}: `{r['command']}`" for r in rows]
    results.write_text("\n".join(head + body) + "\n")
    js = results.with_suffix(".json")
    js.write_text(json.dumps({"title": meta["title"], "grid": meta["file"], "executor": executor, "commit": _git_rev(REPO),
                              "machine": machine(), "wall_s": wall, "rows": rows}, indent=1, default=float))


# ---------------------------------------------------------------------------------------
# CLI


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.grid", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("grid", type=Path, help="grid file (YAML)")
    p.add_argument("--address", default=None, help="Ray cluster to join ('auto', or ray://HOST:10001); default: local")
    p.add_argument("--sequential", action="store_true", help="run one after another in this process, without Ray")
    p.add_argument("--only", nargs="*", default=None, metavar="NAME", help="run only these runs (the table lists all)")
    p.add_argument("--force", action="store_true", help="rerun finished runs too")
    p.add_argument("--table-only", action="store_true", help="run nothing; table from the finished runs")
    p.add_argument("--dry-run", action="store_true", help="print the runs and whether each would run")
    p.add_argument("--out-root", type=Path, default=None, help="override the grid's out_root")
    p.add_argument("--results", type=Path, default=None, help="override the grid's results (Markdown; .json beside)")
    p.add_argument("--cpus-per-run", type=float, default=None, help="override each run's CPUs (Ray num_cpus)")
    p.add_argument("--gpus-per-run", type=float, default=None, help="override each run's GPUs (Ray num_gpus)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per run before it is failed")
    args = p.parse_args(argv)
    try:
        meta, specs = load_grid(args.grid, args.out_root, args.cpus_per_run, args.gpus_per_run)
    except GridError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    names = [s.name for s in specs]
    if args.only:
        unknown = sorted(set(args.only) - set(names))
        if unknown:
            print(f"error: --only: no runs named {unknown}; runs: {', '.join(names)}", file=sys.stderr)
            return 2
    selected = [s for s in specs if not args.only or s.name in args.only]
    rows: dict[str, dict] = {}
    todo = []
    for s in specs:
        m = finished(s)
        if m is not None and not (args.force and s in selected):
            rows[s.name] = _row(s, "cached", None, m, (m.get("grid") or {}).get("task_wall_s"))
        elif s in selected and not args.table_only:
            todo.append(s)
        else:
            rows[s.name] = _row(s, "not run", None, None, None)
    if args.dry_run:
        for s in specs:
            state = "run" if s in todo else rows[s.name]["status"]
            print(f"{s.name:40s} {state:8s} cpus={s.cpus:g} gpus={s.gpus:g}  {shlex.join(s.argv)}")
        return 0
    executor = "sequential" if args.sequential else f"Ray ({args.address or 'local'})"
    wall = None
    if todo:
        print(f"{len(todo)} runs to do, {sum(r['status'] == 'cached' for r in rows.values())} cached; {executor}", flush=True)
        t0 = time.perf_counter()
        if args.sequential:
            done = run_sequential(todo, REPO, args.timeout)
        else:
            done = run_ray(todo, REPO, args.address, args.num_cpus, args.timeout)
        wall = time.perf_counter() - t0
        rows.update({r["name"]: r for r in done})
        print(f"grid: {len(todo)} runs in {wall:.1f} s ({executor})", flush=True)
    ordered = [rows[n] for n in names]
    results = Path(args.results or meta["results"])
    write_results(meta, ordered, results, executor, wall)
    print(f"wrote {results} and {results.with_suffix('.json')}")
    failed = [r["name"] for r in ordered if r["status"] == "failed"]
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
