# UDGS-SLAM default configuration: the measured best on 2-core CPUs (experiments/results/map_fidelity.md,
# slam_*.md); every key of udgs_jax.slam.config.SlamConfig with its documentation (`python -m experiments.tum
# --help-config`). Written by udgs_jax.slam.config.to_yaml(); tests/test_slam_config.py checks it equals SlamConfig().
# The paper's and MonoGS's settings are in paper.yaml.
# Apply the IQR outlier filter (paper Sec. 4.1) to each depth image before use.
depth_filter: true
# IQR fence multiplier k: keep depth within [Q1 - k IQR, Q3 + k IQR].
iqr_k: 1.5
# 'local' (per-patch quartiles) or 'global' (whole image) IQR statistics.
iqr_mode: local
# Patch size in pixels for the local IQR filter.
iqr_patch: 32
# Invalidate depth pixels whose log-depth difference to a 4-neighbour exceeds this per pixel at 640 px width (scaled with the image): the ramps a network or an interpolation predicts across silhouettes and sensor shadows (udgs_jax/depth/edges.py). 0 = off.
depth_edge_mask: 0.0
# Depth values below this (metres) are invalid.
min_depth: 0.1
# Depth values above this (metres) are invalid.
max_depth: 10.0
# Align each depth prediction to the map before use (beyond the paper): 'none', 'scale' (robust median ratio) or 'scale_shift' (scale, then the mean offset on inliers).
align_depth: none
# Measure the alignment scale against the Gaussians of the first this many keyframes where they cover the view (the map's scale is theirs), else against the whole map (0 = whole map always).
align_anchor_kfs: 0
# With align_anchor_kfs, measure against the anchor Gaussians only where they are the full map's visible surface (their depth within 5 % of the map's): rendered alone they also show through what later keyframes placed in front of them.
align_anchor_visible: true
# With align_anchor_kfs, a frame where the anchor keyframes are not in view: 'map' measures the scale against the whole map, 'hold' keeps the running scale (the network's own scale carries the map's).
align_unanchored: map
# The frame's log scale moves this fraction of the way from the running scale to its measurement (1 = each frame on its own, the measurement alone; smaller damps a runaway).
align_gain: 1.0
# ... by at most this much per frame in log scale (0 = unbounded).
align_max_step: 0.0
# ... and then decays by this fraction per frame towards the network's own scale (0 = no decay).
align_leak: 0.0
# With align_depth, also take out the prediction's low-order shape error against the map: a robust (Cauchy IRLS) fit of log(D_map / D) over the opaque pixels at the predicted pose to the image-centred polynomials of total degree 1 .. this in the normalised pixel coordinates (1: a tilt, 2: also the quadratic bend; udgs_jax.slam.tracking.measure_log_shape), the constant left to the scale; 0 = off. Measured worse with the simulated 0.08 prior on fr3_teddy (1.39 -> 1.47-1.85 cm ATE Sim(3), experiments/results/prior_study.md, 2026-12-24 seventh): the keyframes then take on the first keyframes' bend.
align_shape_order: 0
# ... the fitted log field clipped to +- this (a correction beyond it is the map's or the pose's error, not the prior's).
align_shape_max: 0.15
# Take the shape error out before the scale is measured (the scale then sees the corrected prediction), else after.
align_shape_first: false
# Per-pixel confidence of the depth prior weighting the geometric term: 'none', or 'map': agreement with the map's expected depth at the predicted pose where the map is opaque, w = 1 / (1 + (|D_map - D| / (prior_conf_tau D_map))^2).
prior_conf: none
# Relative depth disagreement at which a prior pixel's confidence is 0.5.
prior_conf_tau: 0.1
# Set the colour/depth weight per frame by the prior's reliability q (mean confidence on opaque map pixels): the depth term weighs (1 - lambda_color) q (needs prior_conf 'map').
lambda_adapt: false
# Robust kernel of the geometric term in tracking (Adam) and mapping: 'l1' (the paper), 'huber' or 'cauchy', both with the threshold geo_kernel_scale x the target depth (slope 1 beyond it for Huber; Cauchy's influence falls off beyond it). Gauss-Newton tracking keeps its own scale-adaptive thresholds and takes 'cauchy' as a Cauchy depth channel (Huber otherwise).
geo_kernel: l1
# Threshold of geo_kernel as a fraction of the target depth.
geo_kernel_scale: 0.05
# Maximum Adam iterations per frame in tracking (0 disables tracking with either method: constant velocity only).
track_iters: 25
# Minimum tracking iterations before the early stop may trigger.
track_min_iters: 5
# Early stop when the norm of the pose-tangent update falls below this.
track_stop_eps: 0.0001
# Adam learning rate of the translation part rho of the pose tangent.
track_lr_trans: 0.002
# Adam learning rate of the rotation part theta of the pose tangent.
track_lr_rot: 0.003
# Adam learning rate of the per-frame affine exposure (a, b): I' = exp(a) I + b. 0 keeps it fixed: with it on, tracking's exposure absorbs the map's colour error and keyframes pass it on to mapping (measured: -2.3 dB on fr1_xyz, see experiments/results/map_fidelity.md).
track_lr_exposure: 0.0
# Tracking optimiser: 'gn' (Levenberg-Marquardt on the per-pixel residuals of Eq. 10, Huber/IRLS, forward-mode Jacobian) or 'adam' (first order, track_iters iterations). 'gn' measured better with sensor depth (fr3_teddy 200 frames: ATE 0.61 -> 0.59 cm, PSNR 24.8 -> 25.1 dB, 0.68 -> 0.95 FPS; fr1_xyz 0.54 -> 0.48 cm; experiments/results/map_fidelity.md section 5); the monocular overlay keeps 'adam' (its Cauchy kernel).
track_method: gn
# Maximum linearisations (renders with 6 pose tangents) per frame with track_method 'gn'.
track_gn_iters: 8
# 'gn' stops when the norm of the pose step [rho (m), theta (rad)] falls below this.
track_gn_eps: 0.0005
# ... or when an accepted step lowers the robust cost by less than this fraction.
track_gn_rtol: 0.001
# With track_scale < 1, 'gn' then refines at full resolution with at most this many linearisations (coarse to fine; 0 = off; the first is at the coarse result, so 2 is the least that moves it).
track_gn_fine_iters: 0
# 'gn' estimates the affine exposure (a, b) with the pose (8x8 system), else keeps the previous frame's (6x6). Off as Adam's track_lr_exposure 0: solved per frame, it drifts with the map colours along their shared gauge (measured on fr1_xyz: (a, b) -> (-0.06, -0.06) in 30 frames, rendered PSNR -4 dB).
track_gn_exposure: false
# Rolling-shutter readout of the RGB camera as a fraction of the frame interval (top row first; negative: bottom row first; 0 = global shutter). 'gn' then models row v as seen at the pose moved by kappa(v) = R (v / H - 1/2) of the frame-to-frame motion, to first order through the pose Jacobian it already has; the pose is the middle row's. 'gn' only (Adam ignores it); mapping too with map_rolling_shutter.
track_rolling_shutter: 0.0
# The map models the same readout (track_rolling_shutter) wherever it is rendered: mapping draws each keyframe with every Gaussian at the pose of the row it falls on, moved along the keyframe's frame-to-frame motion (render's rs_twist), insertion seeds from the rows' poses, 'gn' tracking linearises that render (exact at any shift) and the evaluation renders each frame with its motion, so the map is fitted undistorted. Off: keyframes at one pose (the map carries their distortion) and tracking's first-order image model.
map_rolling_shutter: true
# Initial Levenberg-Marquardt damping mu of (H + mu diag H) delta = -g (adapted per step).
track_lm_damping: 0.001
# 'gn' Huber threshold in robust standard deviations (1.4826 x median |r|, re-estimated at each linearisation, per colour / depth term; the first linearisations start at 4 and shrink to it): least squares inside, L1 (the tracking loss) beyond.
track_huber: 0.5
# Resolution factor of the tracking renders (1 = full; 0.5 = half width and height; coarse tracking is much cheaper on the CPU).
track_scale: 0.5
# With track_scale < 1, render the coarse tracking images with the screen-space low-pass of the full-resolution render block-averaged (projection.block_low_pass: 0.1375 px^2 at half resolution) instead of 3DGS's 0.3 px^2, which blurs every splat more than the block-averaged frame is blurred and biases the pose (experiments/results/tracking_gn.md).
track_block_low_pass: false
# Tracking uses the depth term only where rendered opacity exceeds this (0: every valid depth pixel, which the 'mapping' residual weights by its opacity; MonoGS 0.95, with the 'expected' residual, whose division is ill-defined on half-covered pixels).
track_alpha_depth: 0.0
# Tracking's geometric residual: 'mapping' (mapping's D_hat - alpha D, each pixel weighted by its rendered opacity) or 'expected' (the expected depth D_hat / alpha - D, MonoGS's). 'mapping' with track_alpha_depth 0 measured against 'expected' with 0.95 (320x240, sensor depth): fr3_teddy 200 frames ATE SE(3) 1.03 -> 0.75 cm, Sim(3) scale 1.016 -> 1.009 (1.021 -> 1.015 as tracked), Sim(3) 0.574 -> 0.577 cm, +0.07 dB; fr1_xyz 0.296 -> 0.295 cm; fr1_xyz FastDepth 0.282 -> 0.285 cm; fr3_teddy with the simulated sim:absrel=0.08 prior (a simulation) 1.16 -> 1.02 cm (experiments/results/tracking_gn.md section 12).
track_geo_form: mapping
# Tracking photometric mask: image gradient above this times its median (MonoGS 1.1).
rgb_grad_mult: 1.1
# Start tracking from the constant-velocity prediction (else from the previous pose).
const_velocity: true
# A frame whose final tracking loss exceeds this (or is not finite) is flagged as diverged.
max_track_loss: 1.0
# A frame is lost (then relocalised, udgs_jax/slam/relocalise.py) when less than this fraction of its valid pixels agrees with the map rendered at the tracked pose (0 = only the loss test).
lost_agreement: 0.3
# ... a pixel agrees when covered (opacity > 0.5), its mean absolute colour error is below this ...
agree_color: 0.1
# ... and, where it has depth, its expected depth is within this fraction of it.
agree_depth: 0.25
# A lost frame is tracked again from this many best-agreeing keyframe poses (and the last good pose); 0 = no relocalisation (lost frames stay lost).
reloc_candidates: 3
# Weight lambda of the photometric term in Eq. 10 (1 - lambda on depth), tracking and mapping. 0.7 measured best with sensor depth (fr3_teddy 200 frames: ATE 1.18 -> 0.69 cm, PSNR 23.4 -> 24.5 dB against 0.5; 0.9 tracks as well but maps fr1_xyz 0.7 dB worse; experiments/results/map_fidelity.md section 4).
lambda_color: 0.7
# lambda of Eq. 10 in tracking alone (-1: lambda_color). 1 tracks on colour only, the prior shaping the map but not pulling the pose.
track_lambda_color: -1.0
# Once the next keyframe is mapped, a keyframe's depth target becomes the fused estimate (D + w D_map) / (1 + w), w = kf_fuse_weight x the opacity of the Gaussians other keyframes created (multi-view evidence), on pixels within kf_fuse_gate of each other; else the raw prediction.
kf_depth_fuse: false
# Weight of the map's depth relative to the prior's in kf_depth_fuse.
kf_fuse_weight: 1.0
# kf_depth_fuse only where the map's and the prior's depths differ by less than this fraction.
kf_fuse_gate: 0.2
# At each new keyframe, every Gaussian that is the map's visible surface at a pixel of it (its depth within 5 % of the rendered depth there, opacity > 0.5) and whose depth agrees with the keyframe's target within kf_fuse_gate moves along the keyframe's ray by 1 / (n + 1) of the log ratio, its size with it, n its keyframes so far (GaussianMap.n_fused): its distance becomes the running mean over the keyframes that saw it, so that the map averages the priors' per-frame shape errors instead of keeping the seeding keyframe's (mapping moves a Gaussian only millimetres per keyframe; udgs_jax.slam.new_keyframe.fuse_map_depth). On in the monocular overlay; off for sensor depth, whose error is no per-keyframe warp (fr3_teddy 200 frames: 0.509 -> 0.582 cm ATE Sim(3) with it; experiments/results/prior_study.md, 2026-12-24 seventh).
map_depth_fuse: false
# A new keyframe's depth (target and seeds) is its prior with the shape corrected by multi-view stereo against the previous keyframes at their tracked poses (udgs_jax.depth.multiview: a ZNCC depth sweep around the prior, the confident pixels spread by normalised convolution).
kf_depth_mvs: false
# Previous keyframes the sweep scores against (kf_depth_mvs); a pixel is kept where two agree.
mvs_sources: 3
# Depth hypotheses of the sweep, evenly spaced in log over [1 / mvs_range, mvs_range] x the prior.
mvs_hypotheses: 48
# The sweep's largest factor between the true depth and the prior's.
mvs_range: 3.0
# Spread of the sweep's corrections, as a fraction of the image width (Gaussian sigma).
mvs_sigma: 0.06
# The sweep runs on the images block-averaged by this factor (1 = full resolution).
mvs_reduce: 1
# The sweep corrects the prior's shape only (the median of its confident log-factors taken out, so that the tracked baseline's scale, which lags, does not pass into the keyframe) when the prior's reliability at the keyframe (q: the mean over the map's opaque pixels of 1 / (1 + (e / prior_conf_tau)^2), e the relative disagreement) is at least this; below it the sweep's scale is kept too (0 = always shape only, above 1 = never).
mvs_keep_scale_q: 0.45
# When a keyframe is swept again (kf_depth_mvs) and the prior is unreliable (below mvs_keep_scale_q), the Gaussians it seeded move along its rays to the corrected depth, their size with it; the resweep then runs before the new keyframe seeds, which sees the moved map.
mvs_reseat: false
# The reseat follows the correction smoothed by a Gaussian of this fraction of the image width (0: each Gaussian follows its own pixel's depth).
mvs_reseat_sigma: 0.0
# mvs_reseat whatever the prior's reliability.
mvs_reseat_all: false
# A Gaussian whose reseat factor is within exp(+-this) of 1 stays where it is.
mvs_reseat_min: 0.0
# New keyframe when covisibility IoU with the last keyframe is below this (and kf_min_dist holds).
kf_iou: 0.9
# ... and translation since the last keyframe exceeds this fraction of its median depth.
kf_min_dist: 0.05
# New keyframe whenever translation exceeds this fraction of the median depth.
kf_max_dist: 0.08
# New keyframe at the latest after this many frames (0 = no limit).
kf_max_interval: 10
# Keyframes in the local mapping window W_k.
window_size: 8
# A window keyframe whose overlap coefficient with the new one is <= this is dropped.
window_overlap_drop: 0.3
# Random past keyframes (outside the window) added to each mapping step, W_r (Eq. 11).
n_random_past: 2
# Map-only iterations on the first frame (paper Sec. 4.4).
init_iters: 60
# Mapping iterations after each new keyframe. 10 with map_iters_frame 0 measured against 20 / 1 on fr3_teddy 200 frames: 1.58 -> 1.94-2.04 FPS, ATE 0.61 / 1.27 -> 0.61 / 1.03 cm (Sim(3) / SE(3)), PSNR 24.99 -> 24.81 dB; fr1_xyz 0.98 -> 1.13 FPS, ATE 0.475 -> 0.484 cm, PSNR 25.21 -> 25.20 (experiments/results/speed.md).
map_iters_kf: 10
# Mapping iterations after each non-keyframe (0: the map changes at keyframes and in the closing refinement only).
map_iters_frame: 0
# Iterations of a closing map refinement over views drawn from all keyframes (Gaussians only; MonoGS's colour refinement). Runs after the last frame, inside the timed run.
final_refine_iters: 200
# The closing refinement also refines every keyframe's pose (the first stays fixed for gauge), at rates falling linearly to zero: a photometric bundle adjustment over the whole map; each other frame then moves with the keyframes around it (its correction interpolated between the one before and the one after). Measured on fr3_teddy 200 frames: ATE 1.18 -> 0.97 cm and PSNR 23.4 -> 23.7 dB (map_fidelity.md section 4).
final_refine_poses: true
# Before and after the closing refinement, every keyframe but the first is tracked again against the map at full resolution (the run's Gauss-Newton tracker with track_scale 1; nothing with track_method 'adam'; udgs_jax.slam.tracking.retrack_keyframes): a motion-only adjustment that brings each keyframe to the map's optimum before the refinement starts from it, and after it, where the refinement's decaying Adam steps left it; other frames move with the keyframes around them. Measured from one checkpoint per sequence (experiments/results/tracking_gn.md section 13): fr3_teddy 200 frames ATE SE(3) 0.748 -> 0.586 cm, Sim(3) 0.577 -> 0.510 cm, scale 1.0086 -> 1.0052, PSNR 24.91 -> 24.97 dB, at about 21 s more per run on the AMD host (20.8 s in a full run); fr1_xyz, fr3_long_office and the synthetic room at most 0.004 cm worse (the room 0.017 cm better) and +0.05-0.14 dB. Re-tracked at track_scale 0.5 instead, the keyframes left the map's fit (1-3 dB lower keyframe PSNR on those three).
final_retrack: true
# Keyframes rendered per mapping iteration, sampled from W = W_k u W_r (a stochastic estimate of the sum in Eq. 11).
map_views_per_iter: 2
# Always include the newest keyframe in each mapping iteration.
map_latest_view: true
# Clip the stored colours to [0, 1] after every mapping step (projected gradient): a colour pushed past the activation's clip has no gradient and stays a stuck sparkle.
map_project_colors: true
# Adam learning rate of the Gaussian means (metres).
lr_means: 0.0005
# Adam learning rate of the log scales.
lr_scales: 0.005
# Adam learning rate of the rotation quaternions.
lr_quats: 0.001
# Adam learning rate of the colours.
lr_colors: 0.0025
# Adam learning rate of the opacity logits.
lr_opacity: 0.05
# Window keyframe poses are refined at this times the tracking rates (MonoGS 0.5).
lr_kf_pose_mult: 0.5
# Refine the window keyframes' poses in mapping (the oldest stays fixed).
optimize_kf_poses: false
# Weight of the isotropy regulariser mean|s - mean(s)|.
isotropy_weight: 10.0
# Mapping depth term |D_hat - alpha D| uses every pixel with valid depth; set > 0 to further restrict it to rendered opacity above this.
map_alpha_depth: 0.0
# Weight (metres per unit) of the coverage term mean(1 - alpha) on valid-depth pixels in mapping.
map_coverage_weight: 0.5
# Weight of the D-SSIM term in the mapping colour loss, (1 - w) L1 + w (1 - SSIM) (3DGS uses 0.2; 0 = the paper's L1).
map_ssim_weight: 0.2
# Initial Gaussian capacity (static shapes); multiplied by capacity_growth (with one re-jit of each step) when full.
capacity: 16384
# Factor by which a full Gaussian map grows (an integer >= 2; beyond 65536 slots it doubles, udgs_jax.gaussians.FAST_GROWTH_LIMIT). Each new capacity compiles every jitted step again: 4 measured faster than 2 on fr3_teddy 200 frames (1.46 -> 1.55 FPS end to end, compilation 26.6 -> 19.0 s; experiments/results/speed.md), the same where the map never fills.
capacity_growth: 4
# Initial keyframe-buffer capacity; doubled when full.
kf_capacity: 32
# Largest seeding cell in pixels: new Gaussians come from a quadtree of cells (udgs_jax/seeding.py), one Gaussian per cell.
insert_cell_max: 4
# Smallest seeding cell in pixels (insert_cell_max / insert_cell_min a power of two).
insert_cell_min: 2
# A seeding cell whose colour standard deviation exceeds this is split in four.
insert_color_tol: 0.05
# A seeding cell whose depth range exceeds this fraction of its median is split in four.
insert_depth_tol: 0.05
# Seed pixels without valid depth too, at the depth of their farthest valid neighbour (far walls beyond the sensor's range, shadows beside silhouettes).
insert_fill_holes: true
# Insert where rendered opacity is below this ...
insert_alpha: 0.5
# ... or where |D/alpha - D_obs| exceeds this fraction of D_obs.
insert_depth_err: 0.1
# Count a depth observation behind the map's surface (D_obs > D/alpha) as unexplained too; false: only one in front of it (a point seeded behind the surface is hidden from the view that seeds it).
insert_behind: true
# A depth disagreement (insert_depth_err) counts only where the map's render is also off in colour by more than this (mean absolute residual over the channels after an exposure gain, 5x5 box average; udgs_jax.seeding.insertion_mask), at keyframes where the prior is unreliable (q < mvs_keep_scale_q, as for mvs_reseat); 0 = off. Holes in the map (insert_alpha) are seeded either way.
insert_color_err: 0.0
# Apply insert_color_err at every keyframe, whatever the prior's reliability.
insert_color_all: false
# Densify (3DGS clone/split, udgs_jax/densify.py) at each keyframe the Gaussians whose average view-space gradient since the previous keyframe exceeds this (3DGS 2e-4; 0 = off).
densify_grad: 0.0
# A densified Gaussian projecting to at most this many pixels (std. dev.) in the new keyframe is cloned, a larger one split in two.
densify_split_px: 2.0
# At most this many Gaussians cloned or split per keyframe (largest gradients first; 0 = no cap).
densify_max_new: 0
# Opacity of new Gaussians (paper: 0.5; opaque seeds render right away).
init_opacity: 0.95
# Initial isotropic scale = this * cell size * depth / focal.
init_scale_mult: 0.6
# Gaussians observed in fewer than this many later frames are pruned (paper: 3) ...
prune_min_obs: 3
# ... once this many frames have passed since they were created.
prune_age: 6
# Prune Gaussians whose opacity falls below this (transparent).
prune_opacity: 0.05
# Prune Gaussians whose largest scale exceeds this fraction of the median depth (huge).
prune_max_scale: 0.1
# 'identity' or 'gt': the first pose (paper Sec. 4.4).
init_pose: identity
# Study tool, never a SLAM result: replace every tracked pose by the ground truth, to measure the map apart from the tracker.
oracle_poses: false
# PRNG seed (mapping view sampling).
seed: 0
# Show a progress bar.
progress: true
