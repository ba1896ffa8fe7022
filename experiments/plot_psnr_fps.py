"""Plot PSNR against FPS from a grid's JSON (experiments/grids/psnr_fps.yaml).

    python -m experiments.plot_psnr_fps experiments/out/psnr_fps/psnr_fps.json experiments/results/psnr_fps.png

One point per run (FPS end to end, PSNR at every 5th non-keyframe), labelled by the run's
config name; failed runs are left out.
"""
from __future__ import annotations

import json
import sys


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    d = json.load(open(args[0]))
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    rows = [r for r in d["rows"] if r.get("status") in ("ok", "cached") and r.get("metrics", {}).get("fps")]
    for i, r in enumerate(sorted(rows, key=lambda r: r["metrics"]["fps"])):
        m = r["metrics"]
        ax.scatter(m["fps"], m["psnr"], c="C3" if r["config"] == "default" else "C0")
        ax.annotate(r["config"], (m["fps"], m["psnr"]), textcoords="offset points", xytext=(4, 4 - 12 * (i % 2)),
                    fontsize=8)
    ax.set_xlabel("FPS end to end (compilation included)")
    ax.set_ylabel("PSNR (dB), every 5th non-keyframe")
    ax.set_title(d.get("title", ""), fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args[1], dpi=110)
    print(args[1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
