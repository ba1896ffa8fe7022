# Two short runs, the measurement of experiments/results/grid_ray.md: the same grid on a
# local Ray instance (both runs at once, one CPU each) and with --sequential.
#
#   python -m experiments.grid experiments/grids/grid_ray.yaml --results experiments/out/grid_ray/ray.md
#   python -m experiments.grid experiments/grids/grid_ray.yaml --sequential --force --results experiments/out/grid_ray/seq.md
title: Two-run grid, Ray vs sequential
out_root: experiments/out/grid_ray
results: experiments/out/grid_ray/grid_ray.md
resources: {cpus: 1}
args: [--max-frames, "15", --scale, "0.25"]
grid:
  sequences: [fr1_xyz, fr3_teddy]
  depths: [sensor]
  configs:
    - {name: default, file: experiments/configs/default.yaml}
