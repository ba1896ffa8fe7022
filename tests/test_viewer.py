"""The Rerun live view: a short experiments.tum run saved with --rerun-save, read back with
rerun's RRD reader (rerun.chunk.RrdReader), checked against the run's own outputs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="rerun-sdk not installed (pip install 'udgs-jax[viewer]')")
from rerun.chunk import RrdReader  # noqa: E402

from udgs_jax.data.trajectory import read_tum_trajectory  # noqa: E402
from udgs_jax.data.tum import DataError, open_sequence  # noqa: E402

DEFAULT = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "default.yaml"
N = 4


def _read(path):
    """entity path -> list of (frame index or None, record-batch row as a dict of columns)."""
    out: dict = {}
    for ch in RrdReader(str(path)).store().stream():
        rb = ch.to_record_batch()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names}
        for r in range(rb.num_rows):
            row = {k.split(":", 1)[-1] if ":" in k else k: v[r] for k, v in cols.items()}
            out.setdefault(ch.entity_path, []).append((row.get("frame"), row))
    return out


def test_rerun_save_round_trip(shared_dir, tmp_path, monkeypatch):
    try:
        open_sequence("fr1_xyz", shared_dir / "data" / "tum", max_frames=1)
    except DataError as e:
        pytest.skip(f"TUM data not available: {e}")
    from experiments.tum import main

    monkeypatch.setenv("UDGS_CACHE", str(tmp_path / "cache"))  # no LPIPS weights: skipped, faster
    monkeypatch.setenv("UDGS_LPIPS_DOWNLOAD", "0")
    rrd = tmp_path / "run.rrd"
    rc = main(["--seq", "fr1_xyz", "--data", str(shared_dir / "data" / "tum"), "--max-frames", str(N), "--scale", "0.25",
               "--out", str(tmp_path), "--no-progress", "--config", str(DEFAULT),
               "--set", "track_iters=10", "init_iters=10", "map_iters_kf=3", "final_refine_iters=0", "capacity=8192",
               "--rerun-save", str(rrd), "--rerun-map-every", "2"])
    assert rc == 0 and rrd.is_file()
    e = _read(rrd)
    for ent in ("/world/camera", "/world/camera/image", "/world/camera/image/rgb", "/world/camera/image/depth",
                "/render/rgb", "/render/depth", "/world/trajectory/estimate", "/world/trajectory/ground_truth",
                "/world/trajectory/final", "/world/map"):
        assert ent in e, (ent, sorted(e))
    # One camera pose, input image, depth and render per frame, on the 'frame' timeline.
    for ent in ("/world/camera", "/world/camera/image/rgb", "/world/camera/image/depth", "/render/rgb"):
        assert sorted(f for f, _ in e[ent]) == list(range(N)), ent
    pin = e["/world/camera/image"][0][1]
    assert pin["resolution"] == [[160.0, 120.0]]
    # The logged camera centres are the tracked trajectory; the final strip is trajectory.txt.
    est = read_tum_trajectory(tmp_path / "trajectory.txt")
    final = np.asarray(e["/world/trajectory/final"][-1][1]["strips"][0])
    np.testing.assert_allclose(final, est.positions, atol=1e-5)
    cams = sorted(e["/world/camera"], key=lambda x: x[0])
    t0 = np.asarray(cams[0][1]["translation"][0])
    np.testing.assert_allclose(t0, est.positions[0], atol=1e-5)
    # Ground truth is aligned to the estimate at the first frame.
    gt = np.asarray(e["/world/trajectory/ground_truth"][-1][1]["strips"][0])
    assert gt.shape == (N, 3) and np.allclose(gt[0], est.positions[0], atol=1e-5)
    # Map: frames 0 and 2 (every 2nd) and the final map; coloured centres.
    maps = e["/world/map"]
    assert sorted(f for f, _ in maps) == [0, 2, N]
    pts = np.asarray(maps[-1][1]["positions"])
    cols = maps[-1][1]["colors"]
    assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) > 100 and len(cols) == len(pts)
    assert np.isfinite(pts).all()


def test_logger_needs_a_sink():
    from udgs_jax.viz import RerunLogger

    with pytest.raises(ValueError, match="spawn=True or save="):
        RerunLogger("x")
