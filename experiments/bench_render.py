"""Render benchmark: forward, forward+backward and pose-jacfwd milliseconds of ``udgs_jax.render``.

    python -m experiments.bench_render [--quick] [--out experiments/results/bench_render.md]

Scenes are N Gaussians in view, a few pixels in radius (sigma 1-2.5 px, opacity 0.3-0.9),
spread uniformly over the frustum between 1.5 and 4 m. Forward+backward is
``grad`` of an L1-style loss w.r.t. means, scales, quats, colours, opacities and the pose
tangent, i.e. what a tracking + mapping iteration costs. Timings are the median of
``--repeats`` calls after a warm-up (compilation excluded).

The same run times the dense pure-JAX reference (every pixel against every Gaussian) on
a scene small enough for it to finish, and gsplat's CPU-capable PyTorch stages where gsplat
and torch are installed, and reports the ratios.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from udgs_jax import Camera, render
from udgs_jax.geometry import retract
from udgs_jax.splatting import render_reference

TUM_FR3 = Camera(535.4, 539.2, 320.1, 247.6, 640, 480)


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


def bench_ours(cam: Camera, n: int, repeats: int) -> dict:
    scene = make_scene(n, cam)
    tau = jnp.zeros(6, jnp.float32)
    target = jnp.full((cam.height, cam.width, 3), 0.5, jnp.float32)
    fwd, grad = make_fns(cam)
    out = fwd(*scene, tau)
    info = render(*scene, cam, jnp.eye(4))
    return {
        "fwd_ms": _time(fwd, (*scene, tau), repeats),
        "fwdbwd_ms": _time(grad, (*scene, tau, target), repeats),
        "jvp6_ms": _time(make_jvp_fn(cam), (*scene, tau), repeats),
        "coverage": float(jnp.mean(out[2])),
        "visible": int(jnp.sum(info.visible)),
        "mean_radius": float(jnp.mean(info.radii[info.radii > 0])),
    }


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


def git_rev() -> str:
    try:
        return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], text=True).strip()
    except Exception:  # noqa: BLE001
        return "unknown"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer sizes and repeats (smoke run)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("experiments/results/bench_render.md"))
    p.add_argument("--no-compare", action="store_true", help="skip the reference and gsplat comparisons")
    args = p.parse_args(argv)

    sizes = [(640, 480), (320, 240)]
    counts = [10_000, 50_000] if args.quick else [10_000, 50_000, 200_000]
    repeats = 3 if args.quick else args.repeats
    rows = []
    print(f"machine: {machine()}")
    for w, h in sizes:
        cam = TUM_FR3.scaled(w / 640)
        for n in counts:
            r = bench_ours(cam, n, repeats)
            rows.append((w, h, n, r))
            print(f"{w}x{h} N={n:>7}: forward {r['fwd_ms']:7.1f} ms  forward+backward {r['fwdbwd_ms']:7.1f} ms  "
                  f"pose jacfwd {r['jvp6_ms']:7.1f} ms "
                  f"(coverage {r['coverage']:.2f}, mean radius {r['mean_radius']:.1f} px)", flush=True)

    lines = [
        "# Render benchmark",
        "",
        f"Command: `python -m experiments.bench_render{' --quick' if args.quick else ''}` (commit {git_rev()})",
        "",
        f"Machine: {machine()}",
        "",
        "Scene: N Gaussians spread over the view at 1.5-4 m, sigma 1-2.5 px, opacity 0.3-0.9, float32.",
        "Forward+backward = `grad` of an L1 colour + depth loss w.r.t. means, scales, quats, colours,",
        "opacities and the pose tangent. Pose jacfwd = `jacfwd` of colour, depth and alpha w.r.t. the",
        "6-vector pose tangent (forward kernel + one 6-tangent JVP kernel call).",
        "Median of repeated calls after warm-up (compile excluded).",
        "",
        "| resolution | N | forward ms | forward+backward ms | pose jacfwd (6 tangents) ms | coverage | visible "
        "| mean radius px |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for w, h, n, r in rows:
        lines.append(f"| {w}x{h} | {n} | {r['fwd_ms']:.1f} | {r['fwdbwd_ms']:.1f} | {r['jvp6_ms']:.1f} | "
                     f"{r['coverage']:.2f} | {r['visible']} | {r['mean_radius']:.1f} |")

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
        ours = next(r for (w, h, nn, r) in rows if (w, nn) == (640, n))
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
