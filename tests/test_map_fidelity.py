"""Causes of sparkles and holes in the map, each shown on a synthetic scene (issue 9)."""
from __future__ import annotations

import numpy as np
import pytest

from udgs_jax.data.tum import Frame
from udgs_jax.geometry import Camera
from udgs_jax.slam import SlamConfig, map_step
from udgs_jax.slam.driver import _Mapper, prepare_frame
from udgs_jax.slam.state import init_state
from udgs_jax.slam.tracking import render_view

import jax.numpy as jnp

CAM = Camera(50.0, 50.0, 31.5, 23.5, 64, 48)


def _seeded(rgb, cfg):
    depth = np.full((48, 64), 2.0, np.float32)
    fr = Frame(0, 0.0, rgb, depth, None, np.ones((48, 64), bool), CAM)
    fd = prepare_frame(fr, depth, cfg)
    st = init_state(CAM, cfg)
    st, _ = _Mapper(CAM, cfg).add_keyframe(st, fd, fd.depth, 0, np.eye(4), None, None)
    return st


@pytest.mark.parametrize("project", [False, True])
def test_colour_pushed_past_the_clip_gets_stuck_unless_projected(project):
    """A colour driven above 1 (here: dim Gaussians asked for white) sits where the clip at
    activation has no gradient: when the target later turns grey it cannot come back and
    renders as a white sparkle. Projecting the colours to [0, 1] after each step keeps them
    trainable."""
    cfg = SlamConfig(progress=False, depth_filter=False, capacity=1024, insert_cell_max=8, insert_cell_min=8,
                     init_opacity=0.3, lr_opacity=0.0, lr_colors=0.05, lambda_color=1.0, map_project_colors=project,
                     map_coverage_weight=0.0, isotropy_weight=0.0)
    white = np.full((48, 64, 3), 255, np.uint8)
    st = _seeded(white, cfg)
    st, _ = map_step(st, 40, CAM, cfg)
    c = np.asarray(st.gmap.colors)[np.asarray(st.gmap.active)]
    assert (c.max() > 1.0) != project  # unprojected colours overshoot the clip
    grey = np.full((48, 64, 3), 77, np.uint8)  # 0.3
    st = st.replace(kfs=st.kfs.replace(rgb=st.kfs.rgb.at[0].set(jnp.asarray(grey))))
    st, _ = map_step(st, 40, CAM, cfg)
    out = render_view(st.gmap, jnp.eye(4), CAM)
    err = np.abs(np.asarray(out.color)[8:-8, 8:-8] - 0.3).mean()  # interior, away from the borders
    if project:
        assert err < 0.05, err
    else:
        assert err > 0.1, err  # stuck bright


def test_dssim_loss_is_the_evaluation_ssim():
    """The mapping loss's fast SSIM (banded matrix blur) equals the evaluation SSIM
    (skimage's definition), and its gradient matches finite differences."""
    import jax

    from udgs_jax.eval import ssim
    from udgs_jax.slam.losses import dssim, ssim_map

    a = jax.random.uniform(jax.random.PRNGKey(0), (30, 40, 3))
    b = jnp.clip(a + 0.1 * jax.random.normal(jax.random.PRNGKey(1), (30, 40, 3)), 0, 1)
    np.testing.assert_allclose(ssim_map(a, b), ssim(a, b, return_map=True), atol=1e-5)
    valid = jnp.ones((30, 40), bool)
    np.testing.assert_allclose(1.0 - dssim(a, b, valid), ssim(a, b), atol=1e-5)
    d = jax.random.normal(jax.random.PRNGKey(2), a.shape)
    g = jax.grad(lambda x: dssim(x, b, valid))(a)
    eps = 1e-2
    fd = (dssim(a + eps * d, b, valid) - dssim(a - eps * d, b, valid)) / (2 * eps)
    np.testing.assert_allclose(jnp.sum(g * d), fd, rtol=2e-2)


@pytest.mark.parametrize("lr_exposure", [0.01, 0.0])
def test_tracked_exposure_absorbs_map_colour_error(lr_exposure):
    """The images have one and the same exposure, but the map's colours are off (as a map
    still being fitted is): tracking's affine exposure then explains the colour error
    instead, keyframes inherit it and mapping fits colours under it, so the colours drift
    with every keyframe (measured on TUM: 2.3 dB on fr1_xyz). With the exposure fixed
    (track_lr_exposure 0, the default) nothing can absorb it."""
    from test_slam import CAM as ROOM, _scene, synthetic_frames

    from udgs_jax import gaussians as G
    from udgs_jax.slam import track_step
    from udgs_jax.slam.state import FrameData

    sc = _scene(0)
    n = len(sc["means"])
    g = G.empty_map(n)
    d = G.to_numpy(g)
    d["active"][:] = True
    d["means"][:] = sc["means"]
    d["log_scales"][:] = np.log(sc["scales"])
    d["colors"][:] = np.clip(sc["colors"] * 0.85 + 0.1, 0, 1)  # the map's colours: off by a gain and an offset
    d["opacity_logits"][:] = np.log(0.99 / 0.01)
    fr = synthetic_frames(2)[1]
    # Adam's exposure learning rate is the mechanism under test (GN's is track_gn_exposure)
    cfg = SlamConfig(progress=False, depth_filter=False, track_method="adam", track_iters=60,
                     track_lr_exposure=lr_exposure, lambda_color=0.9)
    st = init_state(ROOM, cfg, np.linalg.inv(fr.pose_c2w))
    st = st.replace(gmap=G.from_numpy(d))
    fd = FrameData(rgb=jnp.asarray(fr.rgb, jnp.float32) / 255.0, depth=jnp.asarray(fr.depth),
                   depth_valid=jnp.asarray(fr.depth > 0), rgb_valid=jnp.ones(fr.depth.shape, bool))
    st2, info = track_step(st, fd, ROOM, cfg)
    a, b = np.asarray(st2.exposure)
    if lr_exposure > 0:
        assert abs(a) > 0.03 or abs(b) > 0.03, (a, b)  # a non-zero exposure where there is none
    else:
        assert a == 0.0 and b == 0.0
