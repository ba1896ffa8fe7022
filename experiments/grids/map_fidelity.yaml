# Map fidelity (issue 9): the default configuration on the development sequences, both
# resolutions, sensor depth and FastDepth (a real network; monocular).
#
#   python -m experiments.grid experiments/grids/map_fidelity.yaml --sequential
#
# One run at a time on the 2-core machine (FPS is end to end, compilation included).
title: Map fidelity, default configuration
out_root: experiments/out/map_fidelity
results: experiments/out/map_fidelity/map_fidelity.md
resources: {cpus: 2, gpus: 0}
notes: >-
  Rendering protocol of the README: the final map at every 5th non-keyframe (estimated
  pose) and at every keyframe (refined pose); PSNR on valid pixels, SSIM, LPIPS (AlexNet).
grid:
  - sequences: [fr3_teddy, fr1_xyz]
    depths: [sensor, fastdepth]
    configs:
      - {name: "320", file: experiments/configs/default.yaml}
  - sequences: [fr3_teddy, fr1_xyz]
    depths: [sensor]
    configs:
      - {name: "640", file: experiments/configs/default.yaml, args: [--scale, "1.0"]}
