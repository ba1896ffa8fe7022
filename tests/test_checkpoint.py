"""Checkpoints (udgs_jax.slam.checkpoint, experiments.tum --checkpoint-every / --resume):
a session saved and loaded is the same bit for bit, a resumed run is the uninterrupted
run bit for bit (in process, and after a real kill of a run in a subprocess), and bad
checkpoints give clear errors. Synthetic sequence of tests/synthetic_tum.py (80x60)."""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from synthetic_tum import CFG, SCALE
from test_stream import assert_same_run, frames, reference, seq_dir  # noqa: F401  (fixtures)
from udgs_jax import slam
from udgs_jax.slam.checkpoint import VERSION, CheckpointError, load_checkpoint, save_checkpoint
from udgs_jax.slam.config import to_yaml

REPO = Path(__file__).resolve().parents[1]
N = 6


def _session_after(frames, k):
    ss = slam.start(frames[0].camera, CFG)
    for f in frames[:k]:
        ss, _ = slam.step(ss, f)
    return ss


def assert_same_session(a, b, timed=True):
    """Same state leaves (dtype and bits), host data and static parts; ``timed``: the
    timers and per-frame times too (a saved and loaded session; not two runs)."""
    la, ta = jax.tree_util.tree_flatten_with_path(a.state)
    lb, tb = jax.tree_util.tree_flatten_with_path(b.state)
    assert ta == tb
    for (p, x), (_, y) in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype, jax.tree_util.keystr(p)
        np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(p))
    for f in ("timestamps", "tracking", "kf_frames", "kf_median_depth", "window", "last_kf_frame",
              "diverged", "n_grow", "densified", "n_track_iters") + (("frame_info", "time_wall_s") if timed else ()):
        assert getattr(a.host, f) == getattr(b.host, f), f
    untimed = lambda h: [{k: v for k, v in d.items() if not k.startswith("time_")} for d in h.frame_info]
    assert untimed(a.host) == untimed(b.host)
    for f in ("tracked_c2w", "kf_visible", "kf_centre"):
        xs, ys = getattr(a.host, f), getattr(b.host, f)
        assert len(xs) == len(ys) and all(np.array_equal(x, y) and x.dtype == y.dtype for x, y in zip(xs, ys)), f
    assert a.camera == b.camera and a.config == b.config


def test_save_load_is_exact(frames, tmp_path):
    """Every leaf (map, keyframes, Adam moments and counts, PRNG key) and the host part."""
    ss = _session_after(frames, 3)
    path = save_checkpoint(tmp_path, ss)
    assert path == tmp_path / "checkpoint.npz" and not list(tmp_path.glob(".*tmp*"))
    back = load_checkpoint(tmp_path)
    assert_same_session(ss, back)
    opt_leaves = jax.tree.leaves(back.state.gauss_opt)
    assert any(np.asarray(x).any() for x in opt_leaves)  # the moments are there, not zeros


@pytest.mark.parametrize("k", [1, 3])
def test_resume_is_the_uninterrupted_run(frames, reference, tmp_path, k):
    """Stop after k frames, save, load (nothing shared with the stopped run but the file),
    go on: bit-identical trajectory and map. After k = 3 the keyframe buffer still has to
    grow (kf_capacity 2), which the resumed run does from the loaded state."""
    save_checkpoint(tmp_path / "ck.npz", _session_after(frames, k))
    ss = load_checkpoint(tmp_path / "ck.npz")
    assert ss.n_frames == k
    assert_same_run(slam.run(frames[k:], session=ss), reference)


def test_old_or_foreign_checkpoint_is_refused(frames, tmp_path):
    path = save_checkpoint(tmp_path / "ck.npz", _session_after(frames, 1))
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(data["meta"].tobytes())

    def write(name, **changes):
        p = tmp_path / name
        np.savez(p, **{**data, "meta": np.frombuffer(json.dumps({**meta, **changes}).encode(), np.uint8)})
        return p

    with pytest.raises(CheckpointError, match=rf"old\.npz: checkpoint format version 0, this code reads version {VERSION} \(older"):
        load_checkpoint(write("old.npz", version=0))
    with pytest.raises(CheckpointError, match=r"other\.npz: not a SLAM checkpoint"):
        load_checkpoint(write("other.npz", format="something else"))
    cfg = dict(meta["config"], no_such_key=1)
    with pytest.raises(CheckpointError, match=r"cfg\.npz: config or camera does not fit.*no_such_key"):
        load_checkpoint(write("cfg.npz", config=cfg))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"cut\.npz: cannot read the checkpoint \(truncated or corrupt"):
        load_checkpoint(cut)
    with pytest.raises(CheckpointError, match=r"nothing\.npz: checkpoint not found"):
        load_checkpoint(tmp_path / "nothing.npz")


def test_disk_full_keeps_the_previous_checkpoint(frames, tmp_path, monkeypatch):
    """A write that fails half-way (ENOSPC) raises, and leaves the previous checkpoint
    whole and loadable, with no temporary file behind."""
    path = save_checkpoint(tmp_path, _session_after(frames, 1))
    before = path.read_bytes()
    real_savez = np.savez

    def full(f, **arrays):
        real_savez(f, **arrays)  # most of the bytes, then the disk is full
        f.truncate(f.tell() // 2)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("udgs_jax.slam.checkpoint.np.savez", full)
    with pytest.raises(OSError, match="No space left"):
        save_checkpoint(tmp_path, _session_after(frames, 2))
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.npz"]
    assert load_checkpoint(tmp_path).n_frames == 1


def _cli(seq_dir, cfg_path, out, *extra):
    return ["--seq", str(seq_dir), "--scale", str(SCALE), "--config", str(cfg_path), "--out", str(out),
            "--no-progress", *extra]


@pytest.fixture()
def cli_env(monkeypatch, tmp_path):
    monkeypatch.setenv("UDGS_CACHE", str(tmp_path / "cache"))  # no LPIPS weights: skipped, faster
    monkeypatch.setenv("UDGS_LPIPS_DOWNLOAD", "0")
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(to_yaml(CFG))
    return cfg_path


def test_cli_killed_run_resumes_bit_for_bit(seq_dir, cli_env, tmp_path):
    """experiments.tum --checkpoint-every 2 in a subprocess, killed (SIGKILL) as soon as its
    first checkpoint is on disk; --resume then finishes it. Trajectory, tracking states,
    map and the final state are those of the uninterrupted run."""
    from experiments.tum import main

    killed = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "experiments.tum", *_cli(seq_dir, cli_env, killed,
                             "--checkpoint-every", "2")], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck = killed / "checkpoint.npz"
    deadline = time.time() + 300
    while not ck.is_file() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    err = proc.communicate()[1].decode()
    assert ck.is_file(), err[-2000:]
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    n_saved = load_checkpoint(ck).n_frames
    assert n_saved < N and not (killed / "trajectory.txt").exists()

    whole = tmp_path / "whole"
    assert main(_cli(seq_dir, cli_env, whole, "--checkpoint-every", "2")) == 0
    assert main(_cli(seq_dir, cli_env, killed, "--checkpoint-every", "2", "--resume", str(killed))) == 0
    m = json.loads((killed / "metrics.json").read_text())
    assert m["resumed_after_frame"] == n_saved and m["frames"] == N
    for name in ("trajectory.txt", "tracking.txt", "keyframes.txt", "map.ply"):
        assert (killed / name).read_bytes() == (whole / name).read_bytes(), name
    # the per-frame log spans the whole run, the frames before the kill from the checkpoint
    rows = [[json.loads(line) for line in (d / "frames.jsonl").read_text().splitlines()] for d in (killed, whole)]
    assert [r["frame"] for r in rows[0]] == list(range(N))
    drop = lambda r: {k: v for k, v in r.items() if not k.startswith("time_")}  # noqa: E731
    assert [drop(r) for r in rows[0]] == [drop(r) for r in rows[1]]
    assert_same_session(load_checkpoint(killed), load_checkpoint(whole), timed=False)


def test_cli_resume_checks_its_inputs(seq_dir, cli_env, tmp_path, frames, capsys):
    from experiments.tum import main

    out = tmp_path / "run"
    save_checkpoint(out, _session_after(frames, 2))
    assert main(_cli(seq_dir, cli_env, out, "--resume", str(out), "--set", "map_iters_kf=7")) == 2
    assert "config differs from the checkpoint's: map_iters_kf (checkpoint 5, now 7)" in capsys.readouterr().err
    assert main(_cli(seq_dir, cli_env, out, "--resume", str(out), "--stride", "2")) == 2
    assert "first 2 frames are not this command's" in capsys.readouterr().err
