"""TUM reader: real-data quirks, association, calibration, undistortion, errors."""
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from udgs_jax.data import (
    DataError,
    Trajectory,
    TumSequence,
    associate_nearest,
    calibration,
    read_file_list,
    read_tum_trajectory,
    resolve_sequence,
    sequence_family,
    write_tum_trajectory,
)
from udgs_jax.data.tum import SEQUENCES, resized_camera
from udgs_jax.geometry import pose_from_tum


@pytest.fixture(scope="module")
def tum(shared_dir):
    d = shared_dir / "data" / "tum"
    if not d.is_dir():
        pytest.skip(f"no shared TUM data at {d}")
    return d


def _make_seq(root: Path, n=4, with_gt=True, gt_offset=0.0, name="rgbd_dataset_freiburg3_fake"):
    """A tiny synthetic sequence in TUM layout (freiburg3: no distortion)."""
    seq = root / name
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_lines, depth_lines, gt_lines = ["# color images"], ["# depth"], ["#time, x, y, z, qx, qy, qz, qw"]
    for i in range(n):
        t = 100.0 + 0.033 * i
        img = np.full((480, 640, 3), 10 * i, np.uint8)
        img[..., 0] = 200  # cv2 writes BGR: this is blue, to check BGR->RGB
        cv2.imwrite(str(seq / f"rgb/{t:.6f}.png"), img)
        d = np.full((480, 640), 5000 * (1 + i), np.uint16)
        d[0, 0] = 0
        cv2.imwrite(str(seq / f"depth/{t + 0.004:.6f}.png"), d)
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
    for k in range(60):
        t = 100.0 + gt_offset + 0.01 * k
        gt_lines.append(f"{t:.4f} {k * 0.01} 0 0 0 0 0 1")
    (seq / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (seq / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if with_gt:
        (seq / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    return seq


def test_associate_nearest_tolerance():
    ref = np.array([0.0, 1.0, 2.0, 3.0])
    q = np.array([0.009, 1.5 + 1e-9, 2.05, -0.5, 2.99])
    idx = associate_nearest(q, ref, 0.02)
    assert idx.tolist() == [0, -1, -1, -1, 3]
    # unsorted reference: indices refer to the original order
    idx = associate_nearest(np.array([1.01, 0.0]), np.array([3.0, 1.0, 0.0]), 0.02)
    assert idx.tolist() == [1, 2]


def test_family_and_calibration():
    assert sequence_family("rgbd_dataset_freiburg1_desk") == "freiburg1"
    assert sequence_family("fr2_xyz") == "freiburg2"
    cam, dist = calibration("rgbd_dataset_freiburg3_teddy")
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (535.4, 539.2, 320.1, 247.6)
    assert np.all(dist == 0)
    cam, dist = calibration("freiburg1")
    assert cam.fx == pytest.approx(517.306408) and dist[0] == pytest.approx(0.262383)
    with pytest.raises(DataError, match="camera"):
        sequence_family("my_own_sequence")


def test_short_names_map_to_tum_archives():
    for short in ["fr1_desk", "fr2_xyz", "fr3_office", "fr3_teddy", "fr1_xyz", "fr1_rpy", "fr1_360", "fr2_desk"]:
        folder, url = SEQUENCES[short]
        assert url.endswith(folder + ".tgz") and folder.startswith("rgbd_dataset_freiburg")
    assert SEQUENCES["fr3_office"][0] == "rgbd_dataset_freiburg3_long_office_household"


def test_resized_camera_matches_cv2_resize():
    cam, _ = calibration("freiburg3")
    small = resized_camera(cam, 320, 240)
    # a checkerboard corner projected at full res lands where cv2.resize puts it
    img = np.zeros((480, 640), np.float32)
    img[:, 301:] = 1.0  # edge between columns 300 and 301 -> at x = 300.5
    r = cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA)
    # low-res edge is where r crosses 0.5 along a row
    row = r[100]
    j = np.argmax(row >= 0.5)
    x_edge = j - 1 + (0.5 - row[j - 1]) / (row[j] - row[j - 1]) + 0.5  # between centres
    u = 300.5
    u_small = (u - cam.cx) / cam.fx * small.fx + small.cx
    assert abs(x_edge - 0.5 - u_small) < 0.3


def test_real_teddy_quirks(tum):
    seq = TumSequence(tum / "rgbd_dataset_freiburg3_teddy")
    assert len(seq) == 200 and not seq.undistort
    # ground truth starts after the first frames: those have no pose
    assert seq[0].pose_c2w is None
    posed = [i for i in range(len(seq)) if seq.gt_pose(i) is not None]
    assert 150 < len(posed) < 200
    f = seq[posed[0]]
    assert f.pose_c2w.shape == (4, 4) and f.pose_c2w.dtype == np.float64
    assert np.allclose(f.pose_c2w[:3, :3] @ f.pose_c2w[:3, :3].T, np.eye(3), atol=1e-6)
    assert f.rgb.dtype == np.uint8 and f.rgb.shape == (480, 640, 3)
    assert f.depth.dtype == np.float32 and 0.3 < np.median(f.depth[f.depth > 0]) < 5.0
    assert abs(seq.gt_trajectory.timestamps[0] - 1341841873.4151) < 1e-6


def test_real_office_rewritten_header(tum):
    seq = TumSequence(tum / "rgbd_dataset_freiburg3_long_office_household")
    assert len(seq) == 16
    assert len(seq.gt_trajectory) > 8000
    t0, pose0 = seq.gt_trajectory.timestamps[0], seq.gt_trajectory.poses_c2w[0]
    assert t0 == pytest.approx(1341847980.7900)
    assert np.allclose(pose0, pose_from_tum(-0.6832, 2.6909, 1.7373, 0.0003, 0.8617, -0.5072, -0.0145), atol=1e-4)


def test_real_fr1_undistort_mask_and_scale(tum):
    seq = TumSequence(tum / "rgbd_dataset_freiburg1_xyz", stride=2, max_frames=5, scale=0.5)
    assert seq.undistort and len(seq) == 5
    f = seq[1]
    assert f.rgb.shape == (240, 320, 3) and f.depth.shape == (240, 320)
    assert f.camera.width == 320 and f.camera.fx == pytest.approx(517.306408 / 2)
    m = f.valid_mask
    assert m.shape == (240, 320) and 0.85 < m.mean() < 0.99
    assert m[120, 160] and not m[0, 0]  # border invalid, centre valid
    assert np.all(f.depth[~m] == 0)
    # the timestamps are every other of rgb.txt
    lst = read_file_list(tum / "rgbd_dataset_freiburg1_xyz" / "rgb.txt")
    assert f.timestamp == pytest.approx(lst[2][0])
    # undistortion is off on request and then the mask is all valid
    raw = TumSequence(tum / "rgbd_dataset_freiburg1_xyz", max_frames=1, undistort=False)
    assert raw[0].valid_mask.all()
    assert not np.array_equal(raw[0].rgb, TumSequence(tum / "rgbd_dataset_freiburg1_xyz", max_frames=1)[0].rgb)


def test_real_fr1_undistortion_straightens_lines():
    """Points on a straight 3D line, distorted with fr1 coefficients, come out collinear."""
    from udgs_jax.data.tum import Undistorter

    cam, dist = calibration("freiburg1")
    und = Undistorter.create(cam, dist)
    img = np.zeros((480, 640), np.uint8)
    # draw the distorted image of the pinhole line y = 30 px
    xs = np.linspace(20, 620, 300)
    pts = np.stack([xs, np.full_like(xs, 30.0)], -1)
    norm = cv2.undistortPoints(pts[:, None], cam.K, np.zeros(5))  # to normalised
    obj = np.concatenate([norm[:, 0], np.ones((len(xs), 1))], -1)
    proj, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), cam.K, dist)
    for p in proj[:, 0]:
        cv2.circle(img, (int(round(p[0])), int(round(p[1]))), 2, 255, -1)
    out = cv2.remap(img, und.map_x, und.map_y, cv2.INTER_LINEAR)

    def rows(im):
        return np.array([np.average(np.arange(480), weights=im[:, c].astype(float))
                         for c in range(20, 620, 20) if im[:, c].max() > 100])

    ys, ys_raw = rows(out), rows(img)
    assert len(ys) > 25 and np.max(np.abs(ys - 30.0)) < 0.8
    # the raw (distorted) image of the line is bent and shifted
    assert np.ptp(ys_raw) >= 2.5 and abs(ys_raw.mean() - 30.0) > 4


def test_synthetic_sequence_values(tmp_path):
    seq = TumSequence(_make_seq(tmp_path))
    f = seq[2]
    assert f.rgb[0, 0].tolist() == [20, 20, 200]  # RGB order: blue last
    assert f.depth[1, 1] == pytest.approx(3.0) and f.depth[0, 0] == 0
    assert f.pose_c2w[0, 3] == pytest.approx(0.07, abs=1e-9)  # gt at 100.07 nearest to 100.066
    assert [fr.index for fr in seq] == [0, 1, 2, 3]
    assert seq[-1].index == 3
    with pytest.raises(IndexError):
        seq[4]


def test_gt_outside_tolerance_is_none(tmp_path):
    # gt starts 0.05 s after the first frame: frames 0 and 1 have none
    seq = TumSequence(_make_seq(tmp_path, gt_offset=0.08))
    assert seq[0].pose_c2w is None and seq[1].pose_c2w is None and seq[3].pose_c2w is not None
    wide = TumSequence(seq.path, gt_tolerance=0.1)
    assert wide[0].pose_c2w is not None


def test_no_groundtruth_is_fine(tmp_path):
    seq = TumSequence(_make_seq(tmp_path, with_gt=False))
    assert seq.gt_trajectory is None and seq[0].pose_c2w is None


def test_error_list_names_absent_file(tmp_path):
    seq = _make_seq(tmp_path)
    with open(seq / "rgb.txt", "a") as f:
        f.write("200.000000 rgb/200.000000.png\n")
    with pytest.raises(DataError, match=r"rgb\.txt.*rgb/200\.000000\.png"):
        TumSequence(seq)


def test_error_corrupt_png(tmp_path):
    seq = _make_seq(tmp_path)
    bad = sorted((seq / "depth").iterdir())[1]
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    s = TumSequence(seq)
    s[0]
    with pytest.raises(DataError, match=rf"{bad.name}.*cannot decode"):
        s[1]


def test_error_wrong_size(tmp_path):
    seq = _make_seq(tmp_path)
    p = sorted((seq / "rgb").iterdir())[0]
    cv2.imwrite(str(p), np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(DataError, match=rf"{p.name}.*wrong image size 320x240"):
        TumSequence(seq)[0]


def test_error_depth_not_16bit(tmp_path):
    seq = _make_seq(tmp_path)
    p = sorted((seq / "depth").iterdir())[0]
    cv2.imwrite(str(p), np.zeros((480, 640), np.uint8))
    with pytest.raises(DataError, match="16-bit"):
        TumSequence(seq)[0]


def test_error_empty_association(tmp_path):
    seq = _make_seq(tmp_path)
    gt = (seq / "groundtruth.txt").read_text().replace("\n10", "\n90")
    (seq / "groundtruth.txt").write_text(gt)
    with pytest.raises(DataError, match="groundtruth.txt.*empty association"):
        TumSequence(seq)


def test_error_bad_list_line(tmp_path):
    seq = _make_seq(tmp_path)
    with open(seq / "rgb.txt", "a") as f:
        f.write("abc rgb/x.png\n")
    with pytest.raises(DataError, match=r"rgb\.txt:\d+: timestamp"):
        TumSequence(seq)


def test_resolve_sequence_search_order(tmp_path, monkeypatch, tum):
    monkeypatch.delenv("UDGS_DATA", raising=False)
    # falls back to shared data
    assert resolve_sequence("fr3_teddy").resolve() == (tum / "rgbd_dataset_freiburg3_teddy").resolve()
    # env var beats shared; --data beats env
    env_dir, cli_dir = tmp_path / "env", tmp_path / "cli"
    _make_seq(env_dir, n=1, name="rgbd_dataset_freiburg3_teddy")
    _make_seq(cli_dir, n=1, name="rgbd_dataset_freiburg3_teddy")
    monkeypatch.setenv("UDGS_DATA", str(env_dir))
    assert resolve_sequence("fr3_teddy") == env_dir / "rgbd_dataset_freiburg3_teddy"
    assert resolve_sequence("fr3_teddy", cli_dir) == cli_dir / "rgbd_dataset_freiburg3_teddy"
    with pytest.raises(DataError, match=r"experiments\.download --seq fr2_xyz"):
        resolve_sequence("fr2_xyz", cli_dir)


def test_trajectory_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(20, 4))
    poses = np.stack([pose_from_tum(*rng.normal(size=3), *qq) for qq in q])
    ts = 1341841873.0 + np.arange(20) * 0.0333
    write_tum_trajectory(tmp_path / "t.txt", Trajectory(ts, poses))
    back = read_tum_trajectory(tmp_path / "t.txt")
    assert np.allclose(back.timestamps, ts, atol=1e-6)
    assert np.allclose(back.poses_c2w, poses, atol=1e-8)


def test_trajectory_errors(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("# header\n1.0 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match=r"bad\.txt:2: expected 8 values"):
        read_tum_trajectory(p)
    with pytest.raises(ValueError, match="not found"):
        read_tum_trajectory(tmp_path / "missing.txt")


def test_prefix_without_groundtruth_is_not_an_error(tum):
    # fr3_teddy's first frames precede its ground truth; a short run there must still open
    seq = TumSequence(tum / "rgbd_dataset_freiburg3_teddy", max_frames=3)
    assert len(seq) == 3 and all(seq[i].pose_c2w is None for i in range(3))
