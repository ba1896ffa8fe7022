"""experiments.grid: grid expansion and hashing, a failed run as a row, and a two-run grid
of tiny SLAM runs on a local Ray instance (then not repeated)."""
from __future__ import annotations

import json
import time

import pytest

from experiments.grid import GridError, load_grid, main

TINY = ["--max-frames", "3", "--scale", "0.125", "--set", "init_iters=5", "map_iters_kf=2", "track_iters=3",
        "final_refine_iters=0", "capacity=4096"]


def _grid(tmp_path, body: str, name="g.yaml"):
    p = tmp_path / name
    p.write_text(body)
    return p


def test_expand_and_hash(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("track_iters: 5\n")
    g = _grid(tmp_path, f"""
out_root: {tmp_path / 'out'}
args: [--max-frames, 3]
grid:
  - sequences: [fr1_xyz, fr3_teddy]
    depths: [sensor, "unidepth:/m.onnx"]
    configs:
      - {{name: a, file: {cfg}}}
      - {{name: b, file: {cfg}, args: [--no-filter], set: {{align_depth: scale, iqr_k: 1.5, progress: false}},
         resources: {{cpus: 2, gpus: 1}}}}
    seeds: [0, 1]
""")
    meta, specs = load_grid(g)
    assert len(specs) == 16 and len({s.name for s in specs}) == 16
    b = next(s for s in specs if s.name == "fr3_teddy-unidepth-b-s1")
    assert b.argv == ("--seq", "fr3_teddy", "--depth", "unidepth:/m.onnx", "--config", str(cfg), "--max-frames", "3",
                      "--no-filter", "--set", "align_depth=scale", "iqr_k=1.5", "progress=false", "--seed", "1")
    assert (b.cpus, b.gpus) == (2.0, 1.0) and dict(b.env)["UDGS_NUM_THREADS"] == "2"
    assert b.out == str(tmp_path / "out" / b.name) and meta["results"].endswith("g.md")
    a = next(s for s in specs if s.name == "fr1_xyz-sensor-a-s0")
    assert (a.cpus, a.gpus) == (1.0, 0.0)
    # The hash follows the config file's contents.
    h = a.hash
    cfg.write_text("track_iters: 6\n")
    assert next(s for s in load_grid(g)[1] if s.name == a.name).hash != h
    # a sequence given as a path: the run is named (and its outputs placed) by the folder's name
    _, (p,) = load_grid(_grid(tmp_path, f"out_root: {tmp_path / 'out'}\ngrid: [{{sequences: [/data/x/rgbd_seq]}}]\n",
                              "path.yaml"))
    assert p.name == "rgbd_seq-sensor-default" and p.out == str(tmp_path / "out" / p.name)
    assert p.argv[:2] == ("--seq", "/data/x/rgbd_seq")
    with pytest.raises(GridError, match="unknown keys"):
        load_grid(_grid(tmp_path, "grid: {sequences: [x]}\nbogus: 1\n", "bad.yaml"))
    with pytest.raises(GridError, match="two runs named"):
        load_grid(_grid(tmp_path, "grid: [{sequences: [x]}, {sequences: [x]}]\n", "dup.yaml"))


def test_failed_run_is_a_row(tmp_path):
    """A run that cannot start its sequence is a row saying why; the grid goes on."""
    g = _grid(tmp_path, f"""
out_root: {tmp_path / 'out'}
env: {{UDGS_DATA: {tmp_path / 'nodata'}}}
grid: {{sequences: [fr9_nothing], depths: [sensor], configs: [{{name: x}}]}}
""")
    rc = main([str(g), "--sequential", "--results", str(tmp_path / "r.md")])
    assert rc == 1
    rows = json.loads((tmp_path / "r.json").read_text())["rows"]
    assert rows[0]["status"] == "failed"
    assert "exit 2: error: sequence 'fr9_nothing'" in rows[0]["reason"] and "not found" in rows[0]["reason"]
    assert "| fr9_nothing-sensor-x | failed: exit 2: error: sequence 'fr9_nothing'" in (tmp_path / "r.md").read_text()


def test_two_run_grid_on_ray(tmp_path, shared_dir):
    pytest.importorskip("ray", reason="ray not installed (pip install 'udgs-jax[grid]')")
    data = shared_dir / "data" / "tum"
    if not (data / "rgbd_dataset_freiburg1_xyz" / "rgb.txt").is_file():
        pytest.skip("TUM fr1_xyz not available")
    g = _grid(tmp_path, f"""
title: two tiny runs
out_root: {tmp_path / 'out'}
results: {tmp_path / 'grid.md'}
resources: {{cpus: 1}}
env: {{UDGS_CACHE: {tmp_path / 'cache'}, UDGS_LPIPS_DOWNLOAD: "0"}}
args: [--data, {data}, {", ".join(TINY)}]
grid:
  sequences: [fr1_xyz]
  depths: [sensor]
  configs: [{{name: tiny}}]
  seeds: [0, 1]
""")
    # one CPU for Ray: the two runs as tasks one after the other rather than compiling side by
    # side beside the other pytest-xdist worker (with two: 180 s under -n 2), and the second
    # can load the first's programs from the session's compilation cache (tests/conftest.py)
    rc = main([str(g), "--num-cpus", "1"])
    assert rc == 0
    res = json.loads((tmp_path / "grid.json").read_text())
    assert res["executor"] == "Ray (local)" and [r["status"] for r in res["rows"]] == ["ok", "ok"]
    for r in res["rows"]:
        m = json.loads((tmp_path / "out" / r["name"] / "metrics.json").read_text())
        assert m["grid"]["hash"] == r["hash"] and m["frames"] == 3 and m["config"]["seed"] == r["seed"]
        assert r["metrics"]["ate_se3_all_cm"] is not None
    md = (tmp_path / "grid.md").read_text()
    assert "| fr1_xyz-sensor-tiny-s0 | ok | 3 | 80x60 | sensor |" in md
    # Finished runs are not repeated (and no Ray is started for nothing).
    t0 = time.perf_counter()
    assert main([str(g)]) == 0
    assert time.perf_counter() - t0 < 10
    assert [r["status"] for r in json.loads((tmp_path / "grid.json").read_text())["rows"]] == ["cached", "cached"]
