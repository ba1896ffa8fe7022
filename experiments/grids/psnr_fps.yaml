# The trade-off of rendering quality against speed (issue 9): insertion density (smallest
# seeding cell), the mapping schedule (iterations per keyframe, closing refinement) and the
# tracker, fr3_teddy, 200 frames, 320x240, sensor depth, everything else the default
# configuration. FPS is end to end with compilation: run it alone on the machine, with the
# compilation cache off so that every run compiles from scratch,
#
#   UDGS_JAX_COMPILE_CACHE=off python -m experiments.grid experiments/grids/psnr_fps.yaml --sequential
title: PSNR against FPS (fr3_teddy, 320x240, sensor depth)
out_root: experiments/out/psnr_fps
results: experiments/out/psnr_fps/psnr_fps.md
resources: {cpus: 2, gpus: 0}
grid:
  - sequences: [fr3_teddy]
    depths: [sensor]
    configs:
      - {name: cell4-it10-ref0, file: experiments/configs/default.yaml, set: {insert_cell_min: 4, map_iters_kf: 10, final_refine_iters: 0}}
      - {name: cell4-it20-ref200, file: experiments/configs/default.yaml, set: {insert_cell_min: 4}}
      - {name: cell2-it10-ref200, file: experiments/configs/default.yaml, set: {map_iters_kf: 10}}
      - {name: default, file: experiments/configs/default.yaml}
      - {name: cell2-it20-ref600, file: experiments/configs/default.yaml, set: {final_refine_iters: 600}}
      - {name: cell1-it20-ref200, file: experiments/configs/default.yaml, set: {insert_cell_min: 1}}
      - {name: gn-tracking, file: experiments/configs/default.yaml, set: {track_method: gn}}
