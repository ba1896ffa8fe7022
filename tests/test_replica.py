"""The Replica reader on a fixture the test writes in Replica's layout (TUM fr1_xyz frames,
their depth re-encoded at Replica's 6553.5 units per metre, their ground-truth poses as
traj.txt rows), the default Replica camera, name resolution and malformed inputs."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from udgs_jax.data import open_dataset
from udgs_jax.data.dataset import dataset_kind
from udgs_jax.data.replica import (
    REPLICA_CAMERA,
    REPLICA_DEPTH_SCALE,
    ReplicaSequence,
    read_replica_trajectory,
    resolve_replica,
    write_replica_trajectory,
)
from udgs_jax.data.tum import DataError, TumSequence, open_sequence

N = 5


def write_replica(folder, rgbs, depths_m, poses_c2w):
    """Write frames in Replica's layout: results/frame%06d.jpg, results/depth%06d.png
    (uint16, 6553.5 per metre), traj.txt (16 numbers a line)."""
    res = folder / "results"
    res.mkdir(parents=True)
    for i, (rgb, d) in enumerate(zip(rgbs, depths_m)):
        cv2.imwrite(str(res / f"frame{i:06d}.jpg"), rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(res / f"depth{i:06d}.png"), np.round(d * REPLICA_DEPTH_SCALE).clip(0, 65535).astype(np.uint16))
    write_replica_trajectory(folder / "traj.txt", poses_c2w)


@pytest.fixture(scope="module")
def scene(shared_dir, tmp_path_factory):
    try:
        seq = open_sequence("fr1_xyz", shared_dir / "data" / "tum", scale=0.25, max_frames=N)
    except DataError as e:
        pytest.skip(f"TUM data not available: {e}")
    frames = [seq[i] for i in range(N)]
    folder = tmp_path_factory.mktemp("replica") / "room9"
    write_replica(folder, [f.rgb for f in frames], [f.depth for f in frames], np.stack([f.pose_c2w for f in frames]))
    return folder, seq, frames


def test_round_trip(scene):
    folder, seq, frames = scene
    r = ReplicaSequence(folder, camera=seq.camera)
    assert len(r) == N and r.name == "room9" and r.camera == seq.camera
    for i in (0, 3):
        f = r[i]
        # Poses round trip exactly (full precision in traj.txt) ...
        np.testing.assert_array_equal(f.pose_c2w, frames[i].pose_c2w)
        # ... and depth to the PNG's resolution at 6553.5 units per metre.
        assert f.depth.dtype == np.float32 and f.depth.shape == (120, 160)
        np.testing.assert_allclose(f.depth, frames[i].depth, atol=0.5 / REPLICA_DEPTH_SCALE + 1e-6)
        assert np.abs(f.rgb.astype(float) - frames[i].rgb).mean() < 4  # JPEG
        assert f.rgb_path.name == f"frame{i:06d}.jpg" and f.valid_mask.all()
    np.testing.assert_allclose(r.timestamps, np.arange(N) / 30.0)
    assert len(r.gt_trajectory) == N
    np.testing.assert_array_equal(r.gt_trajectory.poses_c2w[2], frames[2].pose_c2w)
    s = ReplicaSequence(folder, camera=seq.camera, stride=2, max_frames=2, scale=0.5)
    assert len(s) == 2 and s[1].rgb.shape == (60, 80, 3) and s[1].depth.shape == (60, 80)
    np.testing.assert_array_equal(s[1].pose_c2w, frames[2].pose_c2w)
    assert s.camera == seq.camera.resized(80, 60)


def test_default_camera_and_names(tmp_path, monkeypatch):
    """Replica's own 1200x680 camera; short names found under <data>/Replica/."""
    rng = np.random.default_rng(0)
    rgb = [rng.integers(0, 255, (680, 1200, 3), dtype=np.uint8) for _ in range(2)]
    depth = [np.full((680, 1200), 2.5, np.float32), np.full((680, 1200), 9.0, np.float32)]
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, :3, 3] = [0.1, -0.2, 0.3]
    write_replica(tmp_path / "Replica" / "office3", rgb, depth, poses)
    assert REPLICA_CAMERA == (r := open_dataset("office3", tmp_path)).camera
    assert isinstance(r, ReplicaSequence) and dataset_kind("office3", tmp_path) == "replica"
    assert r.camera.fx == 600 and r.camera.cx == 599.5 and r.camera.cy == 339.5
    assert float(r[1].depth[100, 100]) == pytest.approx(9.0, abs=1e-4)
    small = ReplicaSequence(tmp_path / "Replica" / "office3", scale=0.25)
    assert (small.camera.width, small.camera.height) == (300, 170) and small[0].rgb.shape == (170, 300, 3)
    monkeypatch.delenv("UDGS_DATA", raising=False)
    with pytest.raises(DataError, match=r"Replica scene 'room1' not found in: .*experiments\.download --dataset replica"):
        resolve_replica("room1", tmp_path / "nowhere")


def test_open_dataset_picks_by_layout(scene, shared_dir):
    folder, seq, _ = scene
    assert isinstance(open_dataset(folder, camera=seq.camera), ReplicaSequence)
    tum = open_dataset("fr1_xyz", shared_dir / "data" / "tum", max_frames=2)
    assert isinstance(tum, TumSequence)
    with pytest.raises(DataError, match="'no_such_thing'.* not found in: .*nor is it a Replica scene"):
        open_dataset("no_such_thing")


def test_malformed_inputs(scene, tmp_path):
    folder, seq, _ = scene
    bad = tmp_path / "bad"
    (bad / "results").mkdir(parents=True)
    for f in (folder / "results").iterdir():
        (bad / "results" / f.name).write_bytes(f.read_bytes())
    lines = (folder / "traj.txt").read_text().splitlines()
    # A row with 15 numbers.
    (bad / "traj.txt").write_text("\n".join(lines[:2] + [" ".join(lines[2].split()[:15])] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=r"bad/traj\.txt:3: expected 16 numbers .* found 15"):
        ReplicaSequence(bad, camera=seq.camera)
    # A column-major (transposed) matrix: its translation sits in the last row.
    T = np.asarray(read_replica_trajectory(folder / "traj.txt"))
    T[1] = T[1].T
    write_replica_trajectory(bad / "traj.txt", T)
    with pytest.raises(DataError, match=r"traj\.txt:2: last row is .* expected \[0, 0, 0, 1\]"):
        ReplicaSequence(bad, camera=seq.camera)
    (bad / "traj.txt").write_text("\n".join(lines[:3]) + "\n")
    with pytest.raises(DataError, match=r"traj\.txt: 3 poses for 5 frames"):
        ReplicaSequence(bad, camera=seq.camera)
    (bad / "traj.txt").write_text("\n".join(lines) + "\n")
    (bad / "results" / "depth000002.png").unlink()
    with pytest.raises(DataError, match=r"no depth000002\.png for frame000002\.jpg"):
        ReplicaSequence(bad, camera=seq.camera)
    with pytest.raises(DataError, match="Replica scene folder not found"):
        ReplicaSequence(tmp_path / "nope")


def test_download_unpacks_the_archive_layout(tmp_path, scene):
    """experiments.download --dataset replica, past the network: an archive already there
    (a small zip in the NICE-SLAM layout, Replica/<scene>/...) is unpacked and checked."""
    import zipfile

    from experiments.download import download_replica, main
    from udgs_jax.data.replica import REPLICA_SCENES

    folder, seq, _ = scene
    data = tmp_path / "data"
    data.mkdir()
    with zipfile.ZipFile(data / "Replica.zip", "w") as z:
        for s in REPLICA_SCENES:
            z.write(folder / "traj.txt", f"Replica/{s}/traj.txt")
            for name in ("frame000000.jpg", "frame000001.jpg", "depth000000.png", "depth000001.png"):
                z.write(folder / "results" / name, f"Replica/{s}/results/{name}")
    out = download_replica(data)
    assert out == data / "Replica" and not (data / "Replica.zip").exists()
    r = open_dataset("office2", data, camera=seq.camera)
    assert isinstance(r, ReplicaSequence) and len(r) == 2
    assert main(["--dataset", "replica", "--data", str(data)]) == 0  # already there: nothing fetched
    with zipfile.ZipFile(data / "Replica.zip", "w") as z:
        z.writestr("../evil.txt", "x")
    import shutil

    shutil.rmtree(data / "Replica")
    with pytest.raises(SystemExit, match="would unpack outside"):
        download_replica(data)
