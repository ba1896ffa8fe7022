# A faster configuration for 2-core CPUs (every key not named here keeps its default from
# default.yaml; `python -m experiments.tum --help-config` documents each key).
# Tracking renders at half resolution (block-averaged targets, exact matching camera).
track_scale: 0.5
track_iters: 25
# The depth term is more informative than the colour term with metric depth (measured on
# the synthetic test scene: 0.2 cm vs 1.6 cm first-frame error at lambda 0.5 vs 0.9).
lambda_color: 0.5
map_iters_kf: 20
map_iters_frame: 1
init_iters: 60
# Measured on fr3_teddy (first 60 frames, 320x240, sensor depth): refining the window's
# keyframe poses in mapping made the trajectory worse (ATE Sim(3) 0.95 -> 0.59 cm and SE(3)
# 2.41 -> 1.49 cm without it), so mapping here moves only the Gaussians.
optimize_kf_poses: false
# Closing refinement over all keyframes: PSNR 18.6 -> 21.5 dB on the same run, ~0.1 s/iter.
final_refine_iters: 200
