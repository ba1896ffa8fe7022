"""Trajectory metrics against evo, SSIM against scikit-image, PSNR, LPIPS plumbing."""
import numpy as np
import pytest

from udgs_jax.data import Trajectory, read_tum_trajectory, write_tum_trajectory
from udgs_jax.data.tum import DataError
from udgs_jax.eval import Lpips, associate_trajectories, ate, evaluate_trajectory, psnr, rpe, ssim, umeyama
from udgs_jax.geometry import quat_wxyz_to_rotmat_np


def _random_rotation(rng):
    return quat_wxyz_to_rotmat_np(rng.normal(size=4))


def _estimate_from(gt: Trajectory, rng, scale=0.7, noise=0.01, dt=0.003, stride=3):
    """gt subsampled, moved by a random Sim(3), noised and with shifted timestamps."""
    R, t = _random_rotation(rng), rng.normal(size=3)
    P = gt.poses_c2w[::stride].copy()
    P[:, :3, 3] += noise * rng.normal(size=(len(P), 3))
    if noise:
        dq = np.concatenate([np.ones((len(P), 1)), 0.5 * noise * rng.normal(size=(len(P), 3))], 1)
        P[:, :3, :3] = P[:, :3, :3] @ quat_wxyz_to_rotmat_np(dq)
    out = P.copy()
    out[:, :3, :3] = R @ P[:, :3, :3]
    out[:, :3, 3] = scale * P[:, :3, 3] @ R.T + t
    return Trajectory(gt.timestamps[::stride] + dt, out)


@pytest.fixture(scope="module")
def gt_traj(shared_dir):
    p = shared_dir / "data" / "tum" / "rgbd_dataset_freiburg3_teddy" / "groundtruth.txt"
    if not p.is_file():
        rng = np.random.default_rng(5)
        n = 300
        ts = 1000 + 0.01 * np.arange(n)
        P = np.tile(np.eye(4), (n, 1, 1))
        P[:, :3, 3] = np.cumsum(0.01 * rng.normal(size=(n, 3)), 0)
        return Trajectory(ts, P)
    g = read_tum_trajectory(p)
    return Trajectory(g.timestamps[:600], g.poses_c2w[:600])


def test_umeyama_recovers_sim3():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    R, t, s = _random_rotation(rng), rng.normal(size=3), 2.3
    y = s * x @ R.T + t
    al = umeyama(x, y, with_scale=True)
    assert np.allclose(al.R, R, atol=1e-10) and np.isclose(al.scale, s) and np.allclose(al.t, t)
    rigid = umeyama(x, x @ R.T + t)
    assert rigid.scale == 1.0 and np.allclose(rigid.R, R, atol=1e-10)
    with pytest.raises(ValueError, match="degenerate"):
        umeyama(np.zeros((5, 3)), np.zeros((5, 3)))


def test_ate_zero_for_transformed_copy(gt_traj):
    est = _estimate_from(gt_traj, np.random.default_rng(1), noise=0.0, dt=0.0)
    assert ate(est, gt_traj, "sim3").rmse < 1e-9
    assert ate(est, gt_traj, "se3").rmse > 1e-3  # scale 0.7 is not removable rigidly
    assert ate(est, gt_traj, "sim3").scale == pytest.approx(1 / 0.7)


def test_association_tolerance_and_error(gt_traj):
    est = _estimate_from(gt_traj, np.random.default_rng(2), dt=0.003)
    ie, ig = associate_trajectories(est, gt_traj, 0.01)
    assert len(ie) == len(est) and np.all(np.abs(est.timestamps[ie] - gt_traj.timestamps[ig]) <= 0.01)
    far = Trajectory(est.timestamps + 100.0, est.poses_c2w)
    with pytest.raises(DataError, match="no estimated pose"):
        ate(far, gt_traj)


def _evo():
    return pytest.importorskip("evo", reason="evo is not installed (pip install evo) - reference check skipped")


@pytest.mark.parametrize("with_scale", [False, True])
def test_ate_matches_evo(tmp_path, gt_traj, with_scale):
    _evo()
    from evo.core import metrics, sync
    from evo.tools import file_interface

    est = _estimate_from(gt_traj, np.random.default_rng(3), noise=0.02)
    write_tum_trajectory(tmp_path / "gt.txt", gt_traj)
    write_tum_trajectory(tmp_path / "est.txt", est)
    # our numbers come from the files, as evo's do
    ours = ate(read_tum_trajectory(tmp_path / "est.txt"), read_tum_trajectory(tmp_path / "gt.txt"), "sim3" if with_scale else "se3")

    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    e = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    ref, e = sync.associate_trajectories(ref, e, max_diff=0.01)
    e.align(ref, correct_scale=with_scale)  # evo_ape tum gt est -a [-s]
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    assert ours.num_pairs == ref.num_poses
    assert abs(ours.rmse - ape.get_statistic(metrics.StatisticsType.rmse)) < 1e-6
    assert abs(ours.max - ape.get_statistic(metrics.StatisticsType.max)) < 1e-6


def test_rpe_matches_evo(tmp_path, gt_traj):
    _evo()
    from evo.core import metrics, sync
    from evo.tools import file_interface

    est = _estimate_from(gt_traj, np.random.default_rng(4), scale=1.0, noise=0.01)
    write_tum_trajectory(tmp_path / "gt.txt", gt_traj)
    write_tum_trajectory(tmp_path / "est.txt", est)
    est_f, gt_f = read_tum_trajectory(tmp_path / "est.txt"), read_tum_trajectory(tmp_path / "gt.txt")
    ours = rpe(est_f, gt_f, delta=2)
    ours_all = rpe(est_f, gt_f, delta=2, all_pairs=True)
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    e = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    ref, e = sync.associate_trajectories(ref, e, max_diff=0.01)
    for rel, val in ((metrics.PoseRelation.translation_part, ours.trans_rmse), (metrics.PoseRelation.rotation_angle_deg, ours.rot_rmse)):
        m = metrics.RPE(rel, delta=2, delta_unit=metrics.Unit.frames, all_pairs=False)
        m.process_data((ref, e))
        assert abs(val - m.get_statistic(metrics.StatisticsType.rmse)) < 1e-6
    m = metrics.RPE(metrics.PoseRelation.translation_part, delta=2, delta_unit=metrics.Unit.frames, all_pairs=True)
    m.process_data((ref, e))
    assert abs(ours_all.trans_rmse - m.get_statistic(metrics.StatisticsType.rmse)) < 1e-6


def test_evaluate_trajectory_keys(gt_traj):
    est = _estimate_from(gt_traj, np.random.default_rng(6))
    out = evaluate_trajectory(est, gt_traj)
    assert {"ate_se3_rmse", "ate_sim3_rmse", "sim3_scale", "rpe_trans_rmse", "num_pairs"} <= set(out)
    assert out["ate_sim3_rmse"] < out["ate_se3_rmse"]


def test_psnr_values_and_mask():
    a = np.zeros((10, 10, 3), np.float32)
    b = a.copy()
    b[:5] = 0.1  # half the pixels off by 0.1
    assert float(psnr(b, a)) == pytest.approx(10 * np.log10(1 / 0.005), rel=1e-5)
    mask = np.zeros((10, 10), bool)
    mask[:5] = True
    assert float(psnr(b, a, mask)) == pytest.approx(20.0, rel=1e-5)
    assert np.isinf(float(psnr(b, a, ~mask)))
    assert float(psnr(b * 255, a * 255, data_range=255.0)) == pytest.approx(float(psnr(b, a)), rel=1e-5)


def _reference_ssim(a, b, data_range):
    skm = pytest.importorskip("skimage.metrics", reason="scikit-image is not installed")
    return skm.structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=data_range, channel_axis=-1
    )


def test_ssim_matches_skimage(shared_dir):
    rng = np.random.default_rng(7)
    import cv2

    p = shared_dir / "data" / "tum" / "rgbd_dataset_freiburg1_xyz" / "rgb" / "1305031102.175304.png"
    if p.is_file():
        img = cv2.imread(str(p))[..., ::-1][::2, ::2].astype(np.float64) / 255.0
    else:
        img = rng.random((120, 160, 3))
    noisy = np.clip(img + 0.05 * rng.standard_normal(img.shape), 0, 1)
    blurred = cv2.GaussianBlur(img, (7, 7), 2.0)
    for other in (noisy, blurred, img):
        ref = _reference_ssim(other, img, 1.0)
        assert abs(float(ssim(other, img)) - ref) < 2e-5
    assert float(ssim(img, img)) == pytest.approx(1.0, abs=1e-5)  # float32
    gray = img[..., 0]
    assert abs(float(ssim(gray * 255, noisy[..., 0] * 255, data_range=255.0)) - _reference_ssim(gray[..., None] * 255, noisy[..., :1] * 255, 255.0)) < 2e-5


def test_ssim_mask_selects_region():
    rng = np.random.default_rng(8)
    a = rng.random((64, 64, 3))
    b = a.copy()
    b[:, 32:] = rng.random((64, 32, 3))  # right half unrelated
    left = np.zeros((64, 64), bool)
    left[:, :20] = True
    assert float(ssim(b, a, left)) == pytest.approx(1.0, abs=1e-5)
    assert float(ssim(b, a)) < 0.8


@pytest.fixture
def no_lpips_weights(monkeypatch, tmp_path):
    """An empty weights cache, no $UDGS_LPIPS_WEIGHTS and no download allowed."""
    monkeypatch.setenv("UDGS_CACHE", str(tmp_path))
    monkeypatch.delenv("UDGS_LPIPS_WEIGHTS", raising=False)
    monkeypatch.setenv("UDGS_LPIPS_DOWNLOAD", "0")


def test_lpips_unavailable_without_weights(no_lpips_weights):
    m = Lpips()
    assert not m.available and "unavailable" in m.reason and "UDGS_LPIPS_DOWNLOAD" in m.reason
    assert m(np.zeros((32, 32, 3)), np.zeros((32, 32, 3))) is None


def test_lpips_plumbing_random_weights(no_lpips_weights):
    m = Lpips(allow_random_weights=True, seed=0)
    assert m.available and m.random_weights and "random weights" in m.reason
    rng = np.random.default_rng(9)
    a = rng.random((64, 64, 3)).astype(np.float32)
    b = np.clip(a + 0.3 * rng.standard_normal(a.shape), 0, 1).astype(np.float32)
    assert m(a, a) == pytest.approx(0.0, abs=1e-6)
    d1, d2 = m(a, b), m(a, np.clip(a + 0.05 * rng.standard_normal(a.shape), 0, 1).astype(np.float32))
    assert d1 > d2 > 0
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        m(a[..., 0], b[..., 0])
