"""experiments.prior_study's seeds and its summary over them (no SLAM runs here)."""
import json

import pytest

from experiments import prior_study as ps


def test_level_seeds_and_depth_text():
    assert ps.level_seeds("sim:0.08", 3) == [0, 1, 2]
    assert ps.level_depth("sim:0.08", 2) == "sim:absrel=0.08,seed=2"
    assert ps.level_depth("sim:0.08") == "sim:absrel=0.08,seed=0"
    # a full sim text keeps its own seed, and other levels run once
    assert ps.level_seeds("sim:absrel=0.08,seed=5", 3) == [None]
    assert ps.level_depth("sim:absrel=0.08,seed=5", 1) == "sim:absrel=0.08,seed=5"
    assert ps.level_seeds("fastdepth", 4) == [None]
    assert ps.level_seeds("sensor", 4) == [None]
    with pytest.raises(SystemExit):
        ps.level_seeds("sim:0.08", 0)
    argv = ps.run_argv("fr1_xyz", "sim:0.3", "mono", None, 0.5, seed=1)
    assert argv[argv.index("--depth") + 1] == "sim:absrel=0.3,seed=1"
    assert argv[argv.index("--monocular") + 1] == "on"


def _row(level, feature, ate, seed=None, gaussians=1000, absrel=0.0, diverged=()):
    return {"seq": "fr3_teddy", "frames": None, "level": level, "seed": seed, "simulated": level.startswith("sim:"),
            "feature": feature, "prior": {"absrel": absrel},
            "metrics": {"ate_sim3_all_cm": ate, "ate_se3_all_cm": ate, "gaussians": gaussians, "frames": 200,
                        "diverged_frames": list(diverged), "keyframes": 20, "psnr": 25.0, "fps": 0.5},
            "monocular": None, "default": ""}


def test_summary_median_range_and_ratio_to_the_sensor_default(tmp_path):
    rows = [_row("sensor", "base", 0.5), _row("sensor", "mono", 0.8),
            _row("sim:0.08", "mono", 1.0, 0, absrel=0.08), _row("sim:0.08", "mono", 0.55, 1, absrel=0.084),
            _row("sim:0.08", "mono", 0.7, 2, absrel=0.082, diverged=(7,)),
            _row("fastdepth", "mono", 11.0, gaussians=70000, absrel=0.58),
            {**_row("sim:0.3", "mono", 0.0, 0), "metrics": {"error": "exit 1: boom"}}]
    g = {(x["level"], x["feature"]): x for x in ps.summarise(rows)}
    s = g[("sim:0.08", "mono")]
    assert s["n"] == 3 and s["ate_median"] == pytest.approx(0.7)
    assert (s["ate_min"], s["ate_max"]) == (0.55, 1.0)
    assert s["absrel"] == pytest.approx(0.082)
    assert s["diverged"] == 1
    # the reference is the sensor default (base), not the overlay on sensor depth
    assert s["ratio"] == pytest.approx(0.7 / 0.5)
    assert g[("fastdepth", "mono")]["ratio"] == pytest.approx(22.0)
    assert ("sim:0.3", "mono") not in g  # a failed run is not a sample
    # without a base run the same features' sensor run is the reference
    g2 = {(x["level"], x["feature"]): x for x in ps.summarise([r for r in rows if r["feature"] != "base"])}
    assert g2[("sim:0.08", "mono")]["ratio"] == pytest.approx(0.7 / 0.8)

    out = tmp_path / "study.md"
    ps.write_results(rows, out, "python -m experiments.prior_study --seeds 3")
    text = out.read_text()
    assert "sim:0.08 seed 2 (simulated)" in text
    assert "| fr3_teddy | sim:0.08 (simulated) | mono | 3 | 0.70 | 0.55 - 1.00 | 1.40 |" in text
    assert out.with_suffix(".png").stat().st_size > 0
    assert json.loads(out.with_suffix(".json").read_text())["command"].endswith("--seeds 3")
