# The half-resolution tracking bias on real frames (issue 8). On the synthetic room's exact
# data (tracking_synth.yaml) the half-resolution render is the main source of the tracker's
# lag: the block-averaged low-pass (track_block_low_pass) and full-resolution linearisations
# at the end (track_gn_fine_iters) are measured here on the development sequences.
#
#   python -m experiments.grid experiments/grids/tracking_res.yaml --sequential
title: Tracking resolution, fr3_teddy 200 / fr1_xyz, 320x240, sensor depth
out_root: experiments/out/tracking_res
results: experiments/out/tracking_res/tracking_res.md
resources: {cpus: 2, gpus: 0}
grid:
  - sequences: [fr3_teddy, fr1_xyz]
    depths: [sensor]
    configs:
      - {name: block-low-pass, file: experiments/configs/default.yaml, set: {track_block_low_pass: true}}
      - {name: blp-fine2, file: experiments/configs/default.yaml, set: {track_block_low_pass: true, track_gn_fine_iters: 2}}
