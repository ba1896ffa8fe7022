"""Tracking states (ok / lost / relocalised, udgs_jax.slam.relocalise): a cut to another
scene is lost and left without poses, the run goes on after it; a kidnapped pose is
relocalised against the keyframes; lost frames are marked in experiments.tum's outputs.
Synthetic sequences of tests/synthetic_tum.py (80x60); a real splice is a slow test."""
from __future__ import annotations

import json

import numpy as np
import pytest

from synthetic_tum import CFG, SCALE, open_synthetic, other_scene, render_frames, write_sequence
from test_checkpoint import cli_env  # noqa: F401  (fixture)
from test_stream import assert_same_run
from udgs_jax import slam
from udgs_jax.data.trajectory import read_tum_trajectory
from udgs_jax.slam.checkpoint import load_checkpoint, save_checkpoint

# poses 0-5 in the room, two frames of another scene, then the room again at poses 8-9
# (the camera moved on during the cut: frames removed)
CUT = slice(6, 8)


@pytest.fixture(scope="module")
def cut_dir(tmp_path_factory):
    fr = render_frames(6) + render_frames(2, start=6, scene=other_scene()) + render_frames(2, start=8)
    return write_sequence(tmp_path_factory.mktemp("cut"), fr)


@pytest.fixture(scope="module")
def cut_frames(cut_dir):
    s = open_synthetic(cut_dir)
    return [s[i] for i in range(len(s))]


@pytest.fixture(scope="module")
def cut_run(cut_frames):
    return slam.run(cut_frames, CFG)


def _pos_err(res, frames, i):
    return float(np.linalg.norm(res.poses_c2w[i][:3, 3] - frames[i].pose_c2w[:3, 3]))


def test_cut_is_lost_without_poses_and_the_run_goes_on(cut_run, cut_frames):
    res = cut_run
    assert res.tracking[CUT] == ["lost", "lost"], res.tracking
    assert all(s == "ok" for s in res.tracking[:6])
    assert not res.posed[CUT].any() and np.isnan(res.poses_c2w[CUT]).all()  # no made-up pose
    assert res.stats["frames_lost"] == 2 and set(range(6, 8)) <= set(res.diverged)
    assert not set(res.kf_frames) & {6, 7}  # the other scene never entered the map
    for i in (8, 9):  # back in the room: tracked again (from the last good pose or relocalised)
        assert res.tracking[i] in ("ok", "relocalised") and _pos_err(res, cut_frames, i) < 0.02
    for i in range(6, 8):
        assert res.frame_info[i]["agreement"] < CFG.lost_agreement
        assert len(res.frame_info[i]["reloc_candidates"]) == CFG.reloc_candidates


def test_resume_inside_the_cut(cut_run, cut_frames, tmp_path):
    """A checkpoint taken while lost resumes to the same run."""
    ss = slam.start(cut_frames[0].camera, CFG)
    for f in cut_frames[:7]:
        ss, _ = slam.step(ss, f)
    assert ss.host.tracking[-1] == "lost" and ss.host.lost_run == 1
    save_checkpoint(tmp_path, ss)
    assert_same_run(slam.run(cut_frames[7:], session=load_checkpoint(tmp_path)), cut_run)


def test_kidnapped_pose_is_relocalised(cut_frames):
    """The pose tracking starts from is 0.4 m and 10 degrees off (a kidnapped camera): the
    tracked pose fails the check, relocalisation from the keyframes recovers the frame."""
    from udgs_jax.geometry import se3_exp
    import jax.numpy as jnp

    ss = slam.start(cut_frames[0].camera, CFG)
    for f in cut_frames[:5]:
        ss, _ = slam.step(ss, f)
    off = np.asarray(se3_exp(jnp.asarray([0.4, -0.2, 0.3, 0.1, 0.15, -0.1], jnp.float32)), np.float64)
    kidnapped = ss.replace(state=ss.state.replace(pose=jnp.asarray(off @ np.asarray(ss.state.pose), jnp.float32),
                                                  velocity=jnp.eye(4, dtype=jnp.float32)))
    ss2, info = slam.step(kidnapped, cut_frames[5])
    assert info["tracking"] == "relocalised", info
    assert info["reloc_candidates"][0][0] >= 0  # the best candidate was a keyframe, not the last pose
    T = ss2.host.tracked_c2w[-1]
    # 1.3 cm measured with these few tracking iterations (15) from keyframe 4's pose, 2 cm away
    assert np.linalg.norm(T[:3, 3] - cut_frames[5].pose_c2w[:3, 3]) < 0.02
    assert ss2.host.diverged == (5,) and not info["keyframe"]


def test_cli_marks_lost_frames(cut_dir, cli_env, tmp_path):  # noqa: F811
    from experiments.tum import main

    out = tmp_path / "out"
    assert main(["--seq", str(cut_dir), "--scale", str(SCALE), "--config", str(cli_env), "--out", str(out),
                 "--no-progress"]) == 0
    states = [l.split() for l in (out / "tracking.txt").read_text().splitlines() if not l.startswith("#")]
    assert [s for _, s in states][6:8] == ["lost", "lost"] and len(states) == 10
    traj = read_tum_trajectory(out / "trajectory.txt")
    lost_ts = {float(t) for t, s in states if s == "lost"}
    assert len(traj) == 8 and not lost_ts & set(np.round(traj.timestamps, 6))
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames_posed"] == 8 and m["frames_lost"] == 2 and m["tracking"]["lost"] == 2
    assert m["ate_se3_all_pairs"] == 8 and m["ate_se3_all_cm"] < 2.0


@pytest.mark.slow
def test_real_splice_fr3_teddy_office(shared_dir):
    """fr3_teddy 0-9, four frames of fr3_office spliced in, fr3_teddy 20-25 (frames removed),
    160x120, the default configuration: the office frames are lost, teddy is tracked again."""
    import dataclasses

    from udgs_jax.data.tum import DataError, open_sequence
    from udgs_jax.slam import load_config

    try:
        t = open_sequence("fr3_teddy", shared_dir / "data" / "tum", scale=0.25)
        o = open_sequence("fr3_office", shared_dir / "data" / "tum", scale=0.25)
    except DataError as e:
        pytest.skip(f"TUM data not available: {e}")
    idx = [(t, i) for i in range(10)] + [(o, i) for i in range(4)] + [(t, i) for i in range(20, 26)]
    frames = [dataclasses.replace(s[i], index=k, timestamp=k / 30) for k, (s, i) in enumerate(idx)]
    from experiments.tum import DEFAULT_CONFIG

    res = slam.run(frames, load_config(DEFAULT_CONFIG, {"progress": False}))
    assert res.tracking[10:14] == ["lost"] * 4, res.tracking
    assert all(s in ("ok", "relocalised") for s in res.tracking[14:]) and all(s == "ok" for s in res.tracking[:10])
