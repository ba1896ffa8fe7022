"""What a keyframe's depth sweep costs: ``sweep_depth`` and ``corrected_prior`` at the size
and settings the monocular overlay runs them (320x240, 48 hypotheses, 3 source slots of
which 2 take part, as at the first keyframes), this revision's
``udgs_jax/depth/multiview.py`` beside another revision's, their calls alternated in one
process (so both see the same machine load), medians.

    python -m experiments.bench_sweep [--baseline REV] [--seq fr3_teddy] [--data DIR] [--repeats 7]

The scene: frames 10, 20 and 30 of the sequence (the reference and its two sources) at their
ground-truth poses, the reference's sensor depth with a shape error (x1.25 nearer than 1.8 m,
x0.6 beyond) as the prior. Prints a markdown table (ms) and whether the two revisions' outputs
agree.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from experiments.baseline import module_at

def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench_sweep", description=__doc__.split("\n")[0])
    p.add_argument("--baseline", default="HEAD~1", metavar="REV", help="the revision whose multiview.py to compare")
    p.add_argument("--seq", default="fr3_teddy")
    p.add_argument("--data", default=None)
    p.add_argument("--repeats", type=int, default=7)
    a = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from udgs_jax.data.dataset import open_dataset
    from udgs_jax.depth import multiview as new

    old = module_at(a.baseline, "udgs_jax/depth/multiview.py", "multiview_baseline")

    seq = open_dataset(a.seq, a.data, max_frames=31, scale=0.5)
    fr = [seq[i] for i in (10, 20, 30)]  # fr3_teddy's ground truth starts at frame 4
    cam = fr[0].camera
    T_cw = [np.linalg.inv(f.pose_c2w) for f in fr]
    ref = jnp.asarray(fr[0].rgb, jnp.float32) / 255.0
    srcs = jnp.asarray(np.stack([fr[1].rgb, fr[2].rgb, fr[1].rgb]), jnp.float32) / 255.0
    T_sr = jnp.asarray(np.stack([T_cw[1], T_cw[2], T_cw[1]]) @ np.linalg.inv(T_cw[0]), jnp.float32)
    ok = jnp.asarray([True, True, False])
    d = fr[0].depth
    valid = jnp.asarray(d > 0)
    prior = jnp.asarray(np.where(d < 1.8, d * 1.25, d * 0.6), jnp.float32)

    def make(m):
        def f():
            sw = m.sweep_depth(ref, srcs, T_sr, prior, valid, cam, n_hyp=48, s_max=3.0, src_ok=ok)
            return sw, m.corrected_prior(prior, valid, sw, sigma=0.06 * cam.width)
        return f

    fns = {a.baseline: make(old), "this revision": make(new)}
    outs = {k: jax.block_until_ready(f()) for k, f in fns.items()}
    times = {k: [] for k in fns}
    for _ in range(a.repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            times[k].append(time.perf_counter() - t0)
    med = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    (s0, c0), (s1, c1) = outs[a.baseline], outs["this revision"]
    same = all(np.array_equal(np.asarray(getattr(s0, n)), np.asarray(getattr(s1, n))) for n in s0._fields)
    v = np.asarray(valid)
    rel = float(np.max(np.abs(np.asarray(c0[0]) - np.asarray(c1[0]))[v] / np.asarray(c0[0])[v]))
    print(f"{a.seq} frames 10 / 20 / 30, {cam.width}x{cam.height}, 48 hypotheses, 2 of 3 sources; "
          f"confident {float(np.asarray(s1.confident)[v].mean()):.3f} of the valid pixels")
    print(f"| sweep + corrected prior | {a.baseline} ms | this revision ms | speed-up |")
    print("|---|---|---|---|")
    print(f"| median of {a.repeats} | {med[a.baseline]:.1f} | {med['this revision']:.1f} | "
          f"{med[a.baseline] / med['this revision']:.2f}x |")
    print(f"sweep outputs {'bit for bit the same' if same else 'DIFFER'}; corrected prior within {rel:.1e} (relative)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
