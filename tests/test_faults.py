"""The fault table (experiments/results/reliability.md): for each fault, what the user sees
(a clear error naming the file and the problem, or a warning and a recorded state) and
that nothing written before is lost. Rows already covered elsewhere are cited there
(tests/test_data.py, test_slam.py, test_stream.py, test_checkpoint.py). Synthetic
sequences of tests/synthetic_tum.py (80x60)."""
from __future__ import annotations

import dataclasses
import errno
import json
import logging

import numpy as np
import pytest

from synthetic_tum import CFG, SCALE, open_synthetic, render_frames, write_sequence
from test_checkpoint import cli_env  # noqa: F401  (fixture)
from udgs_jax import slam
from udgs_jax.data.tum import DataError, TumSequence
from udgs_jax.slam.checkpoint import load_checkpoint

N = 6


@pytest.fixture(scope="module")
def rendered():
    return render_frames(N)


@pytest.fixture()
def seq_dir(rendered, tmp_path):
    return write_sequence(tmp_path / "data", rendered)


@pytest.fixture(scope="module")
def frames(rendered, tmp_path_factory):
    s = open_synthetic(write_sequence(tmp_path_factory.mktemp("faults"), rendered))
    return [s[i] for i in range(len(s))]


def _cli(seq_dir, cfg, out, *extra):
    return ["--seq", str(seq_dir), "--scale", str(SCALE), "--config", str(cfg), "--out", str(out), "--no-progress",
            *extra]


def test_truncated_png_mid_run_keeps_the_checkpoint(seq_dir, cli_env, tmp_path, capsys):  # noqa: F811
    """A PNG cut in half at frame 4: the run stops with an error naming the file; the
    checkpoint of frames 0-3 is intact and, once the file is restored, --resume finishes."""
    from experiments.tum import main

    png = sorted((seq_dir / "rgb").iterdir())[4]
    good = png.read_bytes()
    png.write_bytes(good[: len(good) // 2])
    out = tmp_path / "out"
    assert main(_cli(seq_dir, cli_env, out, "--checkpoint-every", "2")) == 1
    err = capsys.readouterr().err
    assert f"{png.name}: cannot decode image" in err and "--resume" in err
    assert load_checkpoint(out).n_frames == 4
    png.write_bytes(good)
    assert main(_cli(seq_dir, cli_env, out, "--checkpoint-every", "2", "--resume", str(out))) == 0
    assert json.loads((out / "metrics.json").read_text())["frames_posed"] == N


def test_missing_depth_file_is_named_at_open(seq_dir):
    """depth.txt names a file that is not there: refused when the sequence is opened (not
    hundreds of frames in). (rgb.txt: tests/test_data.py::test_error_list_names_absent_file.)"""
    p = sorted((seq_dir / "depth").iterdir())[3]
    p.unlink()
    with pytest.raises(DataError, match=rf"depth\.txt: names 'depth/{p.name}'.*not there"):
        TumSequence(seq_dir, scale=SCALE)


@pytest.mark.parametrize("kind", ["duplicated", "unsorted"])
def test_bad_timestamps_in_rgb_list(seq_dir, kind):
    lines = (seq_dir / "rgb.txt").read_text().splitlines()
    if kind == "duplicated":
        lines.insert(4, lines[3])
    else:
        lines[3], lines[4] = lines[4], lines[3]
    (seq_dir / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=rf"rgb\.txt: timestamps must increase; entry \d+ .*\({kind};"):
        TumSequence(seq_dir, scale=SCALE)


def test_all_zero_depth_mid_sequence_is_tracked_on_colour(frames, caplog):
    """Depth all zero at frame 3: a warning, the frame tracked on colour alone, never a
    keyframe. (NaN depth: an error naming the frame, tests/test_slam.py::
    test_nan_depth_names_frame; all-zero depth on the first frame: an error, same test.)"""
    ss = slam.start(frames[0].camera, CFG)
    with caplog.at_level(logging.WARNING):
        for i, f in enumerate(frames[:5]):
            ss, info = slam.step(ss, f, np.zeros_like(f.depth) if i == 3 else None)
    fi = ss.host.frame_info[3]
    assert not fi["has_depth"] and not fi["keyframe"] and fi["tracking"] == "ok"
    assert any("frame 3" in r.getMessage() and "valid depth" in r.getMessage() for r in caplog.records)
    # colour alone is weak on this 80x60 room (measured: GN 2.5 cm, Adam 2.0 cm, against
    # 0.8 / 1.1 cm with its depth; the camera moves 2.3 cm a frame) ...
    assert np.linalg.norm(ss.host.tracked_c2w[3][:3, 3] - frames[3].pose_c2w[:3, 3]) < 0.03
    # ... and the next frame, with depth again, is tracked as well as without the fault
    assert np.linalg.norm(ss.host.tracked_c2w[4][:3, 3] - frames[4].pose_c2w[:3, 3]) < 0.01


def test_black_frame_is_lost_and_the_run_recovers(frames, caplog):
    """An all-black image at frame 3 (a dropped exposure): no pose for it, a warning, the
    map untouched by it, and frame 4 tracked again."""
    seq = list(frames[:5])
    seq[3] = dataclasses.replace(seq[3], rgb=np.zeros_like(seq[3].rgb))
    with caplog.at_level(logging.WARNING):
        res = slam.run(seq, CFG)
    assert res.tracking == ["ok", "ok", "ok", "lost", "ok"] and 3 not in res.kf_frames
    assert np.isnan(res.poses_c2w[3]).all()
    assert any("frame 3" in r.getMessage() and "tracking lost" in r.getMessage() for r in caplog.records)
    assert np.linalg.norm(res.poses_c2w[4][:3, 3] - frames[4].pose_c2w[:3, 3]) < 0.02


def test_frozen_frame_is_tracked_in_place(frames):
    """Frame 3 repeated (a frozen camera feed): the repeat is tracked at the same place,
    the run goes on."""
    seq = list(frames[:4]) + [dataclasses.replace(frames[3], index=4, timestamp=frames[3].timestamp + 0.01)] \
        + [dataclasses.replace(frames[4], index=5)]
    res = slam.run(seq, CFG)
    assert all(s == "ok" for s in res.tracking)
    assert np.linalg.norm(res.tracked_c2w[4][:3, 3] - res.tracked_c2w[3][:3, 3]) < 0.005
    # tracking after the repeat (the closing bundle adjustment then moves the keyframes)
    assert np.linalg.norm(res.tracked_c2w[5][:3, 3] - frames[4].pose_c2w[:3, 3]) < 0.02


def test_disk_full_while_writing_outputs(seq_dir, cli_env, tmp_path, monkeypatch, capsys):  # noqa: F811
    """ENOSPC half-way through map.ply: an error naming the folder, no half-written or
    temporary file, the outputs of the previous run of the folder whole, and the finished
    run in the checkpoint: --resume writes the outputs again."""
    from experiments.tum import main
    from udgs_jax import gaussians as G

    out = tmp_path / "out"
    assert main(_cli(seq_dir, cli_env, out, "--checkpoint-every", "3")) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    real = G.save_ply

    def full(path, g):
        real(path, g)
        with open(path, "r+b") as f:
            f.truncate(100)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(G, "save_ply", full)
    assert main(_cli(seq_dir, cli_env, out, "--checkpoint-every", "3")) == 1
    err = capsys.readouterr().err
    assert f"writing the outputs to {out} failed" in err and "No space left" in err and "--resume" in err
    assert not [p.name for p in out.iterdir() if ".tmp" in p.name]
    assert (out / "map.ply").read_bytes() == before["map.ply"]  # the previous map, whole
    assert (out / "metrics.json").read_bytes() == before["metrics.json"]
    monkeypatch.setattr(G, "save_ply", real)
    assert main(_cli(seq_dir, cli_env, out, "--checkpoint-every", "3", "--resume", str(out))) == 0
    assert (out / "map.ply").read_bytes() == before["map.ply"]  # the same run: the same map


@pytest.mark.slow
def test_intrinsics_off_by_two(frames):
    """Focal lengths twice the true ones (a calibration for another resolution whose image
    size happens to match). Nothing in the images shows it: the map is built with the same
    wrong camera and agrees with every frame, so every frame is tracked 'ok'; the fault
    shows only against ground truth, as a trajectory error a few times the right
    camera's (measured: see experiments/results/reliability.md). Slow: another camera
    compiles the steps again."""
    from udgs_jax.geometry import Camera

    c = frames[0].camera
    cam2 = Camera(2 * c.fx, 2 * c.fy, c.cx, c.cy, c.width, c.height)
    gt = np.stack([f.pose_c2w for f in frames])[:, :3, 3]

    def err(res):
        return float(np.sqrt(np.mean(np.sum((res.poses_c2w[:, :3, 3] - gt) ** 2, axis=1))))

    wrong = slam.run([dataclasses.replace(f, camera=cam2) for f in frames], CFG)
    right = slam.run(frames, CFG)
    print("INTRINSICS", wrong.tracking, [round(i.get("agreement", 1), 3) for i in wrong.frame_info],
          "rmse wrong %.4f right %.4f" % (err(wrong), err(right)))
    assert all(s == "ok" for s in wrong.tracking)  # not detected
    assert min(i.get("agreement", 1) for i in wrong.frame_info) > CFG.lost_agreement
    assert err(wrong) > 2 * err(right)  # measured 2.65 cm vs 0.97 cm
