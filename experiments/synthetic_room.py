"""A synthetic TUM sequence with fr3_teddy's camera motion: is the tracker's lag ours or the data's?

    python -m experiments.synthetic_room OUT_DIR [--frames 100] [--seed 0]
        [--motion-blur F] [--rolling-shutter R] [--view-dependence K] [--exposure-drift A]
        [--kinect-depth] [--depth-rolling-shutter] [--vignetting V] [--depth-distortion P] [--name NAME]
    python -m experiments.tum --seq OUT_DIR/rgbd_dataset_freiburg3_synthroom --max-frames 100

A room of Gaussians (a closed box: textured back wall 3 m away, side walls, floor, a box, and a 'bear': an ellipsoid
of small Gaussians 1.3 m in front of the camera, a silhouette against a background 1.7 m
behind it, as in fr3_teddy) rendered by our rasterizer at 640x480 with the freiburg3
intrinsics, along the relative ground-truth motion of the first frames of fr3_teddy (its
mocap poses nearest to each RGB timestamp, moved to start in front of the room), and
written in TUM's layout: rgb/ (8-bit), depth/ (16-bit, 1/5000 m, exact where the render
is opaque, 0 elsewhere), rgb.txt, depth.txt (the same timestamps) and groundtruth.txt.

What it has that real frames have: the motion (speed, rotation, its irregularity), a
depth discontinuity, texture at every scale of the 320x240 image. What it does not
have: sensor noise, depth-to-colour misregistration, motion blur, rolling shutter,
exposure changes, view-dependent colour, mocap and timing error. So a bias that remains
here is the method's (tracking, mapping, their interaction) and can be studied against
exact ground truth; one that is gone here comes from the data. A study tool: its runs are
never real-data results.

Two of the missing effects can be put back, one at a time, to see whether either brings
back the lag measured on the real frames: ``--motion-blur F`` averages the colour image
over an exposure of ``F`` frame intervals centred on the timestamp; ``--rolling-shutter R``
reads the rows out over ``R`` frame intervals (the top row earliest; the timestamp is the
middle row's). Poses between frames are interpolated from the neighbouring ground truth
(rotation along the geodesic, translation linearly); the depth stays exact at the
timestamp's pose (``--depth-rolling-shutter``: read out row by row with the colour, as a
rolling-shutter depth camera's), and groundtruth.txt holds the timestamps' poses. ``--view-dependence K``
gives every Gaussian a colour that changes with the direction it is seen from (a gloss
lobe: ``c (1 + K cos(angle to its own random axis))``, what a map without spherical
harmonics cannot hold); ``--exposure-drift A`` scales each frame's colour by a slow gain
``1 + A sin(2 pi t / 4 s)`` (auto exposure). ``--kinect-depth`` turns the exact depth into
a structured-light sensor's: disparity ``d = b f / z`` (``b f`` = 0.075 m x 580 px) with
Gaussian noise of 0.06 px and quantised to 1/8 px (Khoshelham & Elberink 2012: about 1.5 mm
at 1 m, 5 cm at 6 m), seeded per frame. ``--vignetting V`` multiplies the colour by
``1 - V r^2`` (``r`` the distance from the principal point over that of pixel (0, 0), about
the half diagonal): a lens's
fall-off, fixed in the image where everything else moves with the scene;
``--depth-distortion P`` multiplies the depth by ``1 + P r^2``, a depth error fixed in the
image likewise.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

NAME = "rgbd_dataset_freiburg3_synthroom"


def room(seed: int = 0) -> dict:
    """The room's Gaussians (world = the first camera's frame: x right, y down, z forward)."""
    rng = np.random.default_rng(seed)
    means, cols, scales = [], [], []

    def texture(u, v, base):
        # smooth bands plus blotches at two scales: gradients at every image scale
        c = base + 0.18 * np.sin(9 * u[:, None] + np.array([0, 2, 4])) * np.cos(7 * v[:, None])
        c += 0.12 * np.sin(41 * u[:, None] + 3 * v[:, None] + np.array([1, 3, 5]))
        c += 0.15 * rng.uniform(-1, 1, (len(u), 3))
        return np.clip(c, 0.04, 0.96)

    def plane(origin, du, dv, su, sv, step, base):
        nu, nv = int(su / step), int(sv / step)
        a, b = np.meshgrid(np.arange(nu) / nu, np.arange(nv) / nv)
        a, b = a.ravel() + rng.uniform(0, 0.5 / nu, a.size), b.ravel() + rng.uniform(0, 0.5 / nv, b.size)
        p = origin + a[:, None] * su * du + b[:, None] * sv * dv
        means.append(p)
        cols.append(texture(a * su, b * sv, base))
        scales.append(np.full((len(p), 3), 0.7 * step))

    ex, ey, ez = np.eye(3)
    # a closed box 5 m wide, 4 m deep: fr3_teddy's orbit turns the camera by tens of degrees
    plane(np.array([-2.5, -2.2, 3.0]), ex, ey, 5.0, 3.1, 0.014, np.array([0.55, 0.45, 0.35]))  # back wall
    plane(np.array([-2.5, -2.2, -1.0]), ez, ey, 4.0, 3.1, 0.014, np.array([0.4, 0.5, 0.55]))  # left wall
    plane(np.array([2.5, -2.2, -1.0]), ez, ey, 4.0, 3.1, 0.014, np.array([0.6, 0.5, 0.4]))  # right wall
    plane(np.array([-2.5, 0.9, -1.0]), ex, ez, 5.0, 4.0, 0.014, np.array([0.35, 0.45, 0.4]))  # floor
    plane(np.array([0.45, -0.1, 1.9]), ex, ey, 0.5, 0.45, 0.008, np.array([0.25, 0.3, 0.7]))  # box front
    # the bear: an ellipsoid (semi-axes 0.22, 0.3, 0.18 m) centred 1.3 m ahead, a bit left
    n = 26000
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = np.array([-0.15, 0.1, 1.3]) + d * np.array([0.22, 0.3, 0.18])
    means.append(p)
    th = np.arctan2(d[:, 0], d[:, 2])
    cols.append(texture(2.0 * th, 2.5 * d[:, 1], np.array([0.6, 0.42, 0.25])))
    scales.append(np.full((n, 3), 0.005))
    m = np.concatenate(means).astype(np.float32)
    k = len(m)
    return dict(means=m, scales=np.concatenate(scales).astype(np.float32),
                quats=np.tile(np.array([1.0, 0, 0, 0], np.float32), (k, 1)),
                colors=np.concatenate(cols).astype(np.float32), opacities=np.full((k,), 0.98, np.float32))


def teddy_motion(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """``(timestamps [N], T_wc [N, 4, 4])``: fr3_teddy's mocap pose nearest to each of its
    RGB timestamps (frames without one within 20 ms skipped), relative to the first."""
    from udgs_jax.data.dataset import open_dataset

    seq = open_dataset("fr3_teddy", None, max_frames=None, scale=0.5)
    ts, Ts = [], []
    for i in range(len(seq)):
        P = seq.gt_pose(i) if hasattr(seq, "gt_pose") else seq[i].pose_c2w
        if P is None:
            continue
        ts.append(seq.timestamps[i])
        Ts.append(P)
        if len(Ts) == frames:
            break
    Ts = np.stack(Ts)
    return np.asarray(ts), np.einsum("ij,njk->nik", np.linalg.inv(Ts[0]), Ts)


def pose_at(Ts: np.ndarray, k: int, s: float) -> np.ndarray:
    """T_wc at ``s`` frame intervals from frame ``k`` (``|s| <= 1``), interpolated toward the
    neighbouring frame (clamped at the ends of the sequence)."""
    from udgs_jax.geometry import interpolate_pose_np

    j = min(max(k + (1 if s > 0 else -1), 0), len(Ts) - 1)
    if j == k or s == 0:
        return Ts[k]
    return interpolate_pose_np(Ts[k], Ts[j], abs(s))


KINECT_BF = 0.075 * 580.0  # baseline (m) x focal length (px)


def kinect(depth: np.ndarray, rng: np.random.Generator, sigma_px: float = 0.06, step_px: float = 0.125) -> np.ndarray:
    """Exact depth (m; 0 = none) as a structured-light sensor measures it: noise and
    quantisation in disparity ``b f / z``, so the error grows as ``z^2``."""
    ok = depth > 0
    d = KINECT_BF / np.where(ok, depth, 1.0)
    d = np.round((d + sigma_px * rng.standard_normal(d.shape)) / step_px) * step_px
    return np.where(ok & (d > 0), KINECT_BF / np.maximum(d, 1e-6), 0.0)


def view_colors(sc: dict, axes: np.ndarray, T_wc: np.ndarray, k: float) -> np.ndarray:
    """``[N, 3]`` colours seen from the camera at ``T_wc``: ``c (1 + k cos theta)``, theta the
    angle between the Gaussian's ``axes`` row and its direction to the camera."""
    to_cam = T_wc[:3, 3][None, :] - sc["means"]
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True) + 1e-12
    return np.clip(sc["colors"] * (1.0 + k * np.sum(to_cam * axes, axis=1, keepdims=True)), 0.0, 1.0).astype(np.float32)


def radius2(cam) -> np.ndarray:
    """float64 [H, W]: each pixel's squared distance from the principal point over the
    squared distance of pixel (0, 0), about 1 at the corners: the shape of --vignetting and
    --depth-distortion, errors fixed in the image."""
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    return ((xx - cam.cx) ** 2 + (yy - cam.cy) ** 2) / (cam.cx ** 2 + cam.cy ** 2)


def write(out: Path, frames: int, seed: int = 0, motion_blur: float = 0.0, rolling_shutter: float = 0.0,
          name: str = NAME, view_dependence: float = 0.0, exposure_drift: float = 0.0,
          kinect_depth: bool = False, depth_rolling_shutter: bool = False, vignetting: float = 0.0,
          depth_distortion: float = 0.0) -> Path:
    import jax.numpy as jnp

    from udgs_jax.data.trajectory import rotmat_to_quat_xyzw_np
    from udgs_jax.data.tum import ROLLING_SHUTTER_FILE, calibration
    from udgs_jax.splatting import render

    cam = calibration("freiburg3")[0]
    sc = room(seed)
    ts, Ts = teddy_motion(frames)
    seq = Path(out) / name
    (seq / "rgb").mkdir(parents=True, exist_ok=True)
    (seq / "depth").mkdir(exist_ok=True)
    rgb_l, dep_l, gt_l = ["# color images"], ["# depth maps"], ["# timestamp tx ty tz qx qy qz qw"]
    axes = np.random.default_rng(seed + 1).normal(size=(len(sc["means"]), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)

    def view(T):
        cols = sc["colors"] if view_dependence == 0 else view_colors(sc, axes, T, view_dependence)
        return render(sc["means"], sc["scales"], sc["quats"], cols, sc["opacities"], cam,
                      jnp.asarray(np.linalg.inv(T), jnp.float32))

    n_blur = 1 if motion_blur <= 0 else 9  # exposure samples
    n_rows = 1 if rolling_shutter <= 0 else 8  # row bands read out one after another
    H = cam.height
    r2 = radius2(cam)
    vignette = 1.0 - vignetting * r2  # fixed in the image: the lens's fall-off, 1 - V at the corners
    for k, (t, T_wc) in enumerate(zip(ts, Ts)):
        o = view(T_wc)
        a = np.asarray(o.alpha)
        depth = np.where(a > 0.5, np.asarray(o.depth) / np.maximum(a, 1e-6), 0.0)
        color = np.asarray(o.color, np.float64)
        if n_blur > 1 or n_rows > 1:
            color = np.zeros_like(color)
            for b in range(n_rows):
                r0, r1 = b * H // n_rows, (b + 1) * H // n_rows
                t_row = rolling_shutter * ((b + 0.5) / n_rows - 0.5)
                if depth_rolling_shutter and n_rows > 1:
                    ob = view(pose_at(Ts, k, t_row))
                    ab = np.asarray(ob.alpha)[r0:r1]
                    depth[r0:r1] = np.where(ab > 0.5, np.asarray(ob.depth)[r0:r1] / np.maximum(ab, 1e-6), 0.0)
                for e in range(n_blur):
                    t_exp = motion_blur * ((e + 0.5) / n_blur - 0.5) if n_blur > 1 else 0.0
                    color[r0:r1] += np.asarray(view(pose_at(Ts, k, t_row + t_exp)).color)[r0:r1] / n_blur
        if kinect_depth:
            depth = kinect(depth, np.random.default_rng(seed * 100003 + k))
        if exposure_drift:
            color = color * (1.0 + exposure_drift * np.sin(2 * np.pi * (t - ts[0]) / 4.0))
        if vignetting:
            color = color * vignette[..., None]
        if depth_distortion:
            depth = depth * (1.0 + depth_distortion * r2)
        rgb = (np.clip(color, 0, 1) * 255).round().astype(np.uint8)
        cv2.imwrite(str(seq / f"rgb/{t:.6f}.png"), rgb[..., ::-1])
        cv2.imwrite(str(seq / f"depth/{t:.6f}.png"), np.round(depth * 5000.0).astype(np.uint16))
        rgb_l.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep_l.append(f"{t:.6f} depth/{t:.6f}.png")
        q = rotmat_to_quat_xyzw_np(T_wc[None, :3, :3])[0]
        gt_l.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T_wc[:3, 3], *q)))
        print(f"\rframe {k + 1}/{len(ts)}", end="", flush=True)
    print()
    (seq / "rgb.txt").write_text("\n".join(rgb_l) + "\n")
    (seq / "depth.txt").write_text("\n".join(dep_l) + "\n")
    (seq / "groundtruth.txt").write_text("\n".join(gt_l) + "\n")
    (seq / ROLLING_SHUTTER_FILE).write_text(f"{rolling_shutter}\n")  # not the freiburg3 camera's
    return seq


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.synthetic_room", description=__doc__.split("\n")[0])
    p.add_argument("out")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--motion-blur", type=float, default=0.0, metavar="F",
                   help="exposure time in frame intervals (colour averaged over it; 0 = none)")
    p.add_argument("--rolling-shutter", type=float, default=0.0, metavar="R",
                   help="row readout time in frame intervals, top row first (0 = global shutter)")
    p.add_argument("--view-dependence", type=float, default=0.0, metavar="K",
                   help="colour gain 1 + K cos(angle) per Gaussian and view (0 = Lambertian)")
    p.add_argument("--exposure-drift", type=float, default=0.0, metavar="A",
                   help="per-frame colour gain 1 + A sin(2 pi t / 4 s) (0 = fixed exposure)")
    p.add_argument("--kinect-depth", action="store_true",
                   help="structured-light depth: disparity noise and 1/8 px quantisation (else exact)")
    p.add_argument("--depth-rolling-shutter", action="store_true",
                   help="the depth rows read out with the colour's rolling shutter (else at the timestamp's pose)")
    p.add_argument("--vignetting", type=float, default=0.0, metavar="V",
                   help="colour times 1 - V r^2, r the distance from the principal point over that of pixel (0, 0) "
                   "(a lens's fall-off, fixed in the image; 0 = none)")
    p.add_argument("--depth-distortion", type=float, default=0.0, metavar="P",
                   help="depth times 1 + P r^2 (r as for --vignetting): an error fixed in the image, as a "
                   "structured-light camera's (0 = exact)")
    p.add_argument("--name", default=NAME, help="the sequence folder's name")
    a = p.parse_args(argv)
    if not (0 <= a.motion_blur <= 1 and 0 <= a.rolling_shutter <= 1):
        p.error("--motion-blur and --rolling-shutter must be in [0, 1] frame intervals")
    print(write(Path(a.out), a.frames, a.seed, a.motion_blur, a.rolling_shutter, a.name, a.view_dependence,
                a.exposure_drift, a.kinect_depth, a.depth_rolling_shutter, a.vignetting, a.depth_distortion))
    return 0


if __name__ == "__main__":
    sys.exit(main())
