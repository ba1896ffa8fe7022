"""IQR outlier filter: planted heavy-tailed outliers at depth edges are removed, and the
selection-based filter gives exactly the mask of the nanquantile (sort) reference."""
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from udgs_jax.depth.iqr import iqr_filter, iqr_filter_reference

TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum"


def _scene(seed=0, h=96, w=128):
    """A wall ramping from 2 to 4 m, a box at 1.5 m; heavy right-tailed outliers on the
    box edges (as monocular networks produce at depth discontinuities)."""
    rng = np.random.default_rng(seed)
    d = np.linspace(2.0, 4.0, h)[:, None] + 0.02 * rng.standard_normal((h, w))
    y0, y1, x0, x1 = 30, 70, 40, 100
    d[y0:y1, x0:x1] = 1.5 + 0.01 * rng.standard_normal((y1 - y0, x1 - x0))
    edge = np.zeros((h, w), bool)
    edge[y0 - 2 : y0 + 2, x0:x1] = edge[y1 - 2 : y1 + 2, x0:x1] = True
    edge[y0:y1, x0 - 2 : x0 + 2] = edge[y0:y1, x1 - 2 : x1 + 2] = True
    planted = edge & (rng.random((h, w)) < 0.5)
    # Pareto tail starting well beyond the farthest wall point.
    d[planted] = 8.0 + 5.0 * rng.pareto(1.5, planted.sum())
    return d.astype(np.float32), planted


def test_global_removes_planted_outliers_keeps_rest():
    d, planted = _scene()
    keep = np.asarray(iqr_filter(d, mode="global", k=1.5))
    assert keep.dtype == bool and keep.shape == d.shape
    assert keep[planted].mean() == 0.0
    assert keep[~planted].mean() > 0.99


def test_local_removes_outliers_that_global_keeps():
    """An outlier at the background's depth on the box is only a local outlier."""
    d, _ = _scene(1)
    rng = np.random.default_rng(2)
    inside = np.zeros(d.shape, bool)
    inside[32:64, 48:96] = rng.random((32, 48)) < 0.03  # tiles wholly on the box
    d[inside] = 2.5 + 0.5 * rng.random(inside.sum())
    g = np.asarray(iqr_filter(d, mode="global", k=1.5))
    loc = np.asarray(iqr_filter(d, mode="local", k=1.5, patch=16, min_count=32))
    assert g[inside].mean() > 0.9  # global fences span box and background
    assert loc[inside].mean() < 0.05
    clean = ~inside & (d < 4.0)
    assert loc[clean].mean() > 0.95


def test_matches_numpy_fences():
    rng = np.random.default_rng(3)
    d = rng.lognormal(0.5, 0.4, (40, 50)).astype(np.float32)
    valid = rng.random(d.shape) > 0.2
    for k in (0.0, 1.0, 1.5):
        x = np.where(valid, d, np.nan).astype(np.float64)
        q1, q3 = np.nanquantile(x, [0.25, 0.75])
        ref = valid & (d >= q1 - k * (q3 - q1)) & (d <= q3 + k * (q3 - q1))
        got = np.asarray(iqr_filter(d, jnp.asarray(valid), k, mode="global"))
        # float32 vs float64 quantiles may differ for values exactly at a fence
        assert (got != ref).sum() <= 2
    # k = 0 keeps the interquartile half
    half = np.asarray(iqr_filter(d, jnp.asarray(valid), 0.0, mode="global"))
    assert abs(half.sum() / valid.sum() - 0.5) < 0.02


def test_invalid_pixels_stay_invalid_and_do_not_count():
    d, planted = _scene()
    d = d.copy()
    d[0, :10] = 0.0
    d[1, :10] = np.nan
    valid = np.ones(d.shape, bool)
    valid[:, :5] = False
    keep = np.asarray(iqr_filter(d, valid))
    assert not keep[:, :5].any() and not keep[0, :10].any() and not keep[1, :10].any()
    # a huge number of invalid "outliers" does not shift the statistics
    d2 = d.copy()
    d2[:, :5] = 1e6
    assert np.array_equal(np.asarray(iqr_filter(d2, valid)), keep)


def test_local_mode_odd_shapes_and_sparse_tiles():
    rng = np.random.default_rng(4)
    d = (2.0 + 0.05 * rng.standard_normal((50, 70))).astype(np.float32)
    valid = np.ones(d.shape, bool)
    valid[:32, :32] = rng.random((32, 32)) < 0.02  # sparse tile -> falls back to global
    d[5, 5] = 50.0
    valid[5, 5] = True
    keep = np.asarray(iqr_filter(d, valid, mode="local", patch=32, min_count=64))
    assert keep.shape == (50, 70)
    assert not keep[5, 5]
    assert keep[valid].mean() > 0.95


def test_jit_and_traced_k():
    d, planted = _scene()
    f = jax.jit(lambda d, k: iqr_filter(d, None, k, mode="local"))
    a = np.asarray(f(d, 1.5))
    b = np.asarray(f(d, 0.0))
    assert b.sum() < a.sum()
    assert np.array_equal(a, np.asarray(iqr_filter(d, k=1.5, mode="local")))


def test_bad_mode_and_shape():
    with pytest.raises(ValueError, match="mode"):
        iqr_filter(jnp.ones((8, 8)), mode="tiles")
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        iqr_filter(jnp.ones((8, 8, 1)))


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    k=st.sampled_from([0.0, 0.5, 1.5, 3.0]),
    mode=st.sampled_from(["global", "local"]),
)
def test_property_subset_and_monotone_in_k(seed, k, mode):
    rng = np.random.default_rng(seed)
    d = rng.lognormal(0.0, 0.5, (24, 40)).astype(np.float32)
    valid = rng.random(d.shape) > 0.1
    keep = np.asarray(iqr_filter(d, valid, k, mode=mode, patch=8, min_count=16))
    wider = np.asarray(iqr_filter(d, valid, k + 1.0, mode=mode, patch=8, min_count=16))
    assert not (keep & ~valid).any()
    assert not (keep & ~wider).any()  # a larger k never removes more


# --------------------------------------------------------------------------------------
# the selection-based filter against the nanquantile reference, mask for mask


def _same_mask(d, valid=None, **kw):
    got = np.asarray(iqr_filter(d, valid, **kw))
    ref = np.asarray(iqr_filter_reference(d, valid, **kw))
    assert got.shape == ref.shape and got.dtype == ref.dtype == bool
    diff = np.argwhere(got != ref)
    assert diff.size == 0, f"{len(diff)} pixels differ ({kw}), first at {diff[:3].tolist()}"
    return got


def _tum_depth_frames(per_sequence=3):
    seqs = sorted(p for p in TUM.glob("rgbd_dataset_*") if (p / "depth").is_dir())
    frames = []
    for seq in seqs:
        files = sorted((seq / "depth").glob("*.png"))
        for f in files[:: max(1, len(files) // per_sequence)][:per_sequence]:
            frames.append((f"{seq.name}/{f.name}", cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000))
    return frames


@pytest.mark.skipif(not TUM.is_dir(), reason="TUM sequences not in ../shared/data/tum")
def test_selection_matches_reference_on_tum_depth():
    """Real sensor depth (holes = 0, quantised values with many ties) at 640x480 and the
    SLAM's 320x240, in both modes, plain and log space, several k and patch sizes."""
    frames = _tum_depth_frames()
    assert frames
    for name, d in frames:
        small = cv2.resize(d, (320, 240), interpolation=cv2.INTER_NEAREST)
        for img in (d, small):
            for kw in (dict(mode="local"), dict(mode="global"), dict(mode="local", k=0.0, patch=16),
                       dict(mode="local", k=3.0, log_space=True), dict(mode="global", k=0.5, log_space=True)):
                keep = _same_mask(img, None, **kw)
                assert keep.sum() > 0.3 * (img > 0).sum(), name


def test_selection_matches_reference_random_patterns():
    rng = np.random.default_rng(11)
    h, w = 60, 90  # partial patches for 32 and 16
    base = rng.lognormal(0.7, 0.5, (h, w)).astype(np.float32)
    cases = {}
    d = base.copy()
    d[rng.random((h, w)) < 0.2] = np.nan
    d[rng.random((h, w)) < 0.05] = np.inf
    d[rng.random((h, w)) < 0.05] = -1.0
    d[rng.random((h, w)) < 0.05] = 0.0
    cases["nan/inf/neg/zero"] = (d, None)
    cases["valid mask"] = (base, rng.random((h, w)) < 0.6)
    cases["ties"] = (np.round(base * 4) / 4, None)  # few distinct values
    holes = base.copy()
    holes[:32, :40] = 0.0  # whole patches empty
    holes[40:, 60:][rng.random((20, 30)) < 0.97] = 0.0  # nearly empty ones
    cases["empty and sparse patches"] = (holes, None)
    cases["constant"] = (np.full((h, w), 2.5, np.float32), None)
    one = np.zeros((h, w), np.float32)
    one[7, 9] = 3.0
    cases["one valid pixel"] = (one, None)
    cases["none valid"] = (np.zeros((h, w), np.float32), None)
    for name, (d, valid) in cases.items():
        v = None if valid is None else jnp.asarray(valid)
        for kw in (dict(mode="local", patch=32), dict(mode="local", patch=16, min_count=4),
                   dict(mode="global", k=0.0), dict(mode="local", patch=8, min_count=0, log_space=True)):
            _same_mask(d, v, **kw)


def test_selection_float64_and_vmap():
    rng = np.random.default_rng(12)
    d = rng.lognormal(0.5, 0.4, (3, 40, 50))
    d[:, ::7, ::5] = np.nan
    with jax.enable_x64(True):
        for kw in (dict(mode="local", patch=16, min_count=16), dict(mode="global")):
            _same_mask(d[0], None, **kw)
    d32 = d.astype(np.float32)
    batched = jax.vmap(lambda x: iqr_filter(x, None, 1.5, mode="local", patch=16, min_count=16))(d32)
    for i in range(3):
        np.testing.assert_array_equal(np.asarray(batched[i]), np.asarray(
            iqr_filter_reference(d32[i], None, 1.5, mode="local", patch=16, min_count=16)))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    k=st.sampled_from([0.0, 0.5, 1.5, 3.0]),
    mode=st.sampled_from(["global", "local"]),
    invalid=st.sampled_from([0.0, 0.1, 0.5, 0.95]),
    distinct=st.sampled_from([0, 3, 50]),
)
def test_property_selection_equals_sort(seed, k, mode, invalid, distinct):
    """The invariant: selection and sort give the same order statistics, hence the same
    fences and the same mask, whatever the valid pattern and however many ties."""
    rng = np.random.default_rng(seed)
    d = rng.lognormal(0.0, 0.5, (24, 40)).astype(np.float32)
    if distinct:
        d = np.round(d * distinct) / distinct + 0.01
    valid = rng.random(d.shape) >= invalid
    _same_mask(d, jnp.asarray(valid), k=k, mode=mode, patch=8, min_count=16)
