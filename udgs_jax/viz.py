"""A live view of a SLAM run in Rerun (optional extra: ``pip install 'udgs-jax[viewer]'``).

:class:`RerunLogger` is a ``run(..., on_view=logger.on_view)`` callback: per frame it logs
the input image and its depth inside the camera's frustum (``Pinhole`` under a
``Transform3D``), the current map rendered at the frame's pose (colour and depth), the
estimated trajectory so far, the ground truth where the frames carry it (rigidly aligned
to the estimate at its first pose: the estimate's world is the first camera's), the
tracking loss, and every ``map_every`` frames the map's Gaussian centres in their colours.
:meth:`RerunLogger.finish` adds the final (mapping-refined) trajectory and map.

Entity layout (world = the first camera's frame, OpenCV axes: x right, y down, z forward)::

    world/camera                    Transform3D, camera to world
    world/camera/image              Pinhole (K, resolution)
    world/camera/image/rgb, /depth  the input image and the depth it was used with
    render/rgb, render/depth        the map rendered at the frame's pose
    world/trajectory/estimate       LineStrips3D (red); .../ground_truth (black); .../final
    world/map                       Points3D, Gaussian centres coloured
    metrics/track_loss, metrics/gaussians   Scalars

Timelines: ``frame`` (sequence) and ``time`` (the frame's timestamp, seconds).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Optional

import numpy as np

log = logging.getLogger(__name__)

INSTALL_HINT = "the live view needs the rerun-sdk package: pip install 'udgs-jax[viewer]' (or pip install rerun-sdk)"


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return rr


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _depth_of(render) -> np.ndarray:
    """Expected depth of a render: sum(z alpha T) / alpha where the render is opaque."""
    a = np.asarray(render.alpha)
    return np.where(a > 0.5, np.asarray(render.depth) / np.maximum(a, 1e-6), 0.0).astype(np.float32)


class RerunLogger:
    """Logs a run to a Rerun viewer and/or an ``.rrd`` file.

    Args:
        name: the recording's name (shown in the viewer), e.g. the sequence's.
        spawn: start a viewer process and stream to it.
        save: write the recording to this ``.rrd`` file (with or without ``spawn``).
        map_every: log the Gaussian centres every this many frames (and at the end).
        max_points: at most this many centres per map log (a random subset beyond).
        render_every: render the map at the frame's pose every this many frames (0: never;
            each is one extra render).
    """

    def __init__(self, name: str = "udgs_jax", *, spawn: bool = False, save: Optional[str] = None,
                 map_every: int = 10, max_points: int = 100_000, render_every: int = 1) -> None:
        if not (spawn or save):
            raise ValueError("RerunLogger needs spawn=True or save=FILE.rrd")
        rr = self.rr = _rerun()
        self.rec = rr.RecordingStream("udgs_jax")
        self.rec.send_recording_name(str(name))
        sinks = []
        if save:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(save)))
        if spawn:
            rr.spawn(connect=False, recording=self.rec)
            sinks.append(rr.GrpcSink())
        self.rec.set_sinks(*sinks)
        self.save = save
        self.map_every, self.max_points, self.render_every = int(map_every), int(max_points), int(render_every)
        self._est: list[np.ndarray] = []
        self._gt: list[np.ndarray] = []
        self._gt_to_est: Optional[np.ndarray] = None
        self._camera = None
        self._last_index = -1
        self._rng = np.random.default_rng(0)
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)

    # -- per frame ---------------------------------------------------------------------

    def _time(self, index: int, timestamp: float) -> None:
        self.rec.set_time("frame", sequence=int(index))
        self.rec.set_time("time", duration=float(timestamp))

    def on_view(self, view) -> None:
        """The ``run(on_view=...)`` callback (a :class:`udgs_jax.slam.driver.FrameView`)."""
        rr, rec = self.rr, self.rec
        fr, cam = view.frame, view.camera
        self._time(view.index, fr.timestamp)
        self._last_index = view.index
        if cam != self._camera:  # constant within a run: logged once, static
            rec.log("world/camera/image", rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height]),
                    static=True)
            self._camera = cam
        T = np.asarray(view.pose_c2w, np.float64)
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log("world/camera/image/rgb", rr.Image(fr.rgb))
        depth = np.where(np.asarray(view.data.depth_valid), np.asarray(view.data.depth), 0.0).astype(np.float32)
        rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0))
        if self.render_every and view.index % self.render_every == 0:
            o = view.render()
            rec.log("render/rgb", rr.Image((np.clip(np.asarray(o.color), 0, 1) * 255).astype(np.uint8)))
            rec.log("render/depth", rr.DepthImage(_depth_of(o), meter=1.0))
        self._est.append(T[:3, 3].copy())
        rec.log("world/trajectory/estimate", rr.LineStrips3D([np.asarray(self._est)], colors=[[230, 40, 40]]))
        if fr.pose_c2w is not None:
            G = np.asarray(fr.pose_c2w, np.float64)
            if self._gt_to_est is None:
                self._gt_to_est = T @ _inv(G)
            self._gt.append((self._gt_to_est @ G)[:3, 3])
            rec.log("world/trajectory/ground_truth", rr.LineStrips3D([np.asarray(self._gt)], colors=[[20, 20, 20]]))
        info = view.info
        if "track_loss" in info:
            rec.log("metrics/track_loss", rr.Scalars(float(info["track_loss"])))
        if self.map_every and view.index % self.map_every == 0:
            self._log_map(view.state.gmap)

    def _log_map(self, gmap) -> int:
        from udgs_jax.gaussians import activate

        active = np.asarray(gmap.active)
        means, scales, _, colors, _ = (np.asarray(a) for a in activate(gmap))
        idx = np.flatnonzero(active)
        if idx.size > self.max_points:
            idx = np.sort(self._rng.choice(idx, self.max_points, replace=False))
        pts = means[idx]
        rgb = (np.clip(colors[idx], 0, 1) * 255).astype(np.uint8)
        radii = np.clip(scales[idx].mean(axis=1), 1e-4, None).astype(np.float32)
        self.rec.log("world/map", self.rr.Points3D(pts, colors=rgb, radii=radii))
        self.rec.log("metrics/gaussians", self.rr.Scalars(float(active.sum())))
        return int(idx.size)

    # -- end of run --------------------------------------------------------------------

    def finish(self, result) -> None:
        """Log the final trajectory (keyframes at their refined poses) and the final map,
        one frame after the last, and flush the file."""
        n = len(result.timestamps)
        t_end = float(result.timestamps[-1]) if n else 0.0
        self._time(max(self._last_index, n - 1) + 1, t_end)
        posed = getattr(result, "posed", None)  # frames whose tracking was lost have no pose
        pos = np.asarray(result.poses_c2w, np.float64)[:, :3, 3]
        pos = pos[posed] if posed is not None else pos
        self.rec.log("world/trajectory/final", self.rr.LineStrips3D([pos], colors=[[40, 90, 230]]))
        self._log_map(result.gmap)
        self.close()

    def close(self) -> None:
        self.rec.flush()
        if self.save:
            self.rec.disconnect()  # closes the FileSink: the .rrd is complete on return
            log.info("Rerun recording written to %s", self.save)


# ---------------------------------------------------------------------------------------
# CLI plumbing shared by experiments.tum and experiments.video


def add_viewer_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("live view (Rerun; pip install 'udgs-jax[viewer]')")
    g.add_argument("--rerun", action="store_true", help="spawn the Rerun viewer and stream the run to it")
    g.add_argument("--rerun-save", metavar="FILE.rrd", default=None, help="write the live view to an .rrd file")
    g.add_argument("--rerun-map-every", type=int, default=10, metavar="N", help="log the Gaussian centres every N frames")


def viewer_from_args(args, name: str) -> Optional[RerunLogger]:
    """A :class:`RerunLogger` when ``--rerun`` / ``--rerun-save`` was given, else None
    (exits with the install command when rerun-sdk is missing: CLI use only)."""
    if not (getattr(args, "rerun", False) or getattr(args, "rerun_save", None)):
        return None
    try:
        _rerun()
    except ImportError as e:
        raise SystemExit(f"error: {e}") from None
    return RerunLogger(name, spawn=args.rerun, save=args.rerun_save, map_every=args.rerun_map_every)
