"""experiments.bench_slam's table: rows round-trip, other rows are kept, regressions are seen."""
from experiments import bench_slam as B


def _row(**kw):
    r = {"sequence": "freiburg3_teddy", "resolution": "320x240", "frames": 200, "depth": "sensor",
         "config": "default", "fps": 1.0, "fps_steady": 1.5, "compile_s": 20.0, "compiles": 80, "track_ms": 400.0,
         "map_ms": 300.0, "host_ms": 50.0, "depth_ms": 0.0, "keyframes": 22, "gaussians": 50000,
         "peak_rss_mb": 1800.0, "rss_quarters_mb": [1000.0, 1200.0, 1500.0, 1800.0], "ate_sim3_cm": 1.2,
         "sim3_scale": 1.03, "load": 0.2}
    r.update(kw)
    return r


def test_table_round_trip_keeps_other_rows(tmp_path):
    path = tmp_path / "bench_slam.md"
    B.write_table(path, _row(), "cmd a", "machine", "abc123")
    B.write_table(path, _row(sequence="freiburg1_xyz", frames=37, fps=2.0), "cmd b", "machine", "abc123")
    B.write_table(path, _row(fps=0.9), "cmd c", "machine", "def456")  # replaces the first row
    rows = B.parse_table(path.read_text())
    assert len(rows) == 2
    teddy = [r for r in rows if r["sequence"] == "freiburg3_teddy"]
    assert len(teddy) == 1 and teddy[0]["fps"] == "0.90"
    assert rows[0]["rss_quarters_mb"] == "1000, 1200, 1500, 1800"
    # each row keeps its own command and commit
    assert rows[0]["note"].startswith("`cmd b` at abc123") and teddy[0]["note"].startswith("`cmd c` at def456")


def test_regression_warning_over_20_percent(tmp_path):
    path = tmp_path / "bench_slam.md"
    B.write_table(path, _row(fps=1.0, fps_steady=1.5), "cmd", "machine", "abc123")
    committed = B.parse_table(path.read_text())
    assert B.regressions(_row(fps=0.9, fps_steady=1.4), committed) == []
    warn = B.regressions(_row(fps=0.7, fps_steady=1.5), committed)
    assert len(warn) == 1 and "end-to-end" in warn[0] and "+43 %" in warn[0]
    # another sequence's row is not compared
    assert B.regressions(_row(sequence="freiburg1_xyz", fps=0.1), committed) == []


def test_median_row():
    rows = [_row(fps=1.0, rss_quarters_mb=[1, 2, 3, 4]), _row(fps=3.0, rss_quarters_mb=[3, 4, 5, 6]),
            _row(fps=2.0, rss_quarters_mb=[2, 3, 4, 5])]
    m = B.median_row(rows)
    assert m["fps"] == 2.0 and m["rss_quarters_mb"] == [2, 3, 4, 5] and m["repeats"] == 3


def test_bench_loads_the_config_as_experiments_tum_does():
    """A network's depth gets the monocular overlay in both (bench_slam once ran without it)."""
    from experiments.tum import run_config
    from udgs_jax.slam.config import MONOCULAR, SlamConfig

    sensor, mono = run_config(None, {}, "sensor")
    assert not mono and sensor == SlamConfig()
    net, mono = run_config(None, {"seed": 3}, "fastdepth")
    assert mono and net.seed == 3
    assert all(getattr(net, k) == v for k, v in MONOCULAR.items())
    off, mono = run_config(None, {}, "fastdepth", "off")
    assert not mono and off == SlamConfig()
    import inspect

    from experiments import bench_slam

    assert "run_config(" in inspect.getsource(bench_slam.bench_once)
