# The SLAM results grid of experiments/results/slam_grid.md (fr1_xyz and fr3_teddy; sensor
# and FastDepth depth; IQR filter on/off; depth alignment; 320x240 and 640x480; a longer
# closing refinement), formerly the RUNS table of experiments/slam_grid.py.
#
#   python -m experiments.grid experiments/grids/slam_grid.yaml            # local Ray
#   python -m experiments.grid experiments/grids/slam_grid.yaml --sequential
#   python -m experiments.slam_grid                                         # the same (thin wrapper)
#
# The table goes to experiments/out/grid/slam_grid.md (+ .json); the committed
# experiments/results/slam_grid.md adds the analysis by hand (its runs used fast.yaml, whose
# settings became the default configuration at c9a5b4c; fast.yaml was then removed).
title: SLAM results grid
out_root: experiments/out/grid
results: experiments/out/grid/slam_grid.md
# Two cores per run, as the measured table was made (one run at a time on the 2-core
# machine; rasterizer threads = 2). On a bigger machine or a cluster Ray packs more.
resources: {cpus: 2, gpus: 0}
notes: >-
  ATE over all frames and over keyframes after Umeyama alignment; PSNR/SSIM/LPIPS on every
  5th non-keyframe rendered at its tracked pose (LPIPS '-' where the AlexNet weights are
  not present).
grid:
  - sequences: [fr1_xyz, fr3_teddy]
    depths: [sensor, fastdepth]
    configs:
      - {name: "320", file: experiments/configs/default.yaml}
      - {name: 320-nofilter, file: experiments/configs/default.yaml, args: [--no-filter]}
  - sequences: [fr1_xyz, fr3_teddy]
    depths: [fastdepth]
    configs:
      - {name: 320-align, file: experiments/configs/default.yaml, set: {align_depth: scale}}
  - sequences: [fr1_xyz, fr3_teddy]
    depths: [sensor]
    configs:
      - {name: "640", file: experiments/configs/default.yaml, args: [--scale, "1.0"]}
  # Rendering quality for a longer closing refinement (PSNR vs FPS trade-off).
  - sequences: [fr3_teddy]
    depths: [sensor]
    configs:
      - {name: 320-refine2000, file: experiments/configs/default.yaml, set: {final_refine_iters: 2000}}
