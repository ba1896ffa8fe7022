"""A short real-data run: a few frames of TUM fr1_xyz, low resolution, sensor depth."""
from __future__ import annotations

import json

import numpy as np
import pytest

from udgs_jax.data.tum import DataError, open_sequence
from udgs_jax.slam import SlamConfig, run


def _seq(shared_dir, **kw):
    try:
        return open_sequence("fr1_xyz", shared_dir / "data" / "tum", **kw)
    except DataError as e:
        pytest.skip(f"TUM data not available: {e}")


def test_fr1_xyz_short(shared_dir):
    seq = _seq(shared_dir, scale=0.25, max_frames=6)
    cfg = SlamConfig(progress=False, init_pose="gt", track_iters=30, init_iters=40, map_iters_kf=10, map_iters_frame=1,
                     insert_cell_max=2, insert_cell_min=1, capacity=8192)
    res = run(seq, cfg)
    gt = np.stack([seq.gt_pose(i) for i in range(len(seq))])
    err = np.linalg.norm(res.poses_c2w[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert np.sqrt((err ** 2).mean()) < 0.02, err
    assert not res.diverged and res.stats["gaussians"] > 500


@pytest.mark.slow
def test_cli_fr1_xyz(shared_dir, tmp_path):
    """The command end to end on fr1_xyz (slow: a benchmark-sized run)."""
    _seq(shared_dir)
    from experiments.tum import main

    rc = main(["--seq", "fr1_xyz", "--data", str(shared_dir / "data" / "tum"), "--max-frames", "10", "--scale", "0.25",
               "--out", str(tmp_path), "--no-progress", "--set", "init_iters=30", "map_iters_kf=5"])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["ate_se3_all_cm"] < 3.0
    for f in ("trajectory.txt", "keyframes.txt", "map.ply", "trajectory.png"):
        assert (tmp_path / f).is_file()
