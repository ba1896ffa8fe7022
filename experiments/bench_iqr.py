"""IQR filter timing: the selection-based ``iqr_filter`` against the ``nanquantile`` (sort)
reference, side by side on real TUM depth frames.

    python -m experiments.bench_iqr [--repeats 30] [--out experiments/results/bench_iqr.md]

Each configuration times both filters in this process with calls alternating between them
(so a shared machine's load hits both alike), median ms per frame after a warm-up
(compilation excluded), and checks that the masks are identical. A row more than 20 %
slower than the committed table (``git show HEAD:<out>``) is printed as a REGRESSION warning.
"""
from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import time
from pathlib import Path

import cv2
import jax
import numpy as np

from experiments.bench_render import REGRESSION, git_rev, load_note, machine
from udgs_jax.depth.iqr import iqr_filter, iqr_filter_reference

TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum" / "rgbd_dataset_freiburg3_teddy"


def frames(n: int, size: tuple[int, int]) -> list[np.ndarray]:
    files = sorted((TUM / "depth").glob("*.png"))
    if not files:
        raise SystemExit(f"no depth frames in {TUM}")
    out = []
    for f in files[:: max(1, len(files) // n)][:n]:
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000
        out.append(cv2.resize(d, size, interpolation=cv2.INTER_NEAREST) if d.shape[::-1] != size else d)
    return out


def time_pair(fns, depths, repeats: int) -> list[float]:
    for fn in fns:
        for d in depths:
            jax.block_until_ready(fn(d))
    ts = [[] for _ in fns]
    for i in range(repeats):
        d = depths[i % len(depths)]
        for fn, t in zip(fns, ts):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(d))
            t.append(time.perf_counter() - t0)
    return [1e3 * statistics.median(t) for t in ts]


def committed(path: Path) -> dict:
    try:
        text = subprocess.check_output(["git", "show", f"HEAD:{path.as_posix()}"], text=True, stderr=subprocess.DEVNULL)
    except Exception:  # noqa: BLE001
        return {}
    rows = {}
    for line in text.splitlines():
        m = re.match(r"\| (\d+x\d+) \| (\w+) \| ([0-9.]+) \|", line)
        if m:
            rows[(m.group(1), m.group(2))] = float(m.group(3))
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--out", type=Path, default=Path("experiments/results/bench_iqr.md"))
    args = p.parse_args(argv)
    old = committed(args.out)
    print(f"machine: {machine()}; {load_note()}")
    rows, warnings = [], []
    for size in ((320, 240), (640, 480)):
        depths = [jax.numpy.asarray(d) for d in frames(args.frames, size)]
        for mode in ("local", "global"):
            new = jax.jit(lambda d, mode=mode: iqr_filter(d, None, 1.5, mode=mode))
            ref = jax.jit(lambda d, mode=mode: iqr_filter_reference(d, None, 1.5, mode=mode))
            same = all(np.array_equal(np.asarray(new(d)), np.asarray(ref(d))) for d in depths)
            t_new, t_ref = time_pair([new, ref], depths, args.repeats)
            res = f"{size[0]}x{size[1]}"
            rows.append((res, mode, t_new, t_ref, same))
            print(f"{res} {mode:6s}: selection {t_new:6.2f} ms  nanquantile {t_ref:6.2f} ms  "
                  f"({t_ref / t_new:.1f}x)  masks identical: {same}", flush=True)
            if (res, mode) in old and t_new > REGRESSION * old[(res, mode)]:
                warnings.append(f"REGRESSION: {res} {mode} {t_new:.2f} ms vs {old[(res, mode)]:.2f} ms committed")
    for w in warnings:
        print("WARNING " + w)
    lines = [
        "# IQR filter timing",
        "",
        f"Command: `python -m experiments.bench_iqr` (commit {git_rev()})",
        "",
        f"Machine: {machine()}",
        "",
        f"Load when run: {load_note()}.",
        "",
        f"`iqr_filter(depth, None, 1.5, mode=...)` (patch 32) on {args.frames} fr3_teddy sensor depth frames",
        "(nearest-resized to the resolution), jitted, median ms per frame over "
        f"{args.repeats} calls after warm-up; the",
        "selection version (order statistics by `std::nth_element` in `ffi/iqr_cpu.cc`) and the",
        "`jnp.nanquantile` reference (`iqr_filter_reference`) timed alternately in one process.",
        "",
        "| resolution | mode | selection ms | nanquantile ms | speed-up | masks identical |",
        "|---|---|---|---|---|---|",
    ]
    for res, mode, t_new, t_ref, same in rows:
        lines.append(f"| {res} | {mode} | {t_new:.2f} | {t_ref:.2f} | {t_ref / t_new:.1f}x | {same} |")
    lines += ["", "Against the table committed before this run: " + (
        "; ".join(warnings) if warnings else ("no row more than 20 % slower." if old else "none committed."))]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
