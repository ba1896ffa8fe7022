# Tracking (issue 8): Adam (the default) against Gauss-Newton / Levenberg-Marquardt on the
# pose, fr3_teddy (200 frames) and fr1_xyz (37), 320x240, sensor depth, everything else the
# default configuration.
#
#   python -m experiments.grid experiments/grids/tracking_gn.yaml --sequential
title: Tracking, Adam vs Gauss-Newton
out_root: experiments/out/tracking_gn2
results: experiments/out/tracking_gn2/tracking_gn.md
resources: {cpus: 2, gpus: 0}
grid:
  - sequences: [fr3_teddy]
    depths: [sensor]
    configs:
      - {name: gn-full, file: experiments/configs/default.yaml, set: {track_method: gn, track_scale: 1.0}}
  - sequences: [fr1_xyz]
    depths: [sensor]
    configs:
      - {name: gn-full, file: experiments/configs/default.yaml, set: {track_method: gn, track_scale: 1.0}}
