"""carry_corrections: frames follow their keyframes when a closing refinement moves them."""
import cv2
import numpy as np
import pytest

from udgs_jax.slam.session import carry_corrections


def _pose(rvec, t):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    T[:3, 3] = t
    return T


@pytest.fixture
def trajectory():
    rng = np.random.default_rng(0)
    poses = np.stack([_pose(rng.normal(0, 0.2, 3), rng.normal(0, 1, 3)) for _ in range(9)])
    return poses, [0, 4, 8]


def test_no_correction_is_identity(trajectory):
    poses, kf = trajectory
    out = carry_corrections(poses, kf, poses[kf], poses[kf])
    np.testing.assert_allclose(out, poses, atol=1e-12)


def test_common_correction_moves_every_frame_rigidly(trajectory):
    poses, kf = trajectory
    W = _pose([0.1, -0.2, 0.05], [0.3, 0.0, -0.1])
    out = carry_corrections(poses, kf, poses[kf], W @ poses[kf])
    np.testing.assert_allclose(out, W @ poses, atol=1e-9)
    # relative poses between any two frames are those tracked
    rel = lambda P, i, j: np.linalg.inv(P[i]) @ P[j]
    np.testing.assert_allclose(rel(out, 1, 6), rel(poses, 1, 6), atol=1e-9)


def test_interpolates_between_keyframes_and_keeps_lost_frames_lost(trajectory):
    poses, kf = trajectory
    poses = poses.copy()
    poses[3] = np.nan
    after = poses[kf].copy()
    after[1] = _pose([0, 0, 0.2], [0.4, 0, 0]) @ after[1]  # keyframe 1 (frame 4) moves; 0 and 2 stay
    out = carry_corrections(poses, kf, poses[kf], after)
    assert np.isnan(out[3]).all()
    np.testing.assert_allclose(out[0], poses[0], atol=1e-12)
    np.testing.assert_allclose(out[8], poses[8], atol=1e-12)
    W2 = out[2] @ np.linalg.inv(poses[2])  # halfway from keyframe 0 (identity) to keyframe 1
    np.testing.assert_allclose(W2[:3, 3], [0.2, 0, 0], atol=1e-9)
    np.testing.assert_allclose(cv2.Rodrigues(np.ascontiguousarray(W2[:3, :3]))[0].ravel(), [0, 0, 0.1], atol=1e-9)
    W6 = out[6] @ np.linalg.inv(poses[6])  # halfway from keyframe 1 back to identity
    np.testing.assert_allclose(W6[:3, 3], [0.2, 0, 0], atol=1e-9)
