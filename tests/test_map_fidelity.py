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
