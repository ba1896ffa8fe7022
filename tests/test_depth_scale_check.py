"""experiments.depth_scale_check recovers a known depth-scale error from a synthetic pair."""
import numpy as np
import pytest

from experiments.depth_scale_check import argmin_parabola, pair_costs
from udgs_jax.geometry import Camera

CAM = Camera(300.0, 300.0, 160.0, 120.0, 320, 240)


def _texture(X: np.ndarray) -> np.ndarray:
    """Grey level of a world point on the plane (smooth, non-periodic over the view)."""
    x, y = X[..., 0], X[..., 1]
    return 128 + 50 * np.sin(9.0 * x + 2.0 * np.sin(5.0 * y)) + 40 * np.cos(11.0 * y - 3.0 * x)


def _view(T_cw: np.ndarray):
    """Grey image and depth of the plane z = 2 + 0.3 x (world) seen from ``T_cw``."""
    vv, uu = np.mgrid[0:CAM.height, 0:CAM.width].astype(np.float64)
    ray_c = np.stack([(uu - CAM.cx) / CAM.fx, (vv - CAM.cy) / CAM.fy, np.ones_like(uu)], -1)
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    c_w = -R.T @ t  # camera centre in the world
    d_w = ray_c @ R  # ray directions in the world (R^T d)
    # plane n . X = 2 with n = (-0.3, 0, 1)
    n = np.array([-0.3, 0.0, 1.0])
    lam = (2.0 - n @ c_w) / (d_w @ n)  # depth along the camera z axis, since ray_c has z = 1
    X = c_w + lam[..., None] * d_w
    return _texture(X).astype(np.float32), lam.astype(np.float32)


@pytest.mark.parametrize("true_factor", [0.97, 1.0, 1.02])
def test_recovers_depth_scale(true_factor):
    T_i = np.eye(4)
    T_j = np.eye(4)
    a = 0.03  # a small rotation about y and a 12 cm sideways move, as an orbit
    T_j[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T_j[:3, 3] = [-0.12, 0.02, 0.01]
    gi, di = _view(T_i)
    gj, _ = _view(T_j)
    measured = di / true_factor  # a sensor that reads short by true_factor
    scales = np.linspace(0.94, 1.06, 49)
    c = pair_costs(gi, measured, gj, T_j @ np.linalg.inv(T_i), CAM, np.ones_like(gi, bool), scales)
    s = argmin_parabola(scales, c[0])
    assert abs(s - true_factor) < 0.003, (s, true_factor)


def test_focal_and_depth_scan_shapes():
    gi, di = _view(np.eye(4))
    c = pair_costs(gi, di, gi, np.eye(4), CAM, np.ones_like(gi, bool), np.array([0.99, 1.0, 1.01]),
                   focal_scales=(0.99, 1.0))
    assert c.shape == (2, 3)
    # no motion: any depth factor reprojects every pixel onto itself
    assert np.allclose(c[1], 0.0, atol=1e-3)


def test_argmin_parabola_refines_between_samples():
    x = np.linspace(0.9, 1.1, 21)
    assert abs(argmin_parabola(x, (x - 1.0137) ** 2) - 1.0137) < 1e-9
    assert argmin_parabola(x, x) == pytest.approx(0.9)  # minimum at the grid end stays there
