"""Does a sequence's sensor depth agree in scale with its ground-truth motion? (issue 8)

    python -m experiments.depth_scale_check --seq fr3_teddy [--gaps 20,40] [--focal] [--out F.json]

A check of the *data*, not of the SLAM: if the depth camera reads 1 % short, a method that
takes its metric scale from that depth (ours, ORB-SLAM3 RGB-D) comes out 1 % short of the
motion capture however well it tracks. For frame pairs ``(i, i + gap)`` with ground-truth
poses, each textured pixel of frame ``i`` (Sobel magnitude above ``--min-grad``) is lifted
with its sensor depth times a trial factor ``s``, moved by the ground-truth relative pose,
projected into frame ``i + gap`` (pixels near a depth discontinuity left out) and compared
in grey level (bilinear sample, the pair's median brightness offset removed, the error
truncated at 30 levels). Per depth range, the
cost summed over pairs is minimised over ``s`` (grid, then a parabola through the best three
samples); a bootstrap over the pairs gives an interval. ``s > 1``: the depth reads short
(the scene is farther than the sensor says). ``--focal`` also scans a common factor on
``fx, fy``, since a focal-length error and a depth-scale error both change the parallax.

Only ranges where the pairs' baselines give parallax well above a pixel are decisive: on
fr3_teddy that is the bear (< 1.2 m); the background at 4-9 m hardly moves between frames
and its minimum is flat. Results: experiments/results/tracking_gn.md, section 5.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

DEPTH_BINS = ((0.3, 1.2), (1.2, 1.8), (1.8, 2.5), (2.5, 3.5), (3.5, 5.0), (5.0, 9.0))


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    H, W = img.shape
    u = np.clip(u, 0, W - 2.0001)
    v = np.clip(v, 0, H - 2.0001)
    x0, y0 = u.astype(np.int64), v.astype(np.int64)
    ax, ay = u - x0, v - y0
    return (img[y0, x0] * (1 - ax) * (1 - ay) + img[y0, x0 + 1] * ax * (1 - ay)
            + img[y0 + 1, x0] * (1 - ax) * ay + img[y0 + 1, x0 + 1] * ax * ay)


def pair_costs(grey_i, depth_i, grey_j, T_ji, camera, mask, scales, focal_scales=(1.0,), trunc=30.0):
    """Photometric cost of the warp ``i -> j`` for each trial depth and focal factor.

    Args:
        grey_i, grey_j: float [H, W] grey images; depth_i: float [H, W] metres (0 invalid).
        T_ji: float64 [4, 4], frame ``i``'s camera to frame ``j``'s camera.
        camera: intrinsics (``fx, fy, cx, cy``) of both images.
        mask: bool [H, W], the pixels of ``i`` to use (valid depth among them).
        scales: [S] depth factors; focal_scales: [F] factors on ``fx, fy``.
    Returns: float64 [F, S] mean truncated absolute grey error (NaN where no pixel lands
        inside frame ``j``), the pair's median brightness offset removed.
    """
    H, W = grey_i.shape
    vv, uu = np.nonzero(mask & (depth_i > 0))
    d = depth_i[vv, uu].astype(np.float64)
    ref = grey_i[vv, uu].astype(np.float64)
    out = np.full((len(focal_scales), len(scales)), np.nan)
    for a, fs in enumerate(focal_scales):
        fx, fy = camera.fx * fs, camera.fy * fs
        rx, ry = (uu - camera.cx) / fx, (vv - camera.cy) / fy
        for b, s in enumerate(scales):
            z = d * s
            X = np.stack([rx * z, ry * z, z], 1) @ T_ji[:3, :3].T + T_ji[:3, 3]
            ok = X[:, 2] > 0.05
            pu = fx * X[:, 0] / np.where(ok, X[:, 2], 1) + camera.cx
            pv = fy * X[:, 1] / np.where(ok, X[:, 2], 1) + camera.cy
            ok &= (pu > 1) & (pu < W - 2) & (pv > 1) & (pv < H - 2)
            if ok.sum() < 50:
                continue
            r = _bilinear(grey_j, pu[ok], pv[ok]) - ref[ok]
            out[a, b] = np.mean(np.minimum(np.abs(r - np.median(r)), trunc))
    return out


def argmin_parabola(x: np.ndarray, y: np.ndarray) -> float:
    """Minimiser of ``y(x)`` on a uniform grid: the best sample refined by a parabola through
    it and its neighbours (the grid end when the minimum lies there)."""
    k = int(np.nanargmin(y))
    if k == 0 or k == len(x) - 1:
        return float(x[k])
    y0, y1, y2 = y[k - 1], y[k], y[k + 1]
    den = y0 - 2 * y1 + y2
    off = 0.5 * (y0 - y2) / den if den > 0 else 0.0
    return float(x[k] + off * (x[1] - x[0]))


def smooth_depth(depth: np.ndarray, radius: int = 3, tol: float = 0.03) -> np.ndarray:
    """bool [H, W]: valid pixels whose ``(2 radius + 1)^2`` neighbourhood is valid and spans
    less than ``tol`` of their depth. An edge between a near object and the background is
    textured, but its appearance moves with the object: a background pixel there would
    measure the object's parallax, not its own."""
    import cv2

    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    d = depth.astype(np.float32)
    hi = cv2.dilate(d, k)
    lo = cv2.erode(np.where(d > 0, d, np.float32(1e6)), k)
    return (d > 0) & (lo < 1e5) & (hi - lo < tol * d)


def main(argv=None) -> int:
    import cv2

    from udgs_jax.data.tum import open_sequence

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seq", default="fr3_teddy")
    p.add_argument("--gaps", default="20,40", help="frame gaps of the pairs, comma-separated")
    p.add_argument("--every", type=int, default=3, help="first frames of the pairs: every N-th")
    p.add_argument("--min-grad", type=float, default=40.0, help="Sobel magnitude of used pixels")
    p.add_argument("--focal", action="store_true", help="also scan a factor on the focal lengths")
    p.add_argument("--bootstrap", type=int, default=200)
    p.add_argument("--out", default=None, help="write the table as JSON here")
    a = p.parse_args(argv)
    seq = open_sequence(a.seq)
    scales = np.linspace(0.94, 1.06, 49)
    focal = np.linspace(0.97, 1.03, 13) if a.focal else np.array([1.0])
    cache = {}

    def frame(i):
        if i not in cache:
            f = seq[i]
            g = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
            gm = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
            cache[i] = (f, g, gm)
        return cache[i]

    costs = {b: [] for b in DEPTH_BINS}
    baselines = []
    gaps = [int(x) for x in a.gaps.split(",")]
    for gap in gaps:
        for i in range(0, len(seq) - gap, a.every):
            fi, gi, gm = frame(i)
            fj, gj, _ = frame(i + gap)
            if fi.pose_c2w is None or fj.pose_c2w is None or fi.depth is None:
                continue
            T = np.linalg.inv(fj.pose_c2w) @ fi.pose_c2w
            baselines.append(float(np.linalg.norm(T[:3, 3])))
            tex = (gm > a.min_grad) & fi.valid_mask & smooth_depth(fi.depth)
            for b in DEPTH_BINS:
                m = tex & (fi.depth >= b[0]) & (fi.depth < b[1])
                if m.sum() >= 300:
                    c = pair_costs(gi, fi.depth, gj, T, fi.camera, m, scales, focal)
                    if np.isfinite(c).all():
                        costs[b].append(c)
        print(f"gap {gap}: done", file=sys.stderr)
    rng = np.random.default_rng(0)
    rows = []
    print(f"{a.seq}: pairs with gaps {gaps}, median baseline {100 * np.median(baselines):.1f} cm")
    print("| depth range m | pairs | depth factor s (5-95 % bootstrap) | focal factor |")
    print("|---|---|---|---|")
    for b in DEPTH_BINS:
        C = np.array(costs[b])  # [P, F, S]
        if len(C) < 5:
            continue
        tot = C.sum(0)
        fa, _ = np.unravel_index(np.argmin(tot), tot.shape)
        s_best = argmin_parabola(scales, tot[fa])
        boot = [argmin_parabola(scales, C[rng.integers(0, len(C), len(C))].sum(0)[fa])
                for _ in range(a.bootstrap)]
        lo, hi = np.percentile(boot, [5, 95])
        f_best = argmin_parabola(focal, tot[:, np.argmin(tot[fa])]) if a.focal else 1.0
        rows.append(dict(depth_range=list(b), pairs=len(C), depth_factor=s_best, ci90=[lo, hi],
                         focal_factor=f_best))
        print(f"| {b[0]}-{b[1]} | {len(C)} | {s_best:.4f} ({lo:.4f}-{hi:.4f}) | {f_best:.4f} |")
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(dict(seq=a.seq, gaps=gaps, rows=rows), fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
