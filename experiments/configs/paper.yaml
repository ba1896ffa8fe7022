# The paper's settings (Sec. 4) with MonoGS's defaults where the paper is silent (../shared/design/REFERENCE.md):
# Adam tracking at full resolution with exposure, lambda 0.9, 30 mapping iterations per keyframe with keyframe-pose
# refinement, plain L1, a 4-pixel insertion grid at opacity 0.5 with no depth-hole filling. Kept to reproduce the
# paper's setup; experiments/configs/default.yaml is faster and more accurate on these machines.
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
# Align each depth prediction to the map before use (beyond the paper): 'none', 'scale' (robust median ratio) or 'scale_shift' (scale, then least-squares shift on inliers).
align_depth: none
# Maximum Adam iterations per frame in tracking (0 disables tracking with either method: constant velocity only).
track_iters: 40
# Minimum tracking iterations before the early stop may trigger.
track_min_iters: 5
# Early stop when the norm of the pose-tangent update falls below this.
track_stop_eps: 0.0001
# Adam learning rate of the translation part rho of the pose tangent.
track_lr_trans: 0.002
# Adam learning rate of the rotation part theta of the pose tangent.
track_lr_rot: 0.003
# Adam learning rate of the per-frame affine exposure (a, b): I' = exp(a) I + b. 0 keeps it fixed: with it on, tracking's exposure absorbs the map's colour error and keyframes pass it on to mapping (measured: -2.3 dB on fr1_xyz, see experiments/results/map_fidelity.md).
track_lr_exposure: 0.01
# Tracking optimiser: 'gn' (Levenberg-Marquardt on the per-pixel residuals of Eq. 10, Huber/IRLS, forward-mode Jacobian) or 'adam' (first order, track_iters iterations).
track_method: adam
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
# Initial Levenberg-Marquardt damping mu of (H + mu diag H) delta = -g (adapted per step).
track_lm_damping: 0.001
# 'gn' Huber threshold in robust standard deviations (1.4826 x median |r|, re-estimated at each linearisation, per colour / depth term; the first linearisations start at 4 and shrink to it): least squares inside, L1 (the tracking loss) beyond.
track_huber: 0.5
# Resolution factor of the tracking renders (1 = full; 0.5 = half width and height; coarse tracking is much cheaper on the CPU).
track_scale: 1.0
# With track_scale < 1, render the coarse tracking images with the screen-space low-pass of the full-resolution render block-averaged (projection.block_low_pass: 0.1375 px^2 at half resolution) instead of 3DGS's 0.3 px^2, which blurs every splat more than the block-averaged frame is blurred and biases the pose (experiments/results/tracking_gn.md).
track_block_low_pass: false
# Tracking uses the depth term only where rendered opacity exceeds this (MonoGS 0.95).
track_alpha_depth: 0.95
# MonoGS's geometric residual (the expected depth), with its 0.95 threshold.
track_geo_form: expected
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
# Weight lambda of the photometric term in Eq. 10 (1 - lambda on depth).
lambda_color: 0.9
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
init_iters: 100
# Mapping iterations after each new keyframe.
map_iters_kf: 30
# Mapping iterations after each non-keyframe.
map_iters_frame: 2
# Iterations of a closing map refinement over views drawn from all keyframes (Gaussians only; MonoGS's colour refinement). Runs after the last frame, inside the timed run.
final_refine_iters: 0
# No closing re-tracking of the keyframes (a step of this codebase, not the paper's).
final_retrack: false
# Keyframes rendered per mapping iteration, sampled from W = W_k u W_r (a stochastic estimate of the sum in Eq. 11).
map_views_per_iter: 2
# Always include the newest keyframe in each mapping iteration.
map_latest_view: true
# Clip the stored colours to [0, 1] after every mapping step (projected gradient): a colour pushed past the activation's clip has no gradient and stays a stuck sparkle.
map_project_colors: false
# Adam learning rate of the Gaussian means (metres).
lr_means: 0.0005
# Adam learning rate of the log scales.
lr_scales: 0.005
# Adam learning rate of the rotation quaternions.
lr_quats: 0.001
# Adam learning rate of the colours.
lr_colors: 0.01
# Adam learning rate of the opacity logits.
lr_opacity: 0.05
# Window keyframe poses are refined at this times the tracking rates (MonoGS 0.5).
lr_kf_pose_mult: 0.5
# Refine the window keyframes' poses in mapping (the oldest stays fixed).
optimize_kf_poses: true
# Weight of the isotropy regulariser mean|s - mean(s)|.
isotropy_weight: 10.0
# Mapping depth term |D_hat - alpha D| uses every pixel with valid depth; set > 0 to further restrict it to rendered opacity above this.
map_alpha_depth: 0.0
# Weight (metres per unit) of the coverage term mean(1 - alpha) on valid-depth pixels in mapping.
map_coverage_weight: 0.5
# Weight of the D-SSIM term in the mapping colour loss, (1 - w) L1 + w (1 - SSIM) (3DGS uses 0.2; 0 = the paper's L1).
map_ssim_weight: 0.0
# Initial Gaussian capacity (static shapes); doubled (with one re-jit) when full.
capacity: 16384
# Initial keyframe-buffer capacity; doubled when full.
kf_capacity: 32
# Largest seeding cell in pixels: new Gaussians come from a quadtree of cells (udgs_jax/seeding.py), one Gaussian per cell.
insert_cell_max: 4
# Smallest seeding cell in pixels (insert_cell_max / insert_cell_min a power of two).
insert_cell_min: 4
# A seeding cell whose colour standard deviation exceeds this is split in four.
insert_color_tol: 0.05
# A seeding cell whose depth range exceeds this fraction of its median is split in four.
insert_depth_tol: 0.05
# Seed pixels without valid depth too, at the depth of their farthest valid neighbour (far walls beyond the sensor's range, shadows beside silhouettes).
insert_fill_holes: false
# Insert where rendered opacity is below this ...
insert_alpha: 0.5
# ... or where |D/alpha - D_obs| exceeds this fraction of D_obs.
insert_depth_err: 0.1
# Densify (3DGS clone/split, udgs_jax/densify.py) at each keyframe the Gaussians whose average view-space gradient since the previous keyframe exceeds this (3DGS 2e-4; 0 = off).
densify_grad: 0.0
# A densified Gaussian projecting to at most this many pixels (std. dev.) in the new keyframe is cloned, a larger one split in two.
densify_split_px: 2.0
# At most this many Gaussians cloned or split per keyframe (largest gradients first; 0 = no cap).
densify_max_new: 0
# Opacity of new Gaussians (paper: 0.5; opaque seeds render right away).
init_opacity: 0.5
# Initial isotropic scale = this * cell size * depth / focal.
init_scale_mult: 0.5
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
