"""The frame-at-a-time API (udgs_jax.slam.start / step / finish) and determinism, on a
short synthetic sequence read through the TUM reader (tests/synthetic_tum.py: 80x60,
6 frames, few iterations)."""
from __future__ import annotations

import numpy as np
import pytest

from synthetic_tum import CFG
from udgs_jax import slam


# the session's 6-frame synthetic sequence and its reference run (tests/conftest.py)
@pytest.fixture
def seq_dir(synthetic6_dir):
    return synthetic6_dir


@pytest.fixture
def frames(synthetic6_frames):
    return synthetic6_frames


@pytest.fixture
def reference(synthetic6_reference):
    return synthetic6_reference


def assert_same_run(a, b):
    """Bit-identical trajectories (as tracked and as refined), keyframes and maps."""
    assert a.kf_frames == b.kf_frames and a.tracking == b.tracking
    np.testing.assert_array_equal(a.tracked_c2w, b.tracked_c2w)
    np.testing.assert_array_equal(a.poses_c2w, b.poses_c2w)
    for k, v in vars(a.gmap).items():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(getattr(b.gmap, k)), err_msg=k)
    np.testing.assert_array_equal(np.asarray(a.state.key), np.asarray(b.state.key))



def test_step_loop_is_run(frames, reference):
    """start/step/finish by hand is run(), bit for bit; info has the per-phase times."""
    ss = slam.start(frames[0].camera, CFG)
    infos = []
    for f in frames:
        ss, info = slam.step(ss, f)
        infos.append(info)
    assert ss.n_frames == len(frames) and ss.host.kf_frames == tuple(reference.kf_frames)
    res = slam.finish(ss)
    assert_same_run(res, reference)
    # the run exercises the window, densification and both buffers' growth
    assert len(res.kf_frames) >= 3 and res.stats["densified"] > 0 and res.stats["grow_events"] >= 2
    for info in infos:
        assert info["tracking"] == "ok"
        for k in ("time_track_s", "time_map_s", "time_host_s"):
            assert info[k] >= 0.0
    assert infos[0]["keyframe"] and infos[0]["time_map_s"] > 0  # the first frame is mapped
    assert all(i["time_track_s"] > 0 for i in infos[1:])
    # the closing's re-tracking of the keyframes (final_retrack) is tracking time too
    assert res.stats["time_retrack_s"] > 0
    assert res.stats["time_track_s"] == pytest.approx(sum(i["time_track_s"] for i in infos) + res.stats["time_retrack_s"])
    assert res.stats["frames_ok"] == len(frames) and res.stats["frames_lost"] == 0


def test_step_leaves_its_input_unchanged(frames, reference):
    """A session is a value: stepping it again from the same point gives the same run."""
    ss = slam.start(frames[0].camera, CFG)
    for f in frames[:3]:
        ss, _ = slam.step(ss, f)
    host_before = ss.host
    branch = ss
    for f in frames[3:]:
        branch, _ = slam.step(branch, f)
    assert ss.host is host_before and ss.n_frames == 3
    for f in frames[3:]:
        ss, _ = slam.step(ss, f)
    assert_same_run(slam.finish(ss), reference)
    assert_same_run(slam.finish(branch), reference)


def test_deterministic_and_seeded(frames, reference):
    """Same seed and inputs: bit-identical; another PRNG key: another map (the key is used;
    changing it in the state rather than through ``seed`` avoids recompiling every step)."""
    import jax

    assert_same_run(slam.run(frames, CFG), reference)
    ss = slam.start(frames[0].camera, CFG)
    ss = ss.replace(state=ss.state.replace(key=jax.random.PRNGKey(1)))
    other = slam.run(frames, session=ss)
    assert not np.array_equal(np.asarray(other.gmap.means), np.asarray(reference.gmap.means))


def test_run_resumes_from_a_session(frames, reference):
    """run(session=...) continues a session with the frames that follow."""
    seen = []
    ss = None

    def keep(s):
        nonlocal ss
        seen.append(s.n_frames)
        if s.n_frames == 4:
            ss = s

    slam.run(frames, CFG, on_session=keep)
    assert seen == list(range(1, len(frames) + 1))
    assert_same_run(slam.run(frames[4:], session=ss), reference)


def test_frame_of_another_camera_is_refused(frames):
    from udgs_jax.data.tum import Frame

    ss = slam.start(frames[0].camera, CFG)
    f = frames[0]
    cam2 = f.camera.resized(f.camera.width // 2, f.camera.height // 2)
    small = Frame(0, 0.0, f.rgb[::2, ::2].copy(), f.depth[::2, ::2].copy(), f.pose_c2w, f.valid_mask[::2, ::2], cam2)
    with pytest.raises(slam.SlamError, match="frame 0.*image size 40x30 differs from the camera's 80x60"):
        slam.step(ss, small)
    other = Frame(0, 0.0, f.rgb, f.depth, f.pose_c2w, f.valid_mask, f.camera.__class__(
        2 * f.camera.fx, 2 * f.camera.fy, f.camera.cx, f.camera.cy, f.camera.width, f.camera.height))
    with pytest.raises(slam.SlamError, match="frame 0.*camera .* differs from the session's"):
        slam.step(ss, other)
