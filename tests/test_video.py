"""Own RGB data: the video / image-folder readers, calibration files, network intrinsics, and
experiments.video end to end on a video written from TUM fr1_xyz frames (ATE against the
TUM ground truth the frames came from)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from udgs_jax.data import open_dataset
from udgs_jax.data.trajectory import Trajectory, read_tum_trajectory
from udgs_jax.data.tum import DataError, open_sequence
from udgs_jax.data.video import (
    ImageFolderSequence,
    VideoSequence,
    fov_intrinsics,
    open_rgb,
    read_calibration,
    target_size,
)
from udgs_jax.geometry import Camera

DEFAULT = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "default.yaml"
N_VIDEO = 20


@pytest.fixture(scope="module")
def clip(shared_dir, tmp_path_factory):
    """fr1_xyz's first 20 frames (undistorted by the TUM reader, 160x120) as an MJPG .avi
    and as a folder of PNGs named by their TUM timestamps; the calibration as an OpenCV
    FileStorage YAML made for 640x480 (the reader rescales it)."""
    try:
        seq = open_sequence("fr1_xyz", shared_dir / "data" / "tum", scale=0.25, max_frames=N_VIDEO)
    except DataError as e:
        pytest.skip(f"TUM data not available: {e}")
    d = tmp_path_factory.mktemp("clip")
    frames = [seq[i] for i in range(len(seq))]
    w = cv2.VideoWriter(str(d / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    assert w.isOpened(), "OpenCV cannot write MJPG"
    for f in frames:
        w.write(f.rgb[..., ::-1])
    w.release()
    (d / "imgs").mkdir()
    for f in frames[:8]:
        cv2.imwrite(str(d / "imgs" / f"{f.timestamp:.6f}.png"), f.rgb[..., ::-1])
    cam640 = seq.camera.resized(640, 480)
    fs = cv2.FileStorage(str(d / "calib.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", cam640.K)
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    return {"dir": d, "seq": seq, "frames": frames}


def _close(a: Camera, b: Camera, tol=1e-6):
    return (a.width, a.height) == (b.width, b.height) and np.allclose([a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], atol=tol)


def test_video_reader(clip):
    seq, d = clip["seq"], clip["dir"]
    v = VideoSequence(d / "clip.avi", read_calibration(d / "calib.yaml"))
    assert len(v) == N_VIDEO and v.fps == pytest.approx(30.0)
    assert _close(v.camera, seq.camera)
    np.testing.assert_allclose(v.timestamps, np.arange(N_VIDEO) / 30.0)
    f = v[3]
    assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
    assert f.depth is None and f.pose_c2w is None and v.gt_trajectory is None and f.valid_mask.all()
    # MJPG is lossy, but close to the source frame.
    assert np.abs(f.rgb.astype(float) - clip["frames"][3].rgb).mean() < 8
    # Random access (behind the decoder position reopens) gives the same pixels.
    a, b, c = v[12].rgb, v[7].rgb, v[12].rgb
    assert np.array_equal(a, c) and not np.array_equal(a, b)
    assert np.array_equal(v[-1].rgb, v[N_VIDEO - 1].rgb)
    with pytest.raises(IndexError):
        v[N_VIDEO]
    s = VideoSequence(d / "clip.avi", seq.camera, stride=3, max_frames=4, resize=80)
    assert len(s) == 4 and s.source_index(3) == 9 and s[3].rgb.shape == (60, 80, 3)
    assert _close(s.camera, seq.camera.resized(80, 60))
    assert s.timestamps[1] == pytest.approx(3 / 30.0)


def test_image_folder_reader(clip, tmp_path):
    d, frames = clip["dir"], clip["frames"]
    r = open_rgb(d / "imgs", clip["seq"].camera, scale=0.5)
    assert isinstance(r, ImageFolderSequence) and len(r) == 8
    # Numeric names are the timestamps, in numeric order.
    np.testing.assert_allclose(r.timestamps, [f.timestamp for f in frames[:8]])
    assert r[2].rgb.shape == (60, 80, 3) and r[2].rgb_path.name == f"{frames[2].timestamp:.6f}.png"
    # Natural order and i / fps for non-numeric names; a 'timestamp filename' list.
    nat = tmp_path / "nat"
    nat.mkdir()
    for i in (10, 2, 1):
        cv2.imwrite(str(nat / f"img{i}.png"), frames[i].rgb[..., ::-1])
    r = ImageFolderSequence(nat, clip["seq"].camera, fps=10)
    assert [f.rgb_path.name for f in r] == ["img1.png", "img2.png", "img10.png"]
    np.testing.assert_allclose(r.timestamps, [0.0, 0.1, 0.2])
    (tmp_path / "list.txt").write_text("# t file\n5.0 nat/img10.png\n6.5 nat/img1.png\n")
    r = ImageFolderSequence(nat, clip["seq"].camera, timestamps=tmp_path / "list.txt")
    assert [f.rgb_path.name for f in r] == ["img10.png", "img1.png"] and list(r.timestamps) == [5.0, 6.5]
    # Errors name the file.
    cv2.imwrite(str(nat / "img11.png"), np.zeros((50, 70, 3), np.uint8))
    r = ImageFolderSequence(nat, clip["seq"].camera)
    with pytest.raises(DataError, match=r"img11\.png: image size 70x50 differs"):
        r[3]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="empty: no image files"):
        open_rgb(tmp_path / "empty", clip["seq"].camera)
    (tmp_path / "ts.txt").write_text("1.0\n2.0\n")
    with pytest.raises(DataError, match=r"ts\.txt: 2 timestamps for 4 images"):
        ImageFolderSequence(nat, clip["seq"].camera, timestamps=tmp_path / "ts.txt")


def test_unreadable_inputs(tmp_path):
    cam = Camera(100, 100, 79.5, 59.5, 160, 120)
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 50)
    with pytest.raises(DataError, match=r"junk\.mp4: OpenCV cannot open"):
        VideoSequence(junk, cam)
    with pytest.raises(DataError, match="video file not found"):
        VideoSequence(tmp_path / "missing.avi", cam)
    with pytest.raises(DataError, match="no such video file or image folder"):
        open_rgb(tmp_path / "missing.avi", cam)


OPENCV_10 = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 517.3, 0., 318.6, 0., 516.5, 255.3, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.2624, -0.9531, -0.0054, 0.0026, 1.1633 ]
"""

ROS_CALIBRATION = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [517.3, 0, 318.6, 0, 516.5, 255.3, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
"""

ROS2_CAMERA_INFO = """header:
  stamp: {sec: 0, nanosec: 0}
  frame_id: camera
height: 480
width: 640
distortion_model: plumb_bob
d: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
k: [517.3, 0.0, 318.6, 0.0, 516.5, 255.3, 0.0, 0.0, 1.0]
r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
"""


@pytest.mark.parametrize("text", [OPENCV_10, ROS_CALIBRATION, ROS2_CAMERA_INFO], ids=["opencv", "ros", "camera_info"])
def test_calibration_layouts(tmp_path, text):
    p = tmp_path / "cam.yaml"
    p.write_text(text)
    intr = read_calibration(p)
    assert _close(intr.camera, Camera(517.3, 516.5, 318.6, 255.3, 640, 480))
    np.testing.assert_allclose(intr.distortion, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
    assert not intr.guess and str(p) in intr.source


def test_calibration_errors_and_undistortion(tmp_path, clip):
    p = tmp_path / "bad.yaml"
    p.write_text("image_width: 640\nimage_height: 480\nfocal: 500\n")
    with pytest.raises(DataError, match=r"bad\.yaml: no camera matrix.*found keys: image_width, image_height, focal"):
        read_calibration(p)
    p.write_text("K: [1, 2, 3]\n")
    with pytest.raises(DataError, match=r"bad\.yaml: 'K' has 3 values, expected 9"):
        read_calibration(p)
    with pytest.raises(DataError, match="calibration file not found"):
        read_calibration(tmp_path / "none.yaml")
    # A calibration for another aspect ratio does not fit the 4:3 video.
    p.write_text("width: 1280\nheight: 720\nK: [900, 0, 639.5, 0, 900, 359.5, 0, 0, 1]\n")
    with pytest.raises(DataError, match=r"made for 1280x720 images but .*clip\.avi has 160x120"):
        VideoSequence(clip["dir"] / "clip.avi", read_calibration(p))
    # Nonzero distortion is undone; the border it leaves is masked.
    (tmp_path / "fr1.yaml").write_text(OPENCV_10)
    v = VideoSequence(clip["dir"] / "clip.avi", read_calibration(tmp_path / "fr1.yaml"), max_frames=2)
    assert _close(v.camera, Camera(517.3, 516.5, 318.6, 255.3, 640, 480).resized(160, 120))
    assert 0.8 < v.valid_mask.mean() < 1.0


def test_fov_guess_and_sizes():
    g = fov_intrinsics(90.0, 160, 120)
    assert g.guess and g.camera.fx == pytest.approx(80.0) and g.camera.cx == 79.5 and "guess" in g.source
    with pytest.raises(DataError):
        fov_intrinsics(0.0, 160, 120)
    assert target_size(1920, 1080, resize=320) == (320, 180)
    assert target_size(1920, 1080, resize=(640, 360)) == (640, 360)
    assert target_size(1920, 1080, scale=0.25) == (480, 270)
    assert target_size(640, 480) == (640, 480)


def _unidepth_v2_no_camera(path, net_h, net_w, K_net):
    """A stand-in UniDepth V2 export without a camera input: constant depth 2 m,
    confidence 0, constant predicted intrinsics ``K_net`` (at network resolution)."""
    from onnx import TensorProto, helper, save

    def const(name, a):
        a = np.asarray(a, np.float32)
        return helper.make_node("Constant", [], [name], value=helper.make_tensor(name + "_t", TensorProto.FLOAT, a.shape, a.ravel().tolist()))

    nodes = [const("zero", 0.0), const("two", [0.0, 0.0, 2.0]), const("intrinsics", np.asarray(K_net)[None])]
    nodes += [helper.make_node("Mul", ["rgbs", "zero"], ["z"]),
              helper.make_node("ReduceSum", ["z"], ["z1"], axes=[1], keepdims=1),
              helper.make_node("Add", ["z1", "z1"], ["confidence"])]
    nodes += [const("two_b", np.array([0.0, 0.0, 2.0]).reshape(1, 3, 1, 1)), helper.make_node("Add", ["z", "two_b"], ["pts_3d"])]
    vi = lambda n, s: helper.make_tensor_value_info(n, TensorProto.FLOAT, s)  # noqa: E731
    g = helper.make_graph(nodes, "unidepth_v2_nocam", [vi("rgbs", [1, 3, net_h, net_w])],
                          [vi("pts_3d", [1, 3, net_h, net_w]), vi("confidence", [1, 1, net_h, net_w]), vi("intrinsics", [1, 3, 3])])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 12)])
    m.ir_version = 8
    save(m, path)
    return path


def test_network_intrinsics(tmp_path):
    from experiments.video import network_intrinsics
    from udgs_jax.depth import Letterbox, UniDepthONNX

    K_net = np.array([[50.0, 0, 27.5], [0, 50.0, 20.5], [0, 0, 1]])
    src = UniDepthONNX(_unidepth_v2_no_camera(tmp_path / "u.onnx", 42, 56, K_net))
    rgb = np.full((100, 160, 3), 128, np.uint8)  # 16:10 into 4:3: letterboxed, 3 rows of padding
    intr = network_intrinsics(src, [rgb, rgb])
    assert (intr.camera.width, intr.camera.height) == (160, 100) and "predicted by" in intr.source
    back = Letterbox(160, 100, 56, 42).camera(intr.camera)  # the network's view of the camera found
    np.testing.assert_allclose(back.K, K_net, atol=1e-9)

    class NoK:
        name = "fastdepth[nyu]"

    with pytest.raises(DataError, match="predicts no intrinsics"):
        network_intrinsics(NoK(), [rgb])


def test_video_cli_end_to_end(clip, tmp_path, monkeypatch, shared_dir):
    """experiments.video on the TUM-made video, with the TUM depth of each frame (found by
    its index, i.e. the timestamp it had) as the depth: ATE against TUM's ground truth."""
    from experiments.video import main
    from udgs_jax.eval import ate

    monkeypatch.setenv("UDGS_LPIPS_DOWNLOAD", "0")
    seq, d = clip["seq"], clip["dir"]
    n = 10
    tum_ts = seq.timestamps[:n]
    depth_of = {i: clip["frames"][i].depth for i in range(n)}
    rc = main([str(d / "clip.avi"), "--calib", str(d / "calib.yaml"), "--out", str(tmp_path), "--max-frames", str(n),
               "--resize", "160x120", "--no-progress", "--config", str(DEFAULT),
               "--set", "track_iters=20", "init_iters=30", "map_iters_kf=5", "final_refine_iters=0",
               "insert_cell_max=2", "insert_cell_min=1", "capacity=8192"],
              depth_fn=lambda fr: depth_of[fr.index])
    assert rc == 0
    for f in ("trajectory.txt", "keyframes.txt", "map.ply", "metrics.json", "render_metrics.json"):
        assert (tmp_path / f).is_file(), f
    assert list(tmp_path.glob("render_*.png")), "no render written"
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["frames"] == n and m["intrinsics"]["source"].startswith("calibration") and not m["intrinsics_guess"]
    assert "ate_sim3_all_cm" not in m  # no ground truth in a video
    assert m["psnr"] is not None and m["psnr"] > 12  # a render of the map, not noise (15.4 dB measured)
    assert m["render_rolling_shutter"] == 0.0  # a video of an unknown camera: a global shutter
    est = read_tum_trajectory(tmp_path / "trajectory.txt")
    np.testing.assert_allclose(est.timestamps, np.arange(n) / 30.0, atol=1e-6)
    # The video's frame i is TUM frame i: put the TUM timestamps back and compare.
    r = ate(Trajectory(tum_ts, est.poses_c2w), seq.gt_trajectory, align="se3", max_diff=0.02)
    print(f"video end to end: ATE SE(3) {100 * r.rmse:.2f} cm over {r.num_pairs} frames")
    assert r.num_pairs == n and r.rmse < 0.02, r.rmse


def test_fastdepth_on_video_frame(clip, shared_dir):
    """The default network runs on a video frame (monocular path of experiments.video)."""
    from udgs_jax.depth import make_depth_source
    from udgs_jax.depth.networks import default_fastdepth_path

    if not default_fastdepth_path().is_file():
        pytest.skip("FastDepth model not in shared/models")
    v = open_dataset(clip["dir"] / "clip.avi", intrinsics=fov_intrinsics(60, 160, 120), max_frames=1)
    pred = make_depth_source("fastdepth").predict_frame(v[0])
    assert pred.depth.shape == (120, 160) and np.isfinite(pred.depth).all() and pred.depth.max() > 0.3
