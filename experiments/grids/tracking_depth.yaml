# Is far sensor depth where the fr3_teddy scale shortfall enters (issue 8)? Half of the
# valid Kinect depth of fr3_teddy lies beyond 2-4 m (up to 7 m), where the sensor's error
# grows with z^2; this run cuts the depth used (tracking and mapping) at 4 m. Measured
# (tracking_gn.md section 4): 5.3 cm, scale 1.12; the far background is what holds the
# tracker, so a cut at 3 m was not run.
#
#   python -m experiments.grid experiments/grids/tracking_depth.yaml --sequential
title: Depth range, fr3_teddy 200, 320x240, sensor depth
out_root: experiments/out/tracking_depth
results: experiments/out/tracking_depth/tracking_depth.md
resources: {cpus: 2, gpus: 0}
grid:
  - sequences: [fr3_teddy]
    depths: [sensor]
    configs:
      - {name: max-depth-4, file: experiments/configs/default.yaml, set: {max_depth: 4.0}}
