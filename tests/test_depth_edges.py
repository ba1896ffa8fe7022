"""The depth-discontinuity mask (udgs_jax/depth/edges.py) on scenes with a known answer."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from udgs_jax.data.tum import Frame
from udgs_jax.depth.edges import discontinuity_mask, log_depth_slope
from udgs_jax.geometry import Camera


def _plane(h, w, tilt):
    """A plane tilted ``tilt`` rad about the vertical axis at 2 m, seen by a pinhole with
    TUM's field of view (f = 0.82 w): depth along the optical axis, float32 [h, w]."""
    f = 0.82 * w
    u = (np.arange(w) - w / 2 + 0.5) / f
    # plane z = 2 + tan(tilt) x; the ray (u, 1) meets it at z = 2 / (1 - tan(tilt) u)
    z = 2.0 / (1.0 - np.tan(tilt) * u)
    return np.broadcast_to(z, (h, w)).astype(np.float32).copy()


def _bear(h, w, ramp_px):
    """A 1 m square in front of a 2.5 m wall; its right silhouette an interpolated ramp of
    ``ramp_px`` pixels (what a push-pull fill or a network predicts there). Returns depth and
    a bool mask of the ramp's pixels."""
    d = np.full((h, w), 2.5, np.float32)
    r0, r1, c0, c1 = h // 4, 3 * h // 4, w // 4, w // 2
    d[r0:r1, c0:c1] = 1.0
    ramp = np.zeros((h, w), bool)
    t = (np.arange(1, ramp_px + 1) / (ramp_px + 1)).astype(np.float32)
    d[r0:r1, c1:c1 + ramp_px] = 2.5 ** t  # even steps in log depth from 1 to 2.5 m
    ramp[r0:r1, c1:c1 + ramp_px] = True
    return d, ramp


def test_tilted_plane_is_kept_at_both_resolutions():
    for w in (320, 640):
        d = _plane(w * 3 // 4, w, tilt=0.92)  # a wall at 53 degrees: depth 1.1 to 10 m across the image
        m = np.asarray(discontinuity_mask(d, np.ones(d.shape, bool), 0.02))
        assert not m.any(), w


def test_silhouette_ramp_is_masked_and_the_surfaces_kept():
    d, ramp = _bear(120, 160, ramp_px=4)  # 4 px at 160 px width: 16 px at 640
    m = np.asarray(discontinuity_mask(d, np.ones(d.shape, bool), 0.02))
    assert m[ramp].all()
    # only the ramp and the one-pixel seams of the sharp silhouettes go
    assert m.sum() < ramp.sum() + 4 * 2 * 60 + 10
    assert not m[10:20, 10:150].any() and not m[40:80, 50:75].any()


def test_the_threshold_follows_the_image_width():
    """The same scene at twice the resolution (ramp twice as many pixels) gives the same
    verdict: the threshold is per pixel at 640 px and scales with the width."""
    for threshold, expect in ((0.035, 0.0), (0.03, 1.0)):
        for scale in (1, 2):
            # 7 * scale steps of log(2.5) / (7 scale): 0.131 per pixel at 160 px, 0.033 at 640
            d, ramp = _bear(120 * scale, 160 * scale, ramp_px=7 * scale - 1)
            m = np.asarray(discontinuity_mask(d, np.ones(d.shape, bool), threshold))
            rows = np.flatnonzero(ramp.any(1))
            inner = ramp.copy()
            inner[[rows[0], rows[-1]]] = False  # the ramp's ends above and below step to the wall
            assert m[inner].mean() == expect, (threshold, scale)


def test_invalid_pixels_are_neither_masked_nor_neighbours():
    d, _ = _bear(60, 80, ramp_px=0)
    valid = np.ones(d.shape, bool)
    valid[:, 40:] = False  # the sensor sees nothing right of the square's edge
    d[~valid] = 0.0
    s = np.asarray(log_depth_slope(d, valid))
    m = np.asarray(discontinuity_mask(d, valid, 0.02))
    assert not m[~valid].any() and np.all(s[~valid] == 0)
    # the square's right edge borders only invalid pixels: no step is seen there
    assert not m[20:40, 36:40].any()


@settings(max_examples=20, deadline=None)
@given(st.floats(0.2, 5.0), st.integers(0, 2**31 - 1))
def test_property_invariant_to_the_depth_scale(factor, seed):
    """A log-depth slope: a prediction off by a global factor (a network's scale error)
    gets the same mask."""
    rng = np.random.default_rng(seed)
    d = np.exp(rng.normal(0.5, 0.4, (24, 32))).astype(np.float32)
    d = np.repeat(np.repeat(d, 2, 0), 2, 1)  # pieces that are flat inside
    valid = rng.uniform(size=d.shape) > 0.1
    a = np.asarray(discontinuity_mask(d, valid, 0.02))
    b = np.asarray(discontinuity_mask(d * np.float32(factor), valid, 0.02))
    assert np.array_equal(a, b)
    assert not (a & ~valid).any()


def test_prepare_frame_drops_the_ramp_that_the_iqr_filter_keeps():
    from udgs_jax.slam import SlamConfig
    from udgs_jax.slam.inputs import prepare_frame

    d, ramp = _bear(120, 160, ramp_px=4)
    cam = Camera(fx=131.0, fy=131.0, cx=80.0, cy=60.0, width=160, height=120)
    rgb = np.zeros((120, 160, 3), np.uint8)
    fr = Frame(0, 0.0, rgb, d, None, np.ones(d.shape, bool), cam)
    kept = np.asarray(prepare_frame(fr, d, SlamConfig()).depth_valid)
    assert kept[ramp].mean() > 0.9  # the IQR filter alone keeps most of the ramp
    masked = np.asarray(prepare_frame(fr, d, SlamConfig(depth_edge_mask=0.02)).depth_valid)
    assert not masked[ramp].any()
    assert masked[10:20, 10:150].all()
    with pytest.raises(ValueError, match="depth_edge_mask"):
        SlamConfig(depth_edge_mask=-1.0)
