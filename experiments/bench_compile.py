"""What compiling the SLAM's programs costs under two sets of XLA options, side by side:
``track_step``, ``map_step`` and ``render_view`` lowered once on a real run's state and
compiled alternately with XLA's defaults and with ``udgs_jax.compile_options.FAST_COMPILE``
(no persistent cache), then each executable run on the same inputs. Medians.

    python -m experiments.bench_compile [--seq fr1_xyz] [--frames 4] [--repeats 3]
        [--set key=value ...]

The state is that of the first ``--frames`` frames of the sequence at 320x240, sensor depth,
with the configuration ``experiments.tum`` would use (the default YAML, the camera's rolling
shutter, ``--set``).
Prints a markdown table: compile seconds and run milliseconds per call for each program and
option set, and the largest difference between the two executables' outputs.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_compile", description=__doc__.split("\n")[0])
    p.add_argument("--seq", default="fr1_xyz")
    p.add_argument("--data", default=None)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--runs", type=int, default=9, help="calls of each executable to time")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    a = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_compilation_cache", False)  # every compilation from scratch
    from experiments.tum import _parse_set, camera_settings, run_config
    from udgs_jax import slam
    from udgs_jax.compile_options import FAST_COMPILE
    from udgs_jax.data.dataset import open_dataset
    from udgs_jax.slam import mapping, tracking
    from udgs_jax.slam.inputs import prepare_frame

    overrides = _parse_set(a.set)
    seq = open_dataset(a.seq, a.data, max_frames=a.frames + 1, scale=0.5)
    cfg = camera_settings(run_config(None, overrides, "sensor")[0], seq, overrides).replace(progress=False)
    ss = slam.start(seq[0].camera, cfg)
    for i in range(a.frames):
        ss, _ = slam.step(ss, seq[i])
    cam, state = ss.camera, ss.state
    fd = prepare_frame(seq[a.frames], seq[a.frames].depth, cfg, allow_missing=True)

    programs = {
        "track_step": (jax.jit(tracking.track_step.__wrapped__, static_argnames=("cam", "cfg")),
                       (state, fd), dict(cam=cam, cfg=cfg)),
        "map_step": (jax.jit(mapping.map_step.__wrapped__, static_argnames=("cam", "cfg")),
                     (state, np.int32(cfg.map_iters_kf)), dict(cam=cam, cfg=cfg, closing=False)),
        "render_view": (jax.jit(tracking.render_view.__wrapped__, static_argnames=("cam",)),
                        (state.gmap, state.pose), dict(cam=cam)),
    }
    variants = {"XLA defaults": None, "FAST_COMPILE": dict(FAST_COMPILE)}
    rows = []
    for name, (fn, args, kw) in programs.items():
        dyn_kw = {k: v for k, v in kw.items() if k not in ("cam", "cfg")}
        comp = {v: [] for v in variants}
        exe = {}
        for _ in range(a.repeats):
            for v, opts in variants.items():
                jax.clear_caches()  # a lowering compiles once: lower anew, outside the timing
                lowered = fn.lower(*args, **kw)
                t0 = time.perf_counter()
                exe[v] = lowered.compile(compiler_options=opts)
                comp[v].append(time.perf_counter() - t0)
        run = {v: [] for v in variants}
        outs = {v: jax.block_until_ready(exe[v](*args, **dyn_kw)) for v in variants}
        for _ in range(a.runs):
            for v in variants:
                t0 = time.perf_counter()
                jax.block_until_ready(exe[v](*args, **dyn_kw))
                run[v].append(time.perf_counter() - t0)
        la, lb = (jax.tree.leaves(outs[v]) for v in variants)
        diff = max((float(np.nanmax(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
                    for x, y in zip(la, lb) if np.size(x) and np.issubdtype(np.asarray(x).dtype, np.floating)),
                   default=0.0)
        rows.append((name, {v: float(np.median(comp[v])) for v in variants},
                     {v: 1e3 * float(np.median(run[v])) for v in variants}, diff))
        print(f"{name}: compile s {[round(x, 2) for v in variants for x in comp[v]]}, run ms "
              f"{[round(1e3 * x, 1) for v in variants for x in run[v]]} ({', '.join(variants)})", flush=True)

    import platform

    print(f"\n{a.seq}, 320x240, {a.frames} frames' state, sensor depth; {platform.processor() or platform.machine()}, "
          f"jax {jax.__version__}; medians of {a.repeats} compilations and {a.runs} calls, alternated")
    print("\n| program | compile s, XLA defaults | compile s, FAST_COMPILE | ratio | run ms, XLA defaults | "
          "run ms, FAST_COMPILE | max abs output difference |")
    print("|---|---|---|---|---|---|---|")
    for name, c, r, diff in rows:
        d, f = (c[v] for v in variants)
        rd, rf = (r[v] for v in variants)
        print(f"| {name} | {d:.2f} | {f:.2f} | {d / f:.2f}x | {rd:.1f} | {rf:.1f} | {diff:.3g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
