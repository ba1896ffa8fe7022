"""Run UDGS-SLAM on your own RGB video or folder of images (monocular: depth from a network).

    python -m experiments.video INPUT [--out DIR] [--calib FILE | --fov DEG]
        [--depth fastdepth|fastdepth-full|unidepth:PATH.onnx] [--timestamps FILE] [--fps F]
        [--stride S] [--max-frames N] [--resize WxH|W | --scale F] [--config FILE] [--set KEY=VALUE ...]
        [--no-filter] [--seed N] [--rerun] [--rerun-save FILE.rrd]

INPUT is a video file (anything OpenCV's FFmpeg reads) or a folder of images (natural name
order; timestamps from a TUM-style list or one-per-line file given with --timestamps, or
from the names when they are numbers, else frame / fps). Intrinsics, in this order: --calib
(OpenCV FileStorage YAML/XML/JSON, ROS camera_calibration YAML or a CameraInfo dump; a
calibration made at another resolution of the same camera is rescaled), --fov (a stated
guess: logged and written to metrics.json as one), else the depth network's own prediction
when it makes one (UniDepth exported without a camera input); nothing else is assumed.

Outputs in --out, those of experiments.tum that need no ground truth: trajectory.txt (TUM
format, every frame), keyframes.txt, map.ply, render_*.png (input | render | depth),
render_metrics.json and metrics.json (PSNR/SSIM/LPIPS, fps, counts, the intrinsics used
and where they came from, the config and the command).
"""
from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from experiments.tum import DEFAULT_CONFIG, REPO, _parse_set, evaluate, write_json, write_outputs

log = logging.getLogger("experiments.video")


def network_intrinsics(source, rgbs: list[np.ndarray]):
    """Intrinsics predicted by a depth network for images ``rgbs`` (uint8 [H, W, 3], one
    size): the median over the images of each of fx, fy, cx, cy.

    Only UniDepth exports without a camera input predict them (V2: output ``intrinsics``;
    2024: ``out_K``, at network resolution; the letterbox is undone here). A model that
    takes the camera (``rays`` / ``K``, exported ``--with-camera``) only echoes what it is
    fed, so it is refused.

    Returns:
        :class:`~udgs_jax.data.video.Intrinsics` at the images' size, no distortion.
    Raises:
        DataError: the source predicts no intrinsics, or the output is not a camera matrix.
    """
    from udgs_jax.data.tum import DataError
    from udgs_jax.data.video import Intrinsics
    from udgs_jax.depth.networks import CachedDepth, UniDepthONNX
    from udgs_jax.geometry import Camera

    src = source.source if isinstance(source, CachedDepth) else source
    if not isinstance(src, UniDepthONNX):
        raise DataError(
            f"the depth source {getattr(src, 'name', src)!r} predicts no intrinsics (UniDepth exports without a "
            "camera input do); give --calib FILE or --fov DEG (a guess)"
        )
    ins = {i.name for i in src.session.get_inputs()}
    if ins & {"rays", "K"}:
        raise DataError(
            f"{src.path}: the model takes the camera as an input ({', '.join(sorted(ins & {'rays', 'K'}))}), so it "
            "does not predict intrinsics; export it without --with-camera, or give --calib FILE or --fov DEG"
        )
    out_name = "intrinsics" if src.layout == "v2" else "out_K"
    if out_name not in {o.name for o in src.session.get_outputs()}:
        raise DataError(f"{src.path}: no '{out_name}' output, so no predicted intrinsics; give --calib or --fov")
    h, w = rgbs[0].shape[:2]
    params = []
    for rgb in rgbs:
        # The camera argument only sets the size here: the model has no camera input.
        feed, lb = src.inputs(rgb, Camera(1.0, 1.0, 0.0, 0.0, w, h))
        K = np.asarray(src.session.run([out_name], feed)[0], np.float64).reshape(-1, 3, 3)[0]
        if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
            raise DataError(f"{src.path}: output {out_name} is not a camera matrix: {K.round(3).tolist()}")
        (iw, ih), (px, py) = lb.inner, lb.pad
        # Undo the letterbox: drop the padding offset, then the resize (pixel-centre aligned).
        c = Camera(K[0, 0], K[1, 1], K[0, 2] - px, K[1, 2] - py, iw, ih).resized(w, h)
        params.append((c.fx, c.fy, c.cx, c.cy))
    p = np.median(np.asarray(params), axis=0)
    spread = np.ptp(np.asarray(params)[:, 0]) if len(params) > 1 else 0.0
    cam = Camera(p[0], p[1], p[2], p[3], w, h)
    return Intrinsics(cam, np.zeros(5), f"predicted by {src.name} (median of {len(rgbs)} frames, fx spread "
                                        f"{spread:.1f} px)")


def _reader_kwargs(args) -> dict:
    from udgs_jax.data.video import parse_resize

    kw = dict(stride=args.stride, max_frames=args.max_frames, fps=args.fps)
    if args.scale is not None:
        kw["scale"] = args.scale
    else:
        kw["resize"] = parse_resize(args.resize)
    if Path(args.input).is_dir():
        kw["timestamps"] = args.timestamps
    return kw


def open_input(args, source=None):
    """``(reader, Intrinsics)`` for the CLI arguments (see the module doc for the order)."""
    from udgs_jax.data.tum import DataError
    from udgs_jax.data.video import fov_intrinsics, native_size, open_rgb, read_calibration

    kw = _reader_kwargs(args)
    if args.calib:
        intr = read_calibration(args.calib)
    elif args.fov is not None:
        intr = fov_intrinsics(args.fov, *native_size(args.input))
        log.warning("intrinsics are a GUESS (%s): trajectory and map scale/shape will be off if it is wrong; "
                    "give --calib FILE for a calibrated camera", intr.source)
    elif source is not None:
        # Read a few frames with a provisional camera (the network ignores it), let the
        # network predict K, then reopen with it.
        probe = open_rgb(args.input, fov_intrinsics(60.0, *native_size(args.input)), **kw)
        picks = np.unique(np.linspace(0, len(probe) - 1, min(5, len(probe))).round().astype(int))
        intr = network_intrinsics(source, [probe[int(i)].rgb for i in picks])
        log.info("intrinsics %s: fx %.1f fy %.1f cx %.1f cy %.1f at %dx%d", intr.source, intr.camera.fx,
                 intr.camera.fy, intr.camera.cx, intr.camera.cy, intr.camera.width, intr.camera.height)
    else:
        raise DataError("no intrinsics: give --calib FILE (OpenCV or ROS YAML) or --fov DEG (a guess, e.g. --fov 60)")
    return open_rgb(args.input, intr, **kw), intr


def main(argv=None, *, depth_fn: Optional[Callable] = None) -> int:
    """The CLI. ``depth_fn`` (Python callers only: ``Frame -> depth float32 [H, W]``)
    replaces ``--depth``, e.g. for a test with known depth."""
    p = argparse.ArgumentParser(prog="python -m experiments.video", description=__doc__.split("\n")[0])
    p.add_argument("input", help="video file or folder of images")
    p.add_argument("--out", default=None, help="output folder (default experiments/out/video_<name>)")
    g = p.add_argument_group("intrinsics (one of; else the depth network's prediction when it makes one)")
    g.add_argument("--calib", default=None, metavar="FILE", help="calibration: OpenCV FileStorage or ROS YAML")
    g.add_argument("--fov", type=float, default=None, metavar="DEG", help="horizontal field of view: a stated guess")
    p.add_argument("--depth", default="fastdepth", help="fastdepth | fastdepth-full | unidepth:PATH.onnx")
    p.add_argument("--timestamps", default=None, metavar="FILE",
                   help="image folder: 'timestamp filename' lines (TUM rgb.txt) or one timestamp per image")
    p.add_argument("--fps", type=float, default=None, help="frame rate for timestamps (default: the video's, else 30)")
    p.add_argument("--stride", type=int, default=1, help="keep every S-th frame")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--resize", default="320", metavar="WxH|W", help="processing size (default width 320, aspect kept)")
    p.add_argument("--scale", type=float, default=None, help="processing size as a factor of the native (instead of --resize)")
    p.add_argument("--no-filter", action="store_true", help="disable the IQR depth filter")
    p.add_argument("--config", default=None, help=f"YAML config (default {DEFAULT_CONFIG.relative_to(REPO)})")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override config keys")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--compile-cache", default=None, metavar="DIR|off",
                   help="JAX's persistent compilation cache (udgs_jax.compile_cache; as experiments.tum)")
    from udgs_jax.viz import add_viewer_args, viewer_from_args

    add_viewer_args(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("jax").setLevel(logging.WARNING)
    from udgs_jax.compile_cache import enable as enable_compile_cache

    enable_compile_cache(args.compile_cache)

    from udgs_jax.data.tum import DataError
    from udgs_jax.depth import make_depth_source
    from udgs_jax.slam import SlamError, load_config, run
    from udgs_jax.slam.config import MONOCULAR

    overrides = _parse_set(args.set)
    if args.no_filter:
        overrides["depth_filter"] = False
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.no_progress:
        overrides["progress"] = False
    try:
        # a video's depth always comes from a network: the monocular overlay applies
        cfg = load_config(args.config or DEFAULT_CONFIG, overrides, monocular=True)
    except (ValueError, OSError) as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    if args.depth.split(":")[0].strip().lower() == "sensor":
        print("error: a video has no sensor depth; use a network (--depth fastdepth or unidepth:PATH.onnx)",
              file=sys.stderr)
        return 2
    try:
        source = None if depth_fn is not None else make_depth_source(args.depth)
        seq, intr = open_input(args, source)
    except (DataError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or REPO / "experiments" / "out" / f"video_{seq.name}")
    out.mkdir(parents=True, exist_ok=True)
    if depth_fn is None:
        from udgs_jax.depth.networks import CachedDepth

        cam = seq.camera
        cached = CachedDepth(source, REPO / ".cache" / "depth", f"video_{seq.name}_{cam.width}x{cam.height}")
        depth_fn = lambda fr: cached.predict_frame(fr).depth  # noqa: E731
    viewer = viewer_from_args(args, seq.name)
    t0 = time.perf_counter()
    try:
        res = run(seq, cfg, depth_fn, on_view=viewer.on_view if viewer else None)
    except (SlamError, DataError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    if viewer:
        viewer.finish(res)

    # trajectory.txt has the posed frames only (lost ones are in tracking.txt), all atomically
    n_ply = write_outputs(res, out)
    kf = res.kf_frames
    t1 = time.perf_counter()
    metrics = evaluate(res, seq, out)  # no ground truth: rendering metrics only
    metrics.update({
        "input": str(args.input), "frames": len(res.timestamps), "resolution": [res.camera.width, res.camera.height],
        "intrinsics": intr.describe(), "intrinsics_guess": intr.guess,
        "depth": "depth_fn (Python caller)" if source is None else args.depth, "filter": cfg.depth_filter,
        "fps": len(res.timestamps) / wall, "wall_s": wall, "eval_s": time.perf_counter() - t1,
        "keyframes": len(kf), "gaussians": n_ply, "diverged_frames": res.diverged,
        "frames_posed": int(res.posed.sum()), "frames_lost": int((~res.posed).sum()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "stats": res.stats, "config": cfg.to_dict(), "monocular": {"on": True, "overlay": MONOCULAR},
        "command": "python -m experiments.video " + " ".join(sys.argv[1:] if argv is None else argv),
    })
    write_json(out / "metrics.json", metrics)
    keys = ["psnr", "ssim", "lpips", "psnr_kf", "ssim_kf", "lpips_kf", "fps", "keyframes", "gaussians"]
    print(json.dumps({k: metrics.get(k) for k in keys}, default=float))
    if intr.guess:
        print(f"note: the intrinsics were a guess ({intr.source})")
    print(f"outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
