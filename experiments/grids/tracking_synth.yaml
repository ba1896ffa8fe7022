# The tracking lag on exact data (issue 8): the synthetic room along fr3_teddy's motion
# (experiments/synthetic_room.py; a study tool, never a real-data result). Write it first:
#
#   python -m experiments.synthetic_room experiments/out/synthroom --frames 100
#   python -m experiments.grid experiments/grids/tracking_synth.yaml --sequential
#
# Each row: ATE, the Sim(3) scale (1 = no lag) and the RPE ratio against exact ground truth.
title: Tracking on the synthetic room (fr3_teddy motion, exact depth)
out_root: experiments/out/tracking_synth
results: experiments/out/tracking_synth/tracking_synth.md
resources: {cpus: 2, gpus: 0}
grid:
  - sequences: [experiments/out/synthroom/rgbd_dataset_freiburg3_synthroom]
    depths: [sensor]
    configs:
      - {name: default, file: experiments/configs/default.yaml}
      - {name: lambda05, file: experiments/configs/default.yaml, set: {lambda_color: 0.5}}
      - {name: lambda09, file: experiments/configs/default.yaml, set: {lambda_color: 0.9}}
      - {name: block-low-pass, file: experiments/configs/default.yaml, set: {track_block_low_pass: true}}
      - {name: full-res, file: experiments/configs/default.yaml, set: {track_scale: 1.0}}
      - {name: adam, file: experiments/configs/default.yaml, set: {track_method: adam}}
      - {name: no-closing-ba, file: experiments/configs/default.yaml, set: {final_refine_poses: false}}
