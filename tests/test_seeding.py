"""Seeding new Gaussians from an RGB-D keyframe (udgs_jax.seeding)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from udgs_jax.eval import psnr
from udgs_jax.geometry import Camera, se3_exp
from udgs_jax.seeding import fill_depth_holes, insertion_mask, seed_gaussians
from udgs_jax.splatting import render

CAM = Camera(50.0, 52.0, 31.5, 23.5, 64, 48)


def _render_seed(new, cam, T_cw):
    o = render(new["means"], np.exp(new["log_scales"]), new["quats"], new["colors"],
               1 / (1 + np.exp(-new["opacity_logits"])), cam, jnp.asarray(T_cw, jnp.float32))
    return np.asarray(o.color), np.asarray(o.alpha), np.asarray(o.depth)


def test_flat_plane_one_gaussian_per_top_cell_backprojected():
    depth = np.full((48, 64), 2.0, np.float32)
    rgb = np.full((48, 64, 3), 0.4, np.float32)
    T_cw = np.asarray(se3_exp(jnp.array([0.1, -0.2, 0.3, 0.05, 0.1, -0.02])), np.float64)
    new = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, T_cw, cell_max=8, cell_min=1, opacity=0.9)
    assert len(new["means"]) == (48 // 8) * (64 // 8)  # nothing to split on a flat plane
    xc = new["means"] @ T_cw[:3, :3].T + T_cw[:3, 3]
    u = CAM.fx * xc[:, 0] / xc[:, 2] + CAM.cx
    v = CAM.fy * xc[:, 1] / xc[:, 2] + CAM.cy
    np.testing.assert_allclose(xc[:, 2], 2.0, rtol=1e-5)
    np.testing.assert_allclose(np.sort(np.unique(np.round(u, 3))), 3.5 + 8 * np.arange(8), atol=1e-3)  # cell centres
    np.testing.assert_allclose(np.sort(np.unique(np.round(v, 3))), 3.5 + 8 * np.arange(6), atol=1e-3)
    np.testing.assert_allclose(np.exp(new["log_scales"]), 0.6 * 8 * 2.0 / 51.0, rtol=1e-5)
    np.testing.assert_allclose(new["colors"], 0.4, atol=1e-6)
    np.testing.assert_allclose(1 / (1 + np.exp(-new["opacity_logits"])), 0.9, rtol=1e-6)
    assert not new["filled"].any()


def test_texture_and_depth_edges_get_small_cells():
    rng = np.random.default_rng(0)
    rgb = np.full((48, 64, 3), 0.5, np.float32)
    rgb[:, 32:] = rng.uniform(0, 1, (48, 32, 3))  # textured right half
    depth = np.full((48, 64), 2.0, np.float32)
    new = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, np.eye(4), cell_max=4, cell_min=1)
    u = new["means"][:, 0] / new["means"][:, 2] * CAM.fx + CAM.cx
    assert (u < 31).sum() == 12 * 8  # flat half: 4x4 cells
    assert (u > 31.9).sum() == 48 * 32  # random texture: split to single pixels
    # a depth step splits the cells across it even where the colour is flat
    d2 = depth.copy()
    d2[:, 30:] = 3.0
    flat = np.full((48, 64, 3), 0.5, np.float32)
    new2 = seed_gaussians(flat, d2, np.ones((48, 64), bool), CAM, np.eye(4), cell_max=4, cell_min=1)
    assert len(new2["means"]) == 12 * 15 + 12 * 4  # the cells over columns 28-31 split in four 2x2 cells, the rest stay 4x4
    np.testing.assert_allclose(np.sort(np.unique(new2["means"][:, 2])), [2.0, 3.0])


def test_need_mask_and_validity():
    rgb = np.random.default_rng(1).uniform(0, 1, (48, 64, 3)).astype(np.float32)
    depth = np.full((48, 64), 2.0, np.float32)
    none = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, np.eye(4), need=np.zeros((48, 64), bool))
    assert len(none["means"]) == 0 and none["means"].shape == (0, 3)
    need = np.zeros((48, 64), bool)
    need[:, :16] = True
    some = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, np.eye(4), need=need, cell_min=1)
    u = some["means"][:, 0] / some["means"][:, 2] * CAM.fx + CAM.cx
    assert u.max() < 16 and len(u) == 48 * 16
    # no depth and no hole filling: nothing seeded there; outside rgb_valid: never
    nofill = seed_gaussians(rgb, depth, np.zeros((48, 64), bool), CAM, np.eye(4), fill_holes=False)
    assert len(nofill["means"]) == 0
    rv = np.ones((48, 64), bool)
    rv[:, 32:] = False
    half = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, np.eye(4), rgb_valid=rv)
    assert (half["means"][:, 0] / half["means"][:, 2] * CAM.fx + CAM.cx).max() < 32


def test_fill_depth_holes_takes_the_background():
    d = np.full((20, 30), 4.0, np.float32)
    d[5:15, 5:15] = 1.0  # an object in front
    valid = np.ones((20, 30), bool)
    valid[5:15, 15:18] = False  # the sensor's shadow beside it
    valid[0:3, :] = False  # beyond range at the top
    out, filled = fill_depth_holes(d, valid, radius=3)  # the shadow is 3 pixels wide
    assert np.array_equal(filled, ~valid)
    np.testing.assert_allclose(out[5:15, 15:18], 4.0)  # background, not the object
    np.testing.assert_allclose(out[0:3, :], 4.0)
    np.testing.assert_allclose(out[valid], d[valid])
    # a region restricts the fill; an all-invalid image fills nothing
    reg = np.zeros_like(valid)
    reg[0:3, :] = True
    out2, filled2 = fill_depth_holes(d, valid, reg, radius=3)
    assert np.array_equal(filled2, reg) and not filled2[5:15, 15:18].any()
    _, f3 = fill_depth_holes(d, np.zeros_like(valid))
    assert not f3.any()


def test_seeded_patch_renders_its_image_at_once():
    """A textured plane with a depth hole: the seed alone, with no optimisation, renders
    close to the image everywhere (no half-brightness, no dots, no black hole)."""
    H, W = 48, 64
    jj, ii = np.mgrid[0:H, 0:W]
    rgb = np.stack([0.5 + 0.3 * np.sin(ii / 5.0), 0.5 + 0.3 * np.cos(jj / 4.0), 0.4 + 0.2 * np.sin((ii + jj) / 7.0)], -1)
    rgb = rgb.astype(np.float32)
    depth = (2.0 + 0.01 * ii).astype(np.float32)
    valid = np.ones((H, W), bool)
    valid[10:25, 30:50] = False
    new = seed_gaussians(rgb, depth, valid, CAM, np.eye(4))
    assert new["filled"].any()
    img, alpha, _ = _render_seed(new, CAM, np.eye(4))
    assert alpha[2:-2, 2:-2].min() > 0.9
    assert alpha[10:25, 30:50].min() > 0.9  # the hole is covered
    assert float(psnr(img, rgb)) > 28.0
    # the old seeding (0.5 opacity, no fill) rendered this at about half brightness
    dim = seed_gaussians(rgb, depth, valid, CAM, np.eye(4), opacity=0.5, fill_holes=False)
    img_dim, alpha_dim, _ = _render_seed(dim, CAM, np.eye(4))
    assert float(psnr(img_dim, rgb)) < float(psnr(img, rgb)) - 10


def test_insertion_mask():
    d = np.full((4, 4), 2.0, np.float32)
    alpha = np.ones((4, 4), np.float32)
    alpha[0, 0] = 0.1
    dr = d.copy()
    dr[1, 1] = 3.0  # depth error
    valid = np.ones((4, 4), bool)
    valid[3, 3] = False
    alpha[3, 3] = 0.2  # no depth, but unexplained colour: seeded (hole filling)
    m = insertion_mask(d, valid, alpha, dr * alpha, 0.5, 0.1)
    assert m[0, 0] and m[1, 1] and m[3, 3] and m.sum() == 3
    rv = np.ones((4, 4), bool)
    rv[3, 3] = False
    assert not insertion_mask(d, valid, alpha, dr * alpha, 0.5, 0.1, rv)[3, 3]


def test_insertion_mask_color_gate():
    """With ``color_err`` a depth disagreement seeds only where the render's colour is off as
    well (after the frame's exposure gain); holes in the map seed either way."""
    h, w = 24, 32
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.2, 0.8, (h, w, 3)).astype(np.float32)
    ren = obs / 1.3  # a darker exposure, otherwise the same image: the gain absorbs it
    ren[2:10, 2:10] = 0.5 * ren[2:10, 2:10] + 0.25  # wrong texture here
    d = np.full((h, w), 2.0, np.float32)
    dr = d.copy()
    dr[:, :16] = 3.0  # the prior disagrees over the left half
    alpha = np.ones((h, w), np.float32)
    alpha[20:, 28:] = 0.1  # a hole in the map, colour right
    valid = np.ones((h, w), bool)
    plain = insertion_mask(d, valid, alpha, dr * alpha, 0.5, 0.1)
    assert plain[:, :16].all() and plain[20:, 28:].all()
    gated = insertion_mask(d, valid, alpha, dr * alpha, 0.5, 0.1, color_obs=obs, color_render=ren,
                           color_err=0.05)
    assert gated[4:8, 4:8].all()  # disagreement and wrong colour
    assert not gated[12:, 2:14].any()  # disagreement, colour right up to the exposure
    assert gated[20:, 28:].all()  # the hole
    assert not gated[:18, 16:26].any()  # agreement
    with pytest.raises(ValueError, match="color_obs"):
        insertion_mask(d, valid, alpha, dr * alpha, 0.5, 0.1, color_err=0.05)


def test_depth_edges_split_below_cell_min():
    """A silhouette inside a smallest cell: without splitting further, one Gaussian would
    carry the mean colour of both sides at the median depth (a floater seen from elsewhere)."""
    depth = np.full((48, 64), 3.0, np.float32)
    depth[:, 33:] = 1.5  # the edge runs through the 2x2 cells over columns 32-33
    rgb = np.full((48, 64, 3), 0.2, np.float32)
    rgb[:, 33:] = 0.8
    new = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, np.eye(4), cell_max=4, cell_min=2)
    z = new["means"][:, 2]
    c = new["colors"][:, 0]
    np.testing.assert_allclose(c[np.isclose(z, 3.0)], 0.2, atol=1e-6)  # no mixed colours at either depth
    np.testing.assert_allclose(c[np.isclose(z, 1.5)], 0.8, atol=1e-6)
    assert set(np.round(z, 3)) == {3.0, 1.5}
    old = seed_gaussians(rgb, depth, np.ones((48, 64), bool), CAM, np.eye(4), cell_max=4, cell_min=2, edges_to_pixels=False)
    assert np.any(np.abs(old["colors"][:, 0] - 0.5) < 0.01)  # the mixed cell it would have made


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 16), st.integers(0, 2**31 - 1), st.floats(0.0, 1.0))
def test_nan_median_min_max_matches_numpy(k, seed, nan_frac):
    """The one-sort median/min/max equals numpy's nan-aware reductions, rows of NaN included."""
    import warnings

    from udgs_jax.seeding import _nan_median_min_max

    rng = np.random.default_rng(seed)
    z = rng.uniform(0.1, 5.0, (7, 5, k)).astype(np.float32)
    z[rng.random(z.shape) < nan_frac] = np.nan
    z[0, 0] = np.nan  # a row with no value
    med, lo, hi = _nan_median_min_max(z)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        np.testing.assert_array_equal(med, np.nanmedian(z, -1).astype(np.float32))
        np.testing.assert_array_equal(lo, np.nanmin(z, -1))
        np.testing.assert_array_equal(hi, np.nanmax(z, -1))
    assert med.dtype == z.dtype
