"""Render benchmark: forward, forward+backward and pose-jacfwd milliseconds of ``udgs_jax.render``.

    python -m experiments.bench_render [--quick] [--baseline REV] [--out experiments/results/bench_render.md]

Two scenes of N Gaussians spread uniformly over the frustum between 1.5 and 4 m, opacity
0.3-0.9: "small" splats (sigma 1-2.5 px, the committed table's scene) and "large" ones
(sigma 2-4 px). Forward+backward is ``grad`` of an L1-style loss w.r.t. means, scales,
quats, colours, opacities and the pose tangent, i.e. what a tracking + mapping iteration
costs. Timings are the median of ``--repeats`` calls after a warm-up (compilation excluded).

``--baseline REV`` also builds the CPU kernel of git revision REV (g++ with the CMake
flags, cached in the temp folder), registers it under other FFI target names, and times
both kernels in this process, alternating calls, so that a shared machine's load hits
both alike; the table then has both and the speed-up.

The numbers are compared with the committed table (``git show HEAD:<out>``): a row more
than 20 % slower than there is printed as a REGRESSION warning (and noted in the table).

The same run times the dense pure-JAX reference (every pixel against every Gaussian) on
a scene small enough for it to finish, and gsplat's CPU-capable PyTorch stages where gsplat
and torch are installed, and reports the ratios.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import platform
import re
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax import Camera, render
from udgs_jax.geometry import retract
from udgs_jax.splatting import render_reference

TUM_FR3 = Camera(535.4, 539.2, 320.1, 247.6, 640, 480)
SCENES = {"small": (1.0, 2.5), "large": (2.0, 4.0)}  # sigma in pixels
REGRESSION = 1.2  # slower than the committed table by more than this factor: warn


def make_scene(n: int, cam: Camera, seed: int = 0, sigma_px: tuple = (1.0, 2.5)):
    """``n`` Gaussians spread over the view of ``cam``, ``sigma_px`` pixels in size; float32."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(1.5, 4.0, n)
    u = rng.uniform(0, cam.width, n)
    v = rng.uniform(0, cam.height, n)
    x = (u - cam.cx) * z / cam.fx
    y = (v - cam.cy) * z / cam.fy
    sigma_px = rng.uniform(*sigma_px, (n, 1))
    scales = sigma_px * z[:, None] / cam.fx * rng.uniform(0.7, 1.3, (n, 3))
    quats = rng.normal(size=(n, 4))
    colors = rng.uniform(0, 1, (n, 3))
    opac = rng.uniform(0.3, 0.9, n)
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return f(np.c_[x, y, z]), f(scales), f(quats), f(colors), f(opac)


def _time(fn, args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile + warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def make_fns(cam: Camera, renderer=render):
    def fwd(means, scales, quats, colors, opac, tau):
        out = renderer(means, scales, quats, colors, opac, cam, retract(tau, jnp.eye(4)))
        return out.color, out.depth, out.alpha

    def loss(means, scales, quats, colors, opac, tau, target):
        out = renderer(means, scales, quats, colors, opac, cam, retract(tau, jnp.eye(4)))
        return jnp.mean(jnp.abs(out.color - target)) + 0.1 * jnp.mean(jnp.abs(out.depth - 2.0))

    return jax.jit(fwd), jax.jit(jax.grad(loss, argnums=tuple(range(6))))


def make_jvp_fn(cam: Camera):
    """Forward mode w.r.t. the pose: ``jacfwd`` over the 6-vector tangent, i.e. the primal
    images and 6 tangent images from one forward and one 6-tangent JVP kernel call (what a
    Gauss-Newton tracking step needs)."""
    def fwd(means, scales, quats, colors, opac, tau):
        out = render(means, scales, quats, colors, opac, cam, retract(tau, jnp.eye(4)))
        return out.color, out.depth, out.alpha

    return jax.jit(jax.jacfwd(fwd, argnums=5))


def _time_pair(fns: list, args, repeats: int) -> list[float]:
    """Median ms of each function, calls alternating between them (after a warm-up each)."""
    for fn in fns:
        jax.block_until_ready(fn(*args))
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            ts.append(time.perf_counter() - t0)
    return [1e3 * statistics.median(ts) for ts in times]


# ---------------------------------------------------------------------------------------
# A baseline kernel from another git revision, loaded next to the current one


# Hidden visibility as the CMake build: the baseline's inline functions and statics (a scratch
# free list of another layout) must not bind to the current module's of the same name.
_CXX_FLAGS = ["-O3", "-fno-math-errno", "-fno-trapping-math", "-march=native", "-std=c++17", "-fPIC", "-shared",
              "-fvisibility=hidden", "-fvisibility-inlines-hidden"]


def load_baseline(rev: str) -> str:
    """Build ffi/ of git revision ``rev`` (as CMake does) and register its CPU targets under
    ``"<prefix>" + name``; returns the prefix."""
    sha = subprocess.check_output(["git", "rev-parse", "--short", rev], text=True).strip()
    out = Path(tempfile.gettempdir()) / f"udgs_kernel_{sha}"
    so = out / "_rasterizer_cpu.so"
    if not so.exists():
        out.mkdir(parents=True, exist_ok=True)
        # the two sources and every header of ffi/ at that revision (thread_pool.h, ffi_targets.h, ...)
        files = subprocess.check_output(["git", "ls-tree", "--name-only", sha, "ffi/"], text=True).split()
        for f in ["module.cc", "rasterize_cpu.cc"] + [Path(h).name for h in files if h.endswith(".h")]:
            (out / f).write_bytes(subprocess.check_output(["git", "show", f"{sha}:ffi/{f}"]))
        cmd = [os.environ.get("CXX", "c++"), *_CXX_FLAGS, f"-I{jax.ffi.include_dir()}",
               f"-I{sysconfig.get_paths()['include']}", str(out / "module.cc"), str(out / "rasterize_cpu.cc"),
               "-o", str(so), "-lpthread"]
        print(f"building the baseline kernel of {sha}: {' '.join(cmd)}", flush=True)
        subprocess.run(cmd, check=True, capture_output=True)
    spec = importlib.util.spec_from_file_location(f"udgs_baseline_{sha}._rasterizer_cpu", so)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    prefix = f"baseline_{sha}_"
    for name, capsule in module.registrations().items():
        jax.ffi.register_ffi_target(prefix + name, capsule, platform="cpu")
    return prefix


@contextlib.contextmanager
def kernel_targets(prefix: str):
    """While active, newly traced render calls lower to the FFI targets ``prefix + name``."""
    r = sys.modules["udgs_jax.splatting.rasterize"]
    saved = r.FWD_TARGET, r.BWD_TARGET, r.JVP_TARGET
    r.FWD_TARGET, r.BWD_TARGET, r.JVP_TARGET = (prefix + t for t in saved)
    try:
        yield
    finally:
        r.FWD_TARGET, r.BWD_TARGET, r.JVP_TARGET = saved


def bench_ours(cam: Camera, n: int, repeats: int, sigma_px=SCENES["small"], baseline: str | None = None) -> dict:
    """Forward, forward+backward and 6-tangent jacfwd ms of the current kernel (and of the
    baseline's, timed alternately with it, if given)."""
    scene = make_scene(n, cam, sigma_px=sigma_px)
    tau = jnp.zeros(6, jnp.float32)
    target = jnp.full((cam.height, cam.width, 3), 0.5, jnp.float32)
    variants = [""] + ([baseline] if baseline else [])
    fns = []
    for prefix in variants:
        with kernel_targets(prefix) if prefix else contextlib.nullcontext():
            fwd, grad = make_fns(cam)
            jvp = make_jvp_fn(cam)
            # compile now, while the targets are swapped
            jax.block_until_ready((fwd(*scene, tau), grad(*scene, tau, target), jvp(*scene, tau)))
        fns.append((fwd, grad, jvp))
    out = fns[0][0](*scene, tau)
    info = render(*scene, cam, jnp.eye(4))
    r = {
        "coverage": float(jnp.mean(out[2])),
        "visible": int(jnp.sum(info.visible)),
        "mean_radius": float(jnp.mean(info.radii[info.radii > 0])),
    }
    for key, i, args in (("fwd_ms", 0, (*scene, tau)), ("fwdbwd_ms", 1, (*scene, tau, target)),
                         ("jvp6_ms", 2, (*scene, tau))):
        ts = _time_pair([f[i] for f in fns], args, repeats)
        r[key] = ts[0]
        if baseline:
            r["base_" + key] = ts[1]
    return r


def bench_reference(cam: Camera, n: int, repeats: int) -> dict:
    scene = make_scene(n, cam)
    tau = jnp.zeros(6, jnp.float32)
    target = jnp.full((cam.height, cam.width, 3), 0.5, jnp.float32)
    fwd_r, grad_r = make_fns(cam, render_reference)
    fwd, grad = make_fns(cam)
    return {
        "ours_fwd_ms": _time(fwd, (*scene, tau), repeats),
        "ours_fwdbwd_ms": _time(grad, (*scene, tau, target), repeats),
        "ref_fwd_ms": _time(fwd_r, (*scene, tau), max(1, repeats // 3)),
        "ref_fwdbwd_ms": _time(grad_r, (*scene, tau, target), max(1, repeats // 3)),
    }


def bench_gsplat(cam: Camera, n: int, repeats: int) -> dict:
    """gsplat's pure-PyTorch stages on the CPU (projection, tile intersection, blending)."""
    try:
        import torch
        from gsplat.cuda import _torch_impl as G
    except Exception as e:  # noqa: BLE001
        return {"error": f"gsplat/torch not importable: {e}"}
    torch.set_num_threads(os.cpu_count() or 1)
    means, scales, quats, colors, opac = (torch.tensor(np.asarray(a)) for a in make_scene(n, cam))
    K = torch.tensor(cam.K, dtype=torch.float32)[None]
    view = torch.eye(4)[None]
    tiles_x, tiles_y = (cam.width + 15) // 16, (cam.height + 15) // 16

    def project():
        covars, _ = G._quat_scale_to_covar_preci(quats, scales, compute_covar=True, compute_preci=False)
        radii, means2d, depths, conics, _ = G._fully_fused_projection(means, covars, view, K, cam.width, cam.height)
        return radii, means2d, depths, conics

    def isect():
        radii, means2d, depths, conics = project()
        return G._isect_tiles(means2d, radii, depths, 16, tiles_x, tiles_y)

    def timed(fn):
        fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return 1e3 * statistics.median(ts)

    res = {"project_ms": timed(project), "project_isect_ms": timed(isect)}
    try:
        radii, means2d, depths, conics = project()
        _, isect_ids, flatten_ids = G._isect_tiles(means2d, radii, depths, 16, tiles_x, tiles_y)
        offsets = G._isect_offset_encode(isect_ids, 1, tiles_x, tiles_y)
        G._rasterize_to_pixels(means2d, conics, colors[None], opac[None], cam.width, cam.height, 16, offsets,
                               flatten_ids)
        res["blend"] = "ran"
    except Exception as e:  # noqa: BLE001
        res["blend_error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:160]}"
    return res


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    threads = os.environ.get("UDGS_NUM_THREADS", str(os.cpu_count()))
    return f"{cpu}, {os.cpu_count()} cores visible, kernel threads {threads}, jax {jax.__version__} ({jax.default_backend()})"


def load_note() -> str:
    """The machine's load average against its cores: other work skews wall-clock timings."""
    try:
        l1, l5, _ = os.getloadavg()
    except OSError:
        return "load unknown"
    cores = os.cpu_count() or 1
    note = "shared with other work, timings noisy" if l5 > 0.5 * cores else "mostly idle"
    return f"load average {l1:.1f} (1 min) / {l5:.1f} (5 min) on {cores} cores: {note}"


def git_rev() -> str:
    try:
        rev = subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], text=True).strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "ffi", "udgs_jax/splatting"]).returncode
        return rev + (" + uncommitted changes in ffi/ or udgs_jax/splatting/" if dirty else "")
    except Exception:  # noqa: BLE001
        return "unknown"


def committed_rows(path: Path) -> dict:
    """(scene, resolution, N) -> {"fwd_ms", "fwdbwd_ms", "jvp6_ms"} of the table committed at
    HEAD (rows without a scene column are the small-splat scene)."""
    try:
        text = subprocess.check_output(["git", "show", f"HEAD:{path.as_posix()}"], text=True,
                                       stderr=subprocess.DEVNULL)
    except Exception:  # noqa: BLE001
        return {}
    rows = {}
    header = None
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| resolution") or line.startswith("| scene"):
            header = cells
            continue
        if header is None or not line.startswith("|") or set(line) <= set("|-: "):
            if not line.startswith("|"):
                header = None
            continue
        row = dict(zip(header, cells))
        try:
            key = (row.get("scene", "small"), row["resolution"], int(row["N"]))
            vals = {}
            for col, name in (("forward ms", "fwd_ms"), ("forward+backward ms", "fwdbwd_ms"),
                              ("pose jacfwd (6 tangents) ms", "jvp6_ms")):
                if col in row:
                    vals[name] = float(re.match(r"[0-9.]+", row[col]).group())
        except (KeyError, ValueError, AttributeError):
            continue
        rows.setdefault(key, vals)
    return rows


def regressions(rows: list, committed: dict) -> list[str]:
    warnings = []
    for scene, w, h, n, r in rows:
        old = committed.get((scene, f"{w}x{h}", n))
        if not old:
            continue
        for key, label in (("fwd_ms", "forward"), ("fwdbwd_ms", "forward+backward"), ("jvp6_ms", "pose jacfwd")):
            if key in old and r[key] > REGRESSION * old[key]:
                warnings.append(f"REGRESSION: {scene} {w}x{h} N={n} {label} {r[key]:.1f} ms vs {old[key]:.1f} ms "
                                f"in the committed table (+{100 * (r[key] / old[key] - 1):.0f} %)")
    return warnings


def kept_sections(path: Path, titles=("## Per-phase profile",)) -> list[str]:
    """Hand-written sections of the existing table (the callgrind profile) to carry over."""
    if not path.exists():
        return []
    keep, on = [], False
    for line in path.read_text().splitlines():
        if line.startswith("## "):
            on = line.startswith(titles)
        if on:
            keep.append(line)
    return [""] + keep if keep else []


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer sizes and repeats, small-splat scene only (smoke run)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--baseline", metavar="REV", help="also time the CPU kernel of git revision REV, side by side")
    p.add_argument("--out", type=Path, default=Path("experiments/results/bench_render.md"))
    p.add_argument("--no-compare", action="store_true", help="skip the reference and gsplat comparisons")
    args = p.parse_args(argv)

    sizes = [(640, 480), (320, 240)]
    counts = [10_000, 50_000] if args.quick else [10_000, 50_000, 200_000]
    scenes = ["small"] if args.quick else list(SCENES)
    repeats = 3 if args.quick else args.repeats
    baseline = load_baseline(args.baseline) if args.baseline else None
    base_rev = args.baseline and subprocess.check_output(["git", "rev-parse", "--short", args.baseline],
                                                         text=True).strip()
    committed = committed_rows(args.out)
    rows = []
    print(f"machine: {machine()}; {load_note()}")
    for scene in scenes:
        for w, h in sizes:
            cam = TUM_FR3.scaled(w / 640)
            for n in counts:
                r = bench_ours(cam, n, repeats, SCENES[scene], baseline)
                rows.append((scene, w, h, n, r))
                line = (f"{scene:5s} {w}x{h} N={n:>7}: forward {r['fwd_ms']:7.1f} ms  forward+backward "
                        f"{r['fwdbwd_ms']:7.1f} ms  pose jacfwd {r['jvp6_ms']:7.1f} ms")
                if baseline:
                    line += (f"  | {base_rev}: {r['base_fwd_ms']:.1f} / {r['base_fwdbwd_ms']:.1f} / "
                             f"{r['base_jvp6_ms']:.1f} ms")
                print(line + f" (coverage {r['coverage']:.2f}, mean radius {r['mean_radius']:.1f} px)", flush=True)
    warnings = regressions(rows, committed)
    load_factor = None
    if baseline and committed:
        # The baseline kernel against the committed table says how much slower the machine
        # is now than when the table was committed (load from other work).
        ratios = [r["base_" + k] / committed[(sc, f"{w}x{h}", n)][k] for sc, w, h, n, r in rows
                  for k in ("fwd_ms", "fwdbwd_ms") if k in committed.get((sc, f"{w}x{h}", n), {})]
        if ratios:
            load_factor = statistics.median(ratios)
            print(f"the baseline kernel runs {load_factor:.2f}x its committed times here (median): "
                  "regressions below that factor are the machine's, not the kernel's", flush=True)
    for wmsg in warnings:
        print(f"WARNING {wmsg}", flush=True)
    if not committed:
        print("(no committed table to compare with)")
    elif not warnings:
        print(f"no row more than {100 * (REGRESSION - 1):.0f} % slower than the committed table")

    cmd = "python -m experiments.bench_render" + (" --quick" if args.quick else "") + (
        f" --baseline {args.baseline}" if args.baseline else "")
    lines = [
        "# Render benchmark",
        "",
        f"Command: `{cmd}` (commit {git_rev()})",
        "",
        f"Machine: {machine()}",
        "",
        f"Load when run: {load_note()}.",
        "",
        "Scenes: N Gaussians spread over the view at 1.5-4 m, opacity 0.3-0.9, float32; `small`: sigma",
        "1-2.5 px (the scene of the earlier tables), `large`: sigma 2-4 px.",
        "Forward+backward = `grad` of an L1 colour + depth loss w.r.t. means, scales, quats, colours,",
        "opacities and the pose tangent. Pose jacfwd = `jacfwd` of colour, depth and alpha w.r.t. the",
        "6-vector pose tangent (forward kernel + one 6-tangent JVP kernel call).",
        "Median of repeated calls after warm-up (compile excluded).",
    ]
    if baseline:
        lines += [
            f"Baseline: the CPU kernel of commit {base_rev}, built with the same flags and timed in the same",
            "process, calls alternating with the current kernel's (so both see the same machine load).",
        ]
    head = "| scene | resolution | N | forward ms | forward+backward ms | pose jacfwd (6 tangents) ms |"
    sep = "|---|---|---|---|---|---|"
    if baseline:
        head += f" {base_rev} forward ms | {base_rev} forward+backward ms | {base_rev} jacfwd ms | speed-up fwd / fwd+bwd / jacfwd |"
        sep += "---|---|---|---|"
    head += " coverage | visible | mean radius px |"
    sep += "---|---|---|"
    lines += ["", head, sep]
    for scene, w, h, n, r in rows:
        line = f"| {scene} | {w}x{h} | {n} | {r['fwd_ms']:.1f} | {r['fwdbwd_ms']:.1f} | {r['jvp6_ms']:.1f} |"
        if baseline:
            line += (f" {r['base_fwd_ms']:.1f} | {r['base_fwdbwd_ms']:.1f} | {r['base_jvp6_ms']:.1f} | "
                     f"{r['base_fwd_ms'] / r['fwd_ms']:.2f}x / {r['base_fwdbwd_ms'] / r['fwdbwd_ms']:.2f}x / "
                     f"{r['base_jvp6_ms'] / r['jvp6_ms']:.2f}x |")
        line += f" {r['coverage']:.2f} | {r['visible']} | {r['mean_radius']:.1f} |"
        lines.append(line)
    if load_factor is not None:
        lines += ["", f"The baseline kernel ran {load_factor:.2f}x its committed times in this run (median over rows):",
                  "a slowdown against the committed table up to about that factor is the machine's load."]
    lines += ["", "Against the table committed before this run: " + (
        "; ".join(warnings) if warnings else
        (f"no row more than {100 * (REGRESSION - 1):.0f} % slower." if committed else "none committed."))]

    if not args.no_compare:
        cam = Camera(535.4 / 8, 539.2 / 8, 320.1 / 8, 247.6 / 8, 80, 60)
        n = 2000
        r = bench_reference(cam, n, repeats)
        print(f"reference comparison 80x60 N={n}: {r}", flush=True)
        lines += [
            "",
            "## Against the dense pure-JAX reference",
            "",
            "The reference blends every pixel with every Gaussian (`O(N H W)`, and autodiff through a",
            "`scan` keeps `O(N H W)` residuals), so it only finishes on small problems: 80x60, N = 2000.",
            "",
            "| | forward ms | forward+backward ms |",
            "|---|---|---|",
            f"| udgs_jax kernel | {r['ours_fwd_ms']:.2f} | {r['ours_fwdbwd_ms']:.2f} |",
            f"| dense JAX reference | {r['ref_fwd_ms']:.1f} | {r['ref_fwdbwd_ms']:.1f} |",
            f"| ratio | {r['ref_fwd_ms'] / r['ours_fwd_ms']:.0f}x | {r['ref_fwdbwd_ms'] / r['ours_fwdbwd_ms']:.0f}x |",
        ]
        cam = TUM_FR3
        n = 50_000
        g = bench_gsplat(cam, n, 3)
        ours = next(r for (sc, w, h, nn, r) in rows if (sc, w, nn) == ("small", 640, n))
        print(f"gsplat comparison 640x480 N={n}: {g}", flush=True)
        lines += ["", "## Against gsplat's PyTorch implementation on the CPU (640x480, N = 50000)", ""]
        if "error" in g:
            lines.append(f"Not run: {g['error']}")
        else:
            lines += [
                "gsplat 1.5.3 ships pure-PyTorch versions of its stages (`gsplat.cuda._torch_impl`).",
                "Projection and tile intersection run on the CPU; its blending stage",
                "(`_rasterize_to_pixels`) calls the compiled CUDA op `rasterize_to_indices_in_range`,",
                f"so it does not run without a GPU ({g.get('blend_error', g.get('blend'))}).",
                "",
                "| | ms |",
                "|---|---|",
                f"| gsplat torch: projection | {g['project_ms']:.1f} |",
                f"| gsplat torch: projection + tile intersection + sort | {g['project_isect_ms']:.1f} |",
                f"| udgs_jax: whole forward (projection, binning, sort, blending) | {ours['fwd_ms']:.1f} |",
                f"| ratio (gsplat partial / udgs_jax whole forward) | {g['project_isect_ms'] / ours['fwd_ms']:.1f}x |",
            ]
    lines += kept_sections(args.out)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
