"""The simulated depth prior (udgs_jax/depth/simulate.py): determinism, each error kind on
synthetic depth, the absrel calibration on real TUM frames, spec parsing, the depth source."""
import dataclasses

import numpy as np
import pytest

from experiments.depth_eval import evaluate
from udgs_jax.data.tum import Frame, TumSequence
from udgs_jax.depth import SimParams, SimulatedDepth, make_depth_source, parse_sim_spec, simulate_depth
from udgs_jax.depth.simulate import (
    KNOWN_KEYS,
    SIM_DESCRIPTION,
    fill_holes,
    presets,
    resolve,
    scale_sign,
    warp_field,
)
from udgs_jax.geometry import Camera

H, W = 120, 160
T0 = 1305031102.175304  # a TUM-like absolute timestamp


def scene(h=H, w=W) -> np.ndarray:
    """float32 [h, w]: a tilted floor (1-4 m) with a box at 1 m in front of it."""
    v = (np.arange(h)[:, None] + 0.5) / h
    d = np.broadcast_to(4.0 - 3.0 * v, (h, w)).astype(np.float32).copy()
    d[h // 4 : h // 2, w // 4 : w // 2] = 1.0
    return d


def frame(depth, t=T0, index=0) -> Frame:
    h, w = (depth.shape if depth is not None else (H, W))
    return Frame(
        index=index, timestamp=t, rgb=np.zeros((h, w, 3), np.uint8), depth=depth, pose_c2w=None,
        valid_mask=np.ones((h, w), bool), camera=Camera(0.8 * w, 0.8 * w, w / 2, h / 2, w, h),
    )


MIX = "absrel=0.15"


def test_deterministic_per_seed_and_frame():
    d = scene()
    a = SimulatedDepth(f"{MIX},seed=3").predict_frame(frame(d)).depth
    b = SimulatedDepth(f"{MIX},seed=3").predict_frame(frame(d)).depth  # a new source: same
    assert np.array_equal(a, b)
    src = SimulatedDepth(f"{MIX},seed=3")
    src.predict_frame(frame(d, T0 + 0.5))  # asking for another frame first changes nothing
    assert np.array_equal(src.predict_frame(frame(d)).depth, a)
    assert not np.array_equal(SimulatedDepth(f"{MIX},seed=4").predict_frame(frame(d)).depth, a)
    # Per-frame parts: another timestamp, another draw (same index: the timestamp keys it).
    assert not np.array_equal(src.predict_frame(frame(d, T0 + 1 / 30)).depth, a)
    assert a.dtype == np.float32 and a.shape == (H, W) and np.all(np.isfinite(a)) and np.all(a > 0)


def test_global_scale_factor():
    d = scene()
    p = simulate_depth(d, T0, SimParams(bias=1.25))
    np.testing.assert_allclose(np.median(p / d), 1.25, rtol=1e-5)
    for seed in (0, 1):
        p = simulate_depth(d, T0, SimParams(seed=seed, scale=0.2))
        np.testing.assert_allclose(np.median(p / d), 1 + 0.2 * scale_sign(seed), rtol=1e-5)
    assert {scale_sign(s) for s in range(6)} == {1.0, -1.0}
    # Per-frame jitter: log-normal with the asked sigma over many frames (tiny images).
    small = scene(6, 8)
    logs = [np.log(np.median(simulate_depth(small, T0 + i / 30, SimParams(scale_jitter=0.1)) / small)) for i in range(400)]
    assert abs(np.mean(logs)) < 0.02 and 0.085 < np.std(logs) < 0.115
    # The drift is slow: neighbouring frames nearly agree, frames far apart do not.
    dr = SimParams(scale_drift=0.2, drift_period=2.0)
    s = [np.log(np.median(simulate_depth(small, T0 + t, dr) / small)) for t in (0, 1 / 30, 5)]
    assert abs(s[1] - s[0]) < 0.02 and abs(s[2] - s[0]) > 0.02


def test_warp_smooth_and_zero_mean_in_log():
    p = SimParams(seed=2, warp=0.1, warp_order=3)
    w = warp_field(p, T0, H, W)
    assert abs(w.mean()) < 1e-6
    np.testing.assert_allclose(np.sqrt(np.mean(w.astype(np.float64) ** 2)), 0.1, rtol=1e-4)
    # Smooth: pixel-to-pixel change far below the field's size (white noise: ~1.4x it).
    gx, gy = np.diff(w, axis=1), np.diff(w, axis=0)
    assert np.sqrt(np.mean(gx**2)) < 0.05 * 0.1 and np.sqrt(np.mean(gy**2)) < 0.05 * 0.1
    d = scene()
    r = np.log(simulate_depth(d, T0, p) / d)
    np.testing.assert_allclose(r, w, atol=1e-5)  # the warp alone is exactly the field
    # Slowly varying, with a per-frame part of warp_jitter's size.
    w2 = warp_field(p, T0 + 1 / 30, H, W)
    assert 0 < np.sqrt(np.mean((w2 - w) ** 2)) < 0.1
    assert np.array_equal(warp_field(dataclasses.replace(p, warp=0.0), T0, H, W), np.zeros((H, W)))


def test_blur_bleeds_across_a_step_edge():
    d = np.ones((H, W), np.float32)
    d[:, W // 2 :] = 3.0
    p = simulate_depth(d, T0, SimParams(blur=8.0))  # 8 px at 640 wide = 2 px here
    assert p[0, W // 2 - 1] > 1.3 and p[0, W // 2] < 2.3  # silhouette bleeds both ways
    np.testing.assert_allclose(p[:, : W // 2 - 10], 1.0, rtol=1e-5)  # flat far from it
    np.testing.assert_allclose(p[:, W // 2 + 10 :], 3.0, rtol=1e-5)
    assert np.all(np.diff(p[0]) >= -1e-6)  # a ramp, no ringing
    np.testing.assert_allclose(simulate_depth(d, T0, SimParams()), d, rtol=1e-6)  # no blur: the step stays


def test_holes_filled_or_left():
    d = scene()
    holes = np.zeros((H, W), bool)
    holes[60:90, 100:140] = True
    holes[np.random.default_rng(0).random((H, W)) < 0.1] = True
    dh = np.where(holes, 0.0, d).astype(np.float32)
    p = simulate_depth(dh, T0, SimParams())
    assert np.all(p > 0)
    np.testing.assert_allclose(p[~holes], d[~holes], rtol=1e-6)  # known pixels untouched
    # Interpolated from the surroundings: inside the big hole within its border's range.
    ring = dh[58:92, 98:142]
    lo, hi = ring[ring > 0].min(), ring[ring > 0].max()
    assert np.all((p[60:90, 100:140] >= lo - 1e-5) & (p[60:90, 100:140] <= hi + 1e-5))
    assert np.abs(p[holes] - d[holes]).mean() < 0.2  # a smooth floor: close to the truth
    q = simulate_depth(dh, T0, SimParams(fill=False, blur=8.0))
    assert np.all(q[holes] == 0) and np.all(q[~holes] > 0)
    assert np.all(simulate_depth(np.zeros((H, W), np.float32), T0, SimParams()) == 0)
    assert fill_holes(np.zeros((4, 4), np.float32), np.zeros((4, 4), bool)) is None


@pytest.mark.parametrize("fraction", [0.01, 0.05, 0.2])
def test_outlier_fraction(fraction):
    d = scene()
    p = simulate_depth(d, T0, SimParams(outliers=fraction, outlier_error=0.5))
    r = np.abs(np.log(p / d))
    gross = r > 0.2  # outlier factors have |log| in [0.25, 0.75]
    assert abs(gross.mean() - fraction) < 0.03 * fraction + 1e-3
    assert np.all((r < 1e-5) | ((r > 0.249) & (r < 0.751)))  # clean elsewhere



@pytest.fixture(scope="module")
def xyz_frames(shared_dir):
    path = shared_dir / "data" / "tum" / "rgbd_dataset_freiburg1_xyz"
    if not path.is_dir():
        pytest.skip(f"TUM fr1_xyz not at {path}")
    seq = TumSequence(path, stride=6, scale=0.25)  # 160x120, 7 frames

    class Frames:  # what depth_eval.evaluate reads, loaded once
        name = seq.name
        frames = [seq[i] for i in range(len(seq)) if seq.has_depth(i)]

        def __len__(self):
            return len(self.frames)

        def has_depth(self, i):
            return True

        def __getitem__(self, i):
            return self.frames[i]

    return Frames()


@pytest.mark.parametrize("absrel", [0.05, 0.08, 0.15, 0.25])
@pytest.mark.parametrize("seed", [0, 1])  # one of each scale sign
def test_absrel_calibration_on_tum(xyz_frames, absrel, seed):
    assert scale_sign(0) != scale_sign(1)
    res = evaluate(xyz_frames, make_depth_source(f"sim:absrel={absrel},seed={seed}"), {})
    assert abs(res["absrel"] / absrel - 1) < 0.2, res


def test_per_frame_metrics(xyz_frames):
    """depth_eval's per-frame rows are the frames the means are taken over."""
    res = evaluate(xyz_frames, make_depth_source("sim:absrel=0.15,seed=1"), {}, per_frame=True)
    rows = res["per_frame"]
    assert [r["index"] for r in rows] == [f.index for f in xyz_frames.frames]
    assert [r["timestamp"] for r in rows] == [f.timestamp for f in xyz_frames.frames]
    assert np.isclose(np.mean([r["absrel"] for r in rows]), res["absrel"])
    assert np.isclose(np.std(np.log([r["scale"] for r in rows])), res["scale_spread"])
    assert "per_frame" not in evaluate(xyz_frames, make_depth_source("sim:absrel=0.15,seed=1"), {})


def test_spec_parsing_errors():
    with pytest.raises(ValueError, match=r"unknown key 'sclae'.*known keys: absrel, preset, seed"):
        parse_sim_spec("sclae=0.1")
    with pytest.raises(ValueError, match=r"warp='lots' is not a number"):
        parse_sim_spec("warp=lots")
    with pytest.raises(ValueError, match=r"seed='1.5' is not an integer"):
        parse_sim_spec("seed=1.5")
    with pytest.raises(ValueError, match=r"scale=1.5 out of range"):
        parse_sim_spec("scale=1.5")
    with pytest.raises(ValueError, match=r"outliers=-0.1 out of range"):
        parse_sim_spec("absrel=0.1,outliers=-0.1")
    with pytest.raises(ValueError, match=r"seed=-1 must be an integer >= 0"):
        parse_sim_spec("absrel=0.1,seed=-1")
    with pytest.raises(ValueError, match=r"absrel=7.0 out of the calibrated range"):
        parse_sim_spec("absrel=7")
    with pytest.raises(ValueError, match=r"'seed' given twice"):
        parse_sim_spec("seed=1,seed=2")
    with pytest.raises(ValueError, match=r"'blur' needs a value"):
        parse_sim_spec("blur")
    with pytest.raises(ValueError, match=r"unknown preset 'midas'; known presets: fastdepth, unidepth-lo"):
        parse_sim_spec("preset=midas")
    with pytest.raises(ValueError, match=r"preset and absrel both"):
        parse_sim_spec("preset=fastdepth,absrel=0.1")
    with pytest.raises(ValueError, match=r"fill='maybe' is not 0/1"):
        parse_sim_spec("fill=maybe")
    with pytest.raises(ValueError, match=r"unknown depth source"):
        make_depth_source("simulated:absrel=0.1")
    assert set(KNOWN_KEYS) >= {"absrel", "preset", "seed", "scale", "scale_jitter", "warp", "blur", "outliers", "fill"}


def test_spec_resolution():
    # Explicit keys override the calibrated mix; nothing given = no error but the fill.
    p = resolve(parse_sim_spec("absrel=0.08,blur=0,seed=5"))
    assert p.blur == 0 and p.seed == 5 and p.warp > 0 and p.scale > 0
    assert resolve(parse_sim_spec("")) == SimParams()
    assert resolve(parse_sim_spec("warp=0.1")) == SimParams(warp=0.1)
    # The FastDepth preset carries FastDepth's measured scale per development sequence.
    fd = parse_sim_spec("preset=fastdepth,seed=0")
    teddy = resolve(fd, "rgbd_dataset_freiburg3_teddy")
    assert teddy.bias == pytest.approx(1 / 1.667, rel=0.01) and teddy.scale == 0
    assert resolve(fd, "elsewhere").bias == 1 and resolve(fd, "elsewhere").scale > 0
    assert set(presets()) >= {"fastdepth", "unidepth-lo", "unidepth", "unidepth-hi"}
    u = resolve(parse_sim_spec("preset=unidepth,seed=1"))
    assert u == resolve(parse_sim_spec("absrel=0.08,seed=1"))


def test_make_depth_source_end_to_end(shared_dir, tmp_path):
    path = shared_dir / "data" / "tum" / "rgbd_dataset_freiburg1_xyz"
    if not path.is_dir():
        pytest.skip(f"TUM fr1_xyz not at {path}")
    seq = TumSequence(path, max_frames=1, scale=0.25)
    f = seq[0]
    src = make_depth_source("sim:absrel=0.08,seed=0", cache_dir=tmp_path, sequence_key=seq.name)
    assert isinstance(src, SimulatedDepth) and src.simulated  # not cached: nothing written
    assert SIM_DESCRIPTION in src.name and "absrel=0.08" in src.name and "seed=0" in src.name
    pred = src.predict_frame(f)
    assert pred.depth.shape == f.depth.shape and pred.depth.dtype == np.float32 and pred.confidence is None
    assert np.all(pred.depth[~f.valid_mask] == 0) and np.all(pred.depth[f.valid_mask] > 0)  # holes filled
    both = (f.depth > 0) & f.valid_mask
    assert 0.01 < np.mean(np.abs(pred.depth[both] - f.depth[both]) / f.depth[both]) < 0.3
    assert np.array_equal(src.predict_frame(seq[0]).depth, pred.depth)
    assert not any(tmp_path.iterdir())
    # A frame without sensor depth gets no prediction (like sensor mode), not an error.
    assert src.predict_frame(dataclasses.replace(f, depth=None)).depth is None
    with pytest.raises(TypeError, match="no RGB-only prediction"):
        src.predict(f.rgb, f.camera)
