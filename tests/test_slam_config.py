"""Config: every key documented, YAML loading, unknown keys rejected."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from udgs_jax.slam.config import DOCS, SlamConfig, config_from_dict, describe, load_config

REPO = Path(__file__).resolve().parents[1]


def test_every_key_documented():
    names = {f.name for f in dataclasses.fields(SlamConfig)}
    assert names == set(DOCS)
    assert all(len(DOCS[n]) > 10 for n in names)
    assert all(n in describe() for n in names)


def test_default_yaml_matches_defaults():
    for p in (REPO / "experiments" / "configs").glob("*.yaml"):
        cfg = load_config(p)
        assert isinstance(cfg, SlamConfig)
    d = yaml.safe_load((REPO / "experiments" / "configs" / "default.yaml").read_text())
    assert load_config(REPO / "experiments" / "configs" / "default.yaml") == SlamConfig()
    assert set(d) == set(DOCS)


def test_unknown_key_and_types(tmp_path):
    with pytest.raises(ValueError, match="unknown config key 'track_iter'.*track_iters"):
        config_from_dict({"track_iter": 3})
    with pytest.raises(ValueError, match="integer"):
        config_from_dict({"track_iters": 2.5})
    with pytest.raises(ValueError, match="align_depth"):
        config_from_dict({"align_depth": "median"})
    with pytest.raises(ValueError, match="track_geo_form must be mapping or expected"):
        config_from_dict({"track_geo_form": "raw"})
    p = tmp_path / "c.yaml"
    p.write_text("track_iters: 7\nbogus: 1\n")
    with pytest.raises(ValueError, match=str(p)):
        load_config(p)
    p.write_text("track_iters: 7\ndepth_filter: false\n")
    cfg = load_config(p, {"seed": 3})
    assert cfg.track_iters == 7 and cfg.depth_filter is False and cfg.seed == 3
    hash(cfg)  # static under jit


def test_resolution_settings_scale_the_pixel_sizes():
    from experiments.tum import resolution_settings
    from udgs_jax.geometry import Camera
    from udgs_jax.slam import SlamConfig

    cfg = SlamConfig()
    at = lambda w, h: Camera(fx=500.0, fy=500.0, cx=w / 2, cy=h / 2, width=w, height=h)  # noqa: E731
    assert resolution_settings(cfg, at(320, 240), {}) == cfg
    assert resolution_settings(cfg, at(160, 120), {}) == cfg  # smaller: left as measured
    c = resolution_settings(cfg, at(640, 480), {})
    assert (c.track_scale, c.insert_cell_max, c.insert_cell_min) == (
        cfg.track_scale / 2, 2 * cfg.insert_cell_max, 2 * cfg.insert_cell_min)
    c = resolution_settings(cfg, at(640, 480), {"track_scale": 0.5})
    assert c.track_scale == 0.5 and c.insert_cell_max == 2 * cfg.insert_cell_max
    c = resolution_settings(cfg.replace(insert_cell_min=1), at(640, 480), {})  # a config's own choice
    assert c.insert_cell_min == 1 and c.track_scale == cfg.track_scale / 2
    assert resolution_settings(cfg, at(480, 360), {}) == cfg  # not a power-of-two multiple
