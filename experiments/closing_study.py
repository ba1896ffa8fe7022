"""The closing of a run, varied from one checkpoint: which steps, in which order.

    python -m experiments.closing_study CKDIR OUT PLAN [--set KEY=VALUE ...]

``CKDIR`` holds the ``checkpoint.npz`` and ``metrics.json`` of a run saved after its last frame
(``python -m experiments.tum --seq SEQ --out CKDIR --checkpoint-every 100000``: the checkpoint
is written after the last frame only, before the closing). ``PLAN`` is a comma-separated list
of closing steps, run in order on the saved state:

- ``ba:N``: the closing refinement (``refine_step``) for ``N`` iterations, its pose rates falling
  to zero over ``N`` as in a run with ``final_refine_iters=N``;
- ``rt``: every keyframe but the first re-tracked against the map at full resolution
  (``retrack_keyframes``, what ``final_retrack`` does); ``rt:S``: at ``track_scale`` ``S``.

The default closing is ``rt,ba:200,rt``; ``ba:200`` is the closing with ``final_retrack`` off.
Then, as ``finish`` does, every other frame carries the keyframes' corrections, and the
trajectory and rendering metrics of ``experiments.tum`` are written to ``OUT/metrics.json``
(with each step's time) beside the renders. ``--set`` changes the config for the closing only
(e.g. ``lr_kf_pose_mult``); keys that shape the run before the closing are meaningless here.
One checkpoint serves many plans: a closing costs a minute where the fr3_teddy run costs three.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from experiments.tum import _parse_set, evaluate, write_json


def parse_plan(text: str) -> list[tuple[str, float]]:
    """``"rt,ba:200,rt:0.5"`` -> ``[("rt", 1.0), ("ba", 200), ("rt", 0.5)]``."""
    steps = []
    for tok in filter(None, (t.strip() for t in text.split(","))):
        name, _, arg = tok.partition(":")
        if name == "ba" and arg.isdigit() and int(arg) > 0:
            steps.append(("ba", int(arg)))
        elif name == "rt":
            try:
                s = float(arg) if arg else 1.0
            except ValueError:
                s = 0.0
            if not 0 < s <= 1:
                raise ValueError(f"plan step {tok!r}: rt:S needs 0 < S <= 1")
            steps.append(("rt", s))
        else:
            raise ValueError(f"plan step {tok!r}: expected ba:N (N > 0), rt or rt:S")
    if not steps:
        raise ValueError("empty plan")
    return steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.closing_study", description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", help="folder with checkpoint.npz and metrics.json of a finished run")
    p.add_argument("out", help="output folder")
    p.add_argument("plan", help="e.g. rt,ba:200,rt (see the module docstring)")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="config overrides for the closing")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from udgs_jax.compile_cache import enable

    enable(None)
    import jax

    from udgs_jax.data.dataset import open_dataset
    from udgs_jax.slam.checkpoint import load_checkpoint
    from udgs_jax.slam.mapping import refine_step
    from udgs_jax.slam.session import closed_result
    from udgs_jax.slam.tracking import retrack_keyframes

    try:
        plan = parse_plan(args.plan)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    ck, out = Path(args.checkpoint), Path(args.out)
    meta_path = ck / "metrics.json"
    if not meta_path.is_file():
        print(f"error: {meta_path} not found (the run's metrics name its sequence)", file=sys.stderr)
        return 2
    meta = json.loads(meta_path.read_text())
    cmd = meta.get("command", "").split()
    seq_name = cmd[cmd.index("--seq") + 1] if "--seq" in cmd else meta["sequence"]
    ss = load_checkpoint(ck)
    cfg = ss.config.replace(**_parse_set(args.set)) if args.set else ss.config
    seq = open_dataset(seq_name, None, scale=float(cmd[cmd.index("--scale") + 1]) if "--scale" in cmd else 0.5,
                       max_frames=ss.n_frames)
    cam, state = ss.camera, ss.state
    kf_before = np.asarray(state.kfs.poses, np.float64)
    times = []
    for name, arg in plan:
        t0 = time.perf_counter()
        if name == "ba":
            state, _ = refine_step(state, arg, cam, cfg.replace(final_refine_iters=arg))
        else:
            state, _ = retrack_keyframes(state, cam, cfg, track_scale=arg)
        jax.block_until_ready(state)
        times.append({"step": f"{name}:{arg:g}", "s": time.perf_counter() - t0})
        print(f"{name}:{arg:g} {times[-1]['s']:.1f} s", flush=True)
    # the result as finish builds it: the keyframes at their new poses, every other frame
    # with the corrections of the keyframes around it
    t_of = lambda kind: sum(t["s"] for t in times if t["step"].startswith(kind))  # noqa: E731
    res = closed_result(ss.replace(config=cfg), state, kf_before, True, t_of("ba"), t_of("rt"))
    out.mkdir(parents=True, exist_ok=True)
    m = evaluate(res, seq, out)
    m.update(plan=args.plan, steps=times, closing_s=sum(t["s"] for t in times), checkpoint=str(ck),
             overrides=_parse_set(args.set) if args.set else {},
             command="python -m experiments.closing_study " + " ".join(sys.argv[1:] if argv is None else argv))
    write_json(out / "metrics.json", m)
    keys = ["ate_sim3_all_cm", "ate_se3_all_cm", "sim3_scale_all", "rpe_ratio_1frame", "psnr", "psnr_kf", "ssim",
            "lpips", "closing_s"]
    print(json.dumps({k: m.get(k) for k in keys}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
