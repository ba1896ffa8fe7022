"""The SLAM result grid: ``experiments/grids/slam_grid.yaml`` run by ``experiments.grid``.

    python -m experiments.slam_grid [--sequential] [--only NAME ...] [--table-only] [--force]
                                    [--out-root DIR] [--results FILE.md] [--address ADDR] [--dry-run]

A thin wrapper kept for the old command: every option is ``experiments.grid``'s (see
``python -m experiments.grid --help``). Runs are named ``<seq>-<depth>-<config>``, e.g.
``fr3_teddy-sensor-320``; finished runs (same arguments and config file) are not repeated.
"""
from __future__ import annotations

import sys
from pathlib import Path

from experiments import grid

GRID_FILE = Path(__file__).resolve().parent / "grids" / "slam_grid.yaml"


def main(argv=None) -> int:
    return grid.main([str(GRID_FILE.relative_to(grid.REPO)), *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
