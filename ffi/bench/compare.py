"""Compare the outputs of two kernels written by `harness SCENE dump OUT` on the same scene.

    python ffi/bench/compare.py SCENE.bin A.bin B.bin
"""
import sys

import numpy as np


def main():
    scene, a, b = sys.argv[1:4]
    n, W, H, K = np.fromfile(scene, np.int64, 4)
    F, HW = 4, W * H
    layout = [("out", np.float32, HW * F), ("final_t", np.float32, HW), ("last", np.int32, HW),
              ("n_touched", np.int32, n), ("g_means2d", np.float32, 2 * n), ("g_conics", np.float32, 3 * n),
              ("g_opac", np.float32, n), ("g_feats", np.float32, F * n), ("d_out", np.float32, K * HW * F),
              ("d_alpha", np.float32, K * HW)]
    ra, rb = open(a, "rb"), open(b, "rb")
    for name, dt, cnt in layout:
        x, y = np.fromfile(ra, dt, cnt), np.fromfile(rb, dt, cnt)
        if dt == np.int32:
            print(f"{name:10s} mismatches {int((x != y).sum())} of {cnt}")
            continue
        d = np.abs(x.astype(np.float64) - y)
        scale = np.abs(y).max()
        print(f"{name:10s} max|diff| {d.max():.3e}  max|ref| {scale:.3e}  rel {d.max() / scale:.3e}  "
              f"over 1e-4 rel {int((d > 1e-4 * scale).sum())}  "
              f"nonfinite {int((~np.isfinite(x)).sum())}/{int((~np.isfinite(y)).sum())}")


if __name__ == "__main__":
    main()
