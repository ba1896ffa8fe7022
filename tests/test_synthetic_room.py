"""The synthetic room's pose interpolation (motion blur and rolling shutter sample poses
between frames with it)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from experiments.synthetic_room import pose_at


def _poses():
    Ts = []
    for k in range(3):
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.1 * k, 0.02 * k]))[0]
        T[:3, 3] = [0.01 * k, -0.02 * k * k, 0.005]
        Ts.append(T)
    return np.stack(Ts)


def test_pose_at_frames_and_between():
    Ts = _poses()
    np.testing.assert_allclose(pose_at(Ts, 1, 0.0), Ts[1])
    np.testing.assert_allclose(pose_at(Ts, 1, 1.0), Ts[2], atol=1e-12)
    np.testing.assert_allclose(pose_at(Ts, 1, -1.0), Ts[0], atol=1e-12)
    h = pose_at(Ts, 1, 0.5)
    np.testing.assert_allclose(h[:3, 3], 0.5 * (Ts[1][:3, 3] + Ts[2][:3, 3]))
    # half the relative rotation: applying it twice gives the whole
    R_half = Ts[1][:3, :3].T @ h[:3, :3]
    np.testing.assert_allclose(R_half @ R_half, Ts[1][:3, :3].T @ Ts[2][:3, :3], atol=1e-12)
    np.testing.assert_allclose(h[:3, :3] @ h[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("k, s", [(0, -0.4), (2, 0.4)])
def test_pose_at_clamps_at_the_ends(k, s):
    Ts = _poses()
    np.testing.assert_allclose(pose_at(Ts, k, s), Ts[k])


def test_view_colors_follow_the_viewing_direction():
    from experiments.synthetic_room import view_colors

    sc = {"means": np.zeros((2, 3)), "colors": np.full((2, 3), 0.5, np.float32)}
    axes = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, -2.0]  # the camera on the -z side of both Gaussians
    c = view_colors(sc, axes, T, 0.2)
    np.testing.assert_allclose(c[0], 0.6, atol=1e-6)  # seen along its axis: brighter
    np.testing.assert_allclose(c[1], 0.4, atol=1e-6)  # from behind it: darker
    np.testing.assert_allclose(view_colors(sc, axes, T, 0.0), sc["colors"])


def test_kinect_depth_error_grows_as_z_squared():
    from experiments.synthetic_room import kinect

    rng = np.random.default_rng(0)
    for z, lo, hi in ((1.0, 0.5e-3, 4e-3), (4.0, 1.5e-2, 6e-2)):
        d = kinect(np.full((200, 200), z), rng)
        err = np.std(d - z)
        assert lo < err < hi, (z, err)
        assert abs(np.mean(d) - z) < 0.1 * err + 1e-4  # zero-mean to first order
    assert (kinect(np.zeros((4, 4)), rng) == 0).all()


def test_radius2_is_zero_at_the_principal_point_and_one_at_the_corner():
    from experiments.synthetic_room import radius2
    from udgs_jax.data.tum import calibration

    cam = calibration("freiburg3")[0]
    r2 = radius2(cam)
    assert r2.shape == (cam.height, cam.width)
    assert r2[0, 0] == pytest.approx(1.0)
    assert r2.min() < 1e-2 and np.unravel_index(np.argmin(r2), r2.shape) == (round(cam.cy), round(cam.cx))
    assert (r2 >= 0).all() and r2.max() < 1.5
