"""SLAM configuration: one frozen (hashable) dataclass, static under ``jax.jit``.

Every key is documented in :data:`DOCS` (also printed by ``python -m experiments.tum
--help-config``). YAML files may set any subset; an unknown key is an error that names the
key and the closest known ones. Defaults follow the paper (Sec. 4) and MonoGS
(../shared/design/REFERENCE.md) except where a measurement here chose otherwise (noted).
"""
from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path
from typing import Any, Mapping, Optional, Union

# key -> documentation (kept next to the defaults below; test_slam_config checks that
# every field has an entry).
DOCS: dict[str, str] = {
    # -- depth --------------------------------------------------------------------------
    "depth_filter": "Apply the IQR outlier filter (paper Sec. 4.1) to each depth image before use.",
    "iqr_k": "IQR fence multiplier k: keep depth within [Q1 - k IQR, Q3 + k IQR].",
    "iqr_mode": "'local' (per-patch quartiles) or 'global' (whole image) IQR statistics.",
    "iqr_patch": "Patch size in pixels for the local IQR filter.",
    "depth_edge_mask": "Invalidate depth pixels whose log-depth difference to a 4-neighbour exceeds this per pixel at 640 px width (scaled with the image): the ramps a network or an interpolation predicts across silhouettes and sensor shadows (udgs_jax/depth/edges.py). 0 = off.",
    "min_depth": "Depth values below this (metres) are invalid.",
    "max_depth": "Depth values above this (metres) are invalid.",
    "align_depth": "Align each depth prediction to the map before use (beyond the paper): "
    "'none', 'scale' (robust median ratio) or 'scale_shift' (scale, then the mean offset on inliers).",
    "align_anchor_kfs": "Measure the alignment scale against the Gaussians of the first this many keyframes "
    "where they cover the view (the map's scale is theirs), else against the whole map (0 = whole map always).",
    "align_unanchored": "With align_anchor_kfs, a frame where the anchor keyframes are not in view: 'map' measures the "
    "scale against the whole map, 'hold' keeps the running scale (the network's own scale carries the map's).",
    "align_anchor_visible": "With align_anchor_kfs, measure against the anchor Gaussians only where they are the full map's visible surface (their depth within 5 % of the map's): rendered alone they also show through what later keyframes placed in front of them.",
    "align_gain": "The frame's log scale moves this fraction of the way from the running scale to its "
    "measurement (1 = each frame on its own, the measurement alone; smaller damps a runaway).",
    "align_max_step": "... by at most this much per frame in log scale (0 = unbounded).",
    "align_leak": "... and then decays by this fraction per frame towards the network's own scale (0 = no decay).",
    "align_shape_order": "With align_depth, also take out the prediction's low-order shape error against the map: "
    "a robust (Cauchy IRLS) fit of log(D_map / D) over the opaque pixels at the predicted pose to the image-centred "
    "polynomials of total degree 1 .. this in the normalised pixel coordinates (1: a tilt, 2: also the quadratic "
    "bend; udgs_jax.slam.tracking.measure_log_shape), the constant left to the scale; 0 = off. Measured worse "
    "with the simulated 0.08 prior on fr3_teddy (1.39 -> 1.47-1.85 cm ATE Sim(3), experiments/results/prior_study.md, "
    "2026-12-24 seventh): the keyframes then take on the first keyframes' bend.",
    "align_shape_first": "Take the shape error out before the scale is measured (the scale then sees the corrected prediction), else after.",
    "align_shape_max": "... the fitted log field clipped to +- this (a correction beyond it is the map's or the pose's error, not the prior's).",
    "prior_conf": "Per-pixel confidence of the depth prior weighting the geometric term: 'none', or 'map': "
    "agreement with the map's expected depth at the predicted pose where the map is opaque, "
    "w = 1 / (1 + (|D_map - D| / (prior_conf_tau D_map))^2).",
    "prior_conf_tau": "Relative depth disagreement at which a prior pixel's confidence is 0.5.",
    "lambda_adapt": "Set the colour/depth weight per frame by the prior's reliability q (mean confidence on "
    "opaque map pixels): the depth term weighs (1 - lambda_color) q (needs prior_conf 'map').",
    "geo_kernel": "Robust kernel of the geometric term in tracking (Adam) and mapping: 'l1' (the paper), "
    "'huber' or 'cauchy', both with the threshold geo_kernel_scale x the target depth (slope 1 beyond it "
    "for Huber; Cauchy's influence falls off beyond it). Gauss-Newton tracking keeps its own scale-adaptive "
    "thresholds and takes 'cauchy' as a Cauchy depth channel (Huber otherwise).",
    "geo_kernel_scale": "Threshold of geo_kernel as a fraction of the target depth.",
    # -- tracking -----------------------------------------------------------------------
    "track_iters": "Maximum Adam iterations per frame in tracking (0 disables tracking with either method: "
    "constant velocity only).",
    "track_min_iters": "Minimum tracking iterations before the early stop may trigger.",
    "track_stop_eps": "Early stop when the norm of the pose-tangent update falls below this.",
    "track_lr_trans": "Adam learning rate of the translation part rho of the pose tangent.",
    "track_lr_rot": "Adam learning rate of the rotation part theta of the pose tangent.",
    "track_lr_exposure": "Adam learning rate of the per-frame affine exposure (a, b): I' = exp(a) I + b. "
    "0 keeps it fixed: with it on, tracking's exposure absorbs the map's colour error and keyframes "
    "pass it on to mapping (measured: -2.3 dB on fr1_xyz, see experiments/results/map_fidelity.md).",
    "track_method": "Tracking optimiser: 'gn' (Levenberg-Marquardt on the per-pixel residuals of Eq. 10, "
    "Huber/IRLS, forward-mode Jacobian) or 'adam' (first order, track_iters iterations). 'gn' measured better with "
    "sensor depth (fr3_teddy 200 frames: ATE 0.61 -> 0.59 cm, PSNR 24.8 -> 25.1 dB, 0.68 -> 0.95 FPS; fr1_xyz 0.54 -> "
    "0.48 cm; experiments/results/map_fidelity.md section 5); the monocular overlay keeps 'adam' (its Cauchy kernel).",
    "track_gn_iters": "Maximum linearisations (renders with 6 pose tangents) per frame with track_method 'gn'.",
    "track_gn_eps": "'gn' stops when the norm of the pose step [rho (m), theta (rad)] falls below this.",
    "track_gn_rtol": "... or when an accepted step lowers the robust cost by less than this fraction.",
    "track_gn_fine_iters": "With track_scale < 1, 'gn' then refines at full resolution with at most this many "
    "linearisations (coarse to fine; 0 = off; the first is at the coarse result, so 2 is the least that moves it).",
    "track_gn_exposure": "'gn' estimates the affine exposure (a, b) with the pose (8x8 system), else keeps the previous "
    "frame's (6x6). Off as Adam's track_lr_exposure 0: solved per frame, it drifts with the map colours along their "
    "shared gauge (measured on fr1_xyz: (a, b) -> (-0.06, -0.06) in 30 frames, rendered PSNR -4 dB).",
    "track_rolling_shutter": "Rolling-shutter readout of the RGB camera as a fraction of the frame interval (top row "
    "first; negative: bottom row first; 0 = global shutter). 'gn' then models row v as seen at the pose moved by "
    "kappa(v) = R (v / H - 1/2) of the frame-to-frame motion, to first order through the pose Jacobian it already has; "
    "the pose is the middle row's. 'gn' only (Adam ignores it); mapping too with map_rolling_shutter.",
    "map_rolling_shutter": "The map models the same readout (track_rolling_shutter) wherever it is rendered: mapping "
    "draws each keyframe with every Gaussian at the pose of the row it falls on, moved along the keyframe's "
    "frame-to-frame motion (render's rs_twist), insertion seeds from the rows' poses, 'gn' tracking linearises that "
    "render (exact at any shift) and the evaluation renders each frame with its motion, so the map is fitted "
    "undistorted. Off: keyframes at one pose (the map carries their distortion) and tracking's first-order image model.",
    "track_lm_damping": "Initial Levenberg-Marquardt damping mu of (H + mu diag H) delta = -g (adapted per step).",
    "track_huber": "'gn' Huber threshold in robust standard deviations (1.4826 x median |r|, re-estimated at each "
    "linearisation, per colour / depth term; the first linearisations start at 4 and shrink to it): least squares "
    "inside, L1 (the tracking loss) beyond.",
    "track_scale": "Resolution factor of the tracking renders (1 = full; 0.5 = half width and height; "
    "coarse tracking is much cheaper on the CPU).",
    "track_block_low_pass": "With track_scale < 1, render the coarse tracking images with the screen-space low-pass of "
    "the full-resolution render block-averaged (projection.block_low_pass: 0.1375 px^2 at half resolution) instead of "
    "3DGS's 0.3 px^2, which blurs every splat more than the block-averaged frame is blurred and biases the pose "
    "(experiments/results/tracking_gn.md).",
    "track_geo_form": "Tracking's geometric residual: 'mapping' (mapping's D_hat - alpha D, each pixel weighted by "
    "its rendered opacity) or 'expected' (the expected depth D_hat / alpha - D, MonoGS's). 'mapping' with "
    "track_alpha_depth 0 measured against 'expected' with 0.95 (320x240, sensor depth): fr3_teddy 200 frames ATE "
    "SE(3) 1.03 -> 0.75 cm, Sim(3) scale 1.016 -> 1.009 (1.021 -> 1.015 as tracked), Sim(3) 0.574 -> 0.577 cm, "
    "+0.07 dB; fr1_xyz 0.296 -> 0.295 cm; fr1_xyz FastDepth 0.282 -> 0.285 cm; fr3_teddy with the simulated "
    "sim:absrel=0.08 prior (a simulation) 1.16 -> 1.02 cm (experiments/results/tracking_gn.md section 12).",
    "track_alpha_depth": "Tracking uses the depth term only where rendered opacity exceeds this (0: every valid "
    "depth pixel, which the 'mapping' residual weights by its opacity; MonoGS 0.95, with the 'expected' residual, "
    "whose division is ill-defined on half-covered pixels).",
    "rgb_grad_mult": "Tracking photometric mask: image gradient above this times its median (MonoGS 1.1).",
    "const_velocity": "Start tracking from the constant-velocity prediction (else from the previous pose).",
    "max_track_loss": "A frame whose final tracking loss exceeds this (or is not finite) is flagged as diverged.",
    "lost_agreement": "A frame is lost (then relocalised, udgs_jax/slam/relocalise.py) when less than this fraction "
    "of its valid pixels agrees with the map rendered at the tracked pose (0 = only the loss test).",
    "agree_color": "... a pixel agrees when covered (opacity > 0.5), its mean absolute colour error is below this ...",
    "agree_depth": "... and, where it has depth, its expected depth is within this fraction of it.",
    "reloc_candidates": "A lost frame is tracked again from this many best-agreeing keyframe poses (and the last "
    "good pose); 0 = no relocalisation (lost frames stay lost).",
    "lambda_color": "Weight lambda of the photometric term in Eq. 10 (1 - lambda on depth), tracking and mapping. "
    "0.7 measured best with sensor depth (fr3_teddy 200 frames: ATE 1.18 -> 0.69 cm, PSNR 23.4 -> 24.5 dB against 0.5; "
    "0.9 tracks as well but maps fr1_xyz 0.7 dB worse; experiments/results/map_fidelity.md section 4).",
    "track_lambda_color": "lambda of Eq. 10 in tracking alone (-1: lambda_color). 1 tracks on colour only, the prior shaping the map but not pulling the pose.",
    "kf_depth_fuse": "Once the next keyframe is mapped, a keyframe's depth target becomes the fused estimate "
    "(D + w D_map) / (1 + w), w = kf_fuse_weight x the opacity of the Gaussians other keyframes created "
    "(multi-view evidence), on pixels within kf_fuse_gate of each other; else the raw prediction.",
    "map_depth_fuse": "At each new keyframe, every Gaussian that is the map's visible surface at a pixel of it (its depth "
    "within 5 % of the rendered depth there, opacity > 0.5) and whose depth agrees with the keyframe's target within "
    "kf_fuse_gate moves along the keyframe's ray by 1 / (n + 1) of the log ratio, its size with it, n its keyframes so "
    "far (GaussianMap.n_fused): its distance becomes the running mean over the keyframes that saw it, so that the map "
    "averages the priors' per-frame shape errors instead of keeping the seeding keyframe's (mapping moves a Gaussian "
    "only millimetres per keyframe; udgs_jax.slam.new_keyframe.fuse_map_depth). On in the monocular overlay; off for "
    "sensor depth, whose error is no per-keyframe warp (fr3_teddy 200 frames: 0.509 -> 0.582 cm ATE Sim(3) with it; "
    "experiments/results/prior_study.md, 2026-12-24 seventh).",
    "kf_fuse_weight": "Weight of the map's depth relative to the prior's in kf_depth_fuse.",
    "kf_fuse_gate": "kf_depth_fuse only where the map's and the prior's depths differ by less than this fraction.",
    "kf_depth_mvs": "A new keyframe's depth (target and seeds) is its prior with the shape corrected by multi-view "
    "stereo against the previous keyframes at their tracked poses (udgs_jax.depth.multiview: a ZNCC depth sweep "
    "around the prior, the confident pixels spread by normalised convolution).",
    "mvs_sources": "Previous keyframes the sweep scores against (kf_depth_mvs); a pixel is kept where two agree.",
    "mvs_hypotheses": "Depth hypotheses of the sweep, evenly spaced in log over [1 / mvs_range, mvs_range] x the prior.",
    "mvs_range": "The sweep's largest factor between the true depth and the prior's.",
    "mvs_reduce": "The sweep runs on the images block-averaged by this factor (1 = full resolution).",
    "mvs_keep_scale_q": "The sweep corrects the prior's shape only (the median of its confident log-factors taken "
    "out, so that the tracked baseline's scale, which lags, does not pass into the keyframe) when the prior's "
    "reliability at the keyframe (q: the mean over the map's opaque pixels of 1 / (1 + (e / prior_conf_tau)^2), e the "
    "relative disagreement) is at least this; below it the sweep's scale is kept too (0 = always shape only, above 1 = "
    "never).",
    "mvs_reseat": "When a keyframe is swept again (kf_depth_mvs) and the prior is unreliable (below mvs_keep_scale_q), "
    "the Gaussians it seeded move along its rays to the corrected depth, their size with it; the resweep then runs "
    "before the new keyframe seeds, which sees the moved map.",
    "mvs_reseat_all": "mvs_reseat whatever the prior's reliability.",
    "mvs_reseat_min": "A Gaussian whose reseat factor is within exp(+-this) of 1 stays where it is.",
    "mvs_reseat_sigma": "The reseat follows the correction smoothed by a Gaussian of this fraction of the image "
    "width (0: each Gaussian follows its own pixel's depth).",
    "mvs_sigma": "Spread of the sweep's corrections, as a fraction of the image width (Gaussian sigma).",
    # -- keyframes ----------------------------------------------------------------------
    "kf_iou": "New keyframe when covisibility IoU with the last keyframe is below this (and kf_min_dist holds).",
    "kf_min_dist": "... and translation since the last keyframe exceeds this fraction of its median depth.",
    "kf_max_dist": "New keyframe whenever translation exceeds this fraction of the median depth.",
    "kf_max_interval": "New keyframe at the latest after this many frames (0 = no limit).",
    "window_size": "Keyframes in the local mapping window W_k.",
    "window_overlap_drop": "A window keyframe whose overlap coefficient with the new one is <= this is dropped.",
    "n_random_past": "Random past keyframes (outside the window) added to each mapping step, W_r (Eq. 11).",
    # -- mapping ------------------------------------------------------------------------
    "init_iters": "Map-only iterations on the first frame (paper Sec. 4.4).",
    "map_iters_kf": "Mapping iterations after each new keyframe. 10 with map_iters_frame 0 measured against 20 / 1 on fr3_teddy 200 frames: 1.58 -> 1.94-2.04 FPS, ATE 0.61 / 1.27 -> 0.61 / 1.03 cm (Sim(3) / SE(3)), PSNR 24.99 -> 24.81 dB; fr1_xyz 0.98 -> 1.13 FPS, ATE 0.475 -> 0.484 cm, PSNR 25.21 -> 25.20 (experiments/results/speed.md).",
    "map_iters_frame": "Mapping iterations after each non-keyframe (0: the map changes at keyframes and in the closing refinement only).",
    "final_refine_iters": "Iterations of a closing map refinement over views drawn from all keyframes "
    "(Gaussians only; MonoGS's colour refinement). Runs after the last frame, inside the timed run.",
    "map_views_per_iter": "Keyframes rendered per mapping iteration, sampled from W = W_k u W_r "
    "(a stochastic estimate of the sum in Eq. 11).",
    "map_latest_view": "Always include the newest keyframe in each mapping iteration.",
    "map_project_colors": "Clip the stored colours to [0, 1] after every mapping step (projected gradient): "
    "a colour pushed past the activation's clip has no gradient and stays a stuck sparkle.",
    "lr_means": "Adam learning rate of the Gaussian means (metres).",
    "lr_scales": "Adam learning rate of the log scales.",
    "lr_quats": "Adam learning rate of the rotation quaternions.",
    "lr_colors": "Adam learning rate of the colours.",
    "lr_opacity": "Adam learning rate of the opacity logits.",
    "final_refine_poses": "The closing refinement also refines every keyframe's pose (the first stays fixed for "
    "gauge), at rates falling linearly to zero: a photometric bundle adjustment over the whole map; each other frame "
    "then moves with the keyframes around it (its correction interpolated between the one before and the one after). "
    "Measured on fr3_teddy 200 frames: ATE 1.18 -> 0.97 cm and PSNR 23.4 -> 23.7 dB (map_fidelity.md section 4).",
    "final_retrack": "Before and after the closing refinement, every keyframe but the first is tracked again against "
    "the map at full resolution (the run's Gauss-Newton tracker with track_scale 1; nothing with track_method 'adam'; "
    "udgs_jax.slam.tracking.retrack_keyframes): a "
    "motion-only adjustment that brings each keyframe to the map's optimum before the refinement starts from it, and "
    "after it, where the refinement's decaying Adam steps left it; other frames move with the keyframes around them. "
    "Measured from one checkpoint per sequence (experiments/results/tracking_gn.md section 13): fr3_teddy 200 frames "
    "ATE SE(3) 0.748 -> 0.586 cm, Sim(3) 0.577 -> 0.510 cm, scale 1.0086 -> 1.0052, PSNR 24.91 -> 24.97 dB, at about 21 s "
    "more per run on the AMD host (20.8 s in a full run); fr1_xyz, fr3_long_office and the synthetic room at most 0.004 cm worse (the room "
    "0.017 cm better) and +0.05-0.14 dB. "
    "Re-tracked at track_scale 0.5 instead, the keyframes left the map's fit (1-3 dB lower keyframe PSNR on those three).",
    "lr_kf_pose_mult": "Window keyframe poses are refined at this times the tracking rates (MonoGS 0.5).",
    "optimize_kf_poses": "Refine the window keyframes' poses in mapping (the oldest stays fixed).",
    "isotropy_weight": "Weight of the isotropy regulariser mean|s - mean(s)|.",
    "map_alpha_depth": "Mapping depth term |D_hat - alpha D| uses every pixel with valid depth; "
    "set > 0 to further restrict it to rendered opacity above this.",
    "map_ssim_weight": "Weight of the D-SSIM term in the mapping colour loss, (1 - w) L1 + w (1 - SSIM) "
    "(3DGS uses 0.2; 0 = the paper's L1).",
    "map_coverage_weight": "Weight (metres per unit) of the coverage term mean(1 - alpha) on valid-depth pixels in mapping.",
    # -- Gaussians ----------------------------------------------------------------------
    "capacity": "Initial Gaussian capacity (static shapes); multiplied by capacity_growth (with one re-jit of each step) when full.",
    "capacity_growth": "Factor by which a full Gaussian map grows (an integer >= 2; beyond 65536 slots it doubles, udgs_jax.gaussians.FAST_GROWTH_LIMIT). Each new capacity compiles every jitted step again: 4 measured faster than 2 on fr3_teddy 200 frames (1.46 -> 1.55 FPS end to end, compilation 26.6 -> 19.0 s; experiments/results/speed.md), the same where the map never fills.",
    "kf_capacity": "Initial keyframe-buffer capacity; doubled when full.",
    "insert_cell_max": "Largest seeding cell in pixels: new Gaussians come from a quadtree of cells "
    "(udgs_jax/seeding.py), one Gaussian per cell.",
    "insert_cell_min": "Smallest seeding cell in pixels (insert_cell_max / insert_cell_min a power of two).",
    "insert_color_tol": "A seeding cell whose colour standard deviation exceeds this is split in four.",
    "insert_depth_tol": "A seeding cell whose depth range exceeds this fraction of its median is split in four.",
    "insert_fill_holes": "Seed pixels without valid depth too, at the depth of their farthest valid neighbour "
    "(far walls beyond the sensor's range, shadows beside silhouettes).",
    "insert_alpha": "Insert where rendered opacity is below this ...",
    "insert_depth_err": "... or where |D/alpha - D_obs| exceeds this fraction of D_obs.",
    "insert_color_err": "A depth disagreement (insert_depth_err) counts only where the map's render is also off "
    "in colour by more than this (mean absolute residual over the channels after an exposure gain, 5x5 box "
    "average; udgs_jax.seeding.insertion_mask), at keyframes where the prior is unreliable (q < mvs_keep_scale_q, "
    "as for mvs_reseat); 0 = off. Holes in the map (insert_alpha) are seeded either way.",
    "insert_color_all": "Apply insert_color_err at every keyframe, whatever the prior's reliability.",
    "insert_behind": "Count a depth observation behind the map's surface (D_obs > D/alpha) as unexplained too; "
    "false: only one in front of it (a point seeded behind the surface is hidden from the view that seeds it).",
    "densify_grad": "Densify (3DGS clone/split, udgs_jax/densify.py) at each keyframe the Gaussians whose "
    "average view-space gradient since the previous keyframe exceeds this (3DGS 2e-4; 0 = off).",
    "densify_split_px": "A densified Gaussian projecting to at most this many pixels (std. dev.) in the "
    "new keyframe is cloned, a larger one split in two.",
    "densify_max_new": "At most this many Gaussians cloned or split per keyframe (largest gradients first; 0 = no cap).",
    "init_opacity": "Opacity of new Gaussians (paper: 0.5; opaque seeds render right away).",
    "init_scale_mult": "Initial isotropic scale = this * cell size * depth / focal.",
    "prune_min_obs": "Gaussians observed in fewer than this many later frames are pruned (paper: 3) ...",
    "prune_age": "... once this many frames have passed since they were created.",
    "prune_opacity": "Prune Gaussians whose opacity falls below this (transparent).",
    "prune_max_scale": "Prune Gaussians whose largest scale exceeds this fraction of the median depth (huge).",
    # -- run ----------------------------------------------------------------------------
    "init_pose": "'identity' or 'gt': the first pose (paper Sec. 4.4).",
    "oracle_poses": "Study tool, never a SLAM result: replace every tracked pose by the ground truth, "
    "to measure the map apart from the tracker.",
    "seed": "PRNG seed (mapping view sampling).",
    "progress": "Show a progress bar.",
}


@dataclasses.dataclass(frozen=True)
class SlamConfig:
    depth_filter: bool = True
    iqr_k: float = 1.5
    iqr_mode: str = "local"
    iqr_patch: int = 32
    depth_edge_mask: float = 0.0
    min_depth: float = 0.1
    max_depth: float = 10.0
    align_depth: str = "none"
    align_anchor_kfs: int = 0
    align_anchor_visible: bool = True
    align_unanchored: str = "map"
    align_gain: float = 1.0
    align_max_step: float = 0.0
    align_leak: float = 0.0
    align_shape_order: int = 0
    align_shape_max: float = 0.15
    align_shape_first: bool = False
    prior_conf: str = "none"
    prior_conf_tau: float = 0.1
    lambda_adapt: bool = False
    geo_kernel: str = "l1"
    geo_kernel_scale: float = 0.05

    track_iters: int = 25
    track_min_iters: int = 5
    track_stop_eps: float = 1e-4
    track_lr_trans: float = 0.002
    track_lr_rot: float = 0.003
    track_lr_exposure: float = 0.0
    track_method: str = "gn"
    track_gn_iters: int = 8
    track_gn_eps: float = 5e-4
    track_gn_rtol: float = 1e-3
    track_gn_fine_iters: int = 0
    track_gn_exposure: bool = False
    track_rolling_shutter: float = 0.0
    map_rolling_shutter: bool = True
    track_lm_damping: float = 1e-3
    track_huber: float = 0.5
    track_scale: float = 0.5
    track_block_low_pass: bool = False
    track_alpha_depth: float = 0.0
    track_geo_form: str = "mapping"
    rgb_grad_mult: float = 1.1
    const_velocity: bool = True
    max_track_loss: float = 1.0
    lost_agreement: float = 0.3
    agree_color: float = 0.1
    agree_depth: float = 0.25
    reloc_candidates: int = 3
    lambda_color: float = 0.7
    track_lambda_color: float = -1.0
    kf_depth_fuse: bool = False
    kf_fuse_weight: float = 1.0
    kf_fuse_gate: float = 0.2
    map_depth_fuse: bool = False
    kf_depth_mvs: bool = False
    mvs_sources: int = 3
    mvs_hypotheses: int = 48
    mvs_range: float = 3.0
    mvs_sigma: float = 0.06
    mvs_reduce: int = 1
    mvs_keep_scale_q: float = 0.45
    mvs_reseat: bool = False
    mvs_reseat_sigma: float = 0.0
    mvs_reseat_all: bool = False
    mvs_reseat_min: float = 0.0

    kf_iou: float = 0.9
    kf_min_dist: float = 0.05
    kf_max_dist: float = 0.08
    kf_max_interval: int = 10
    window_size: int = 8
    window_overlap_drop: float = 0.3
    n_random_past: int = 2

    init_iters: int = 60
    map_iters_kf: int = 10
    map_iters_frame: int = 0
    final_refine_iters: int = 200
    final_refine_poses: bool = True
    final_retrack: bool = True
    map_views_per_iter: int = 2
    map_latest_view: bool = True
    map_project_colors: bool = True
    lr_means: float = 0.0005
    lr_scales: float = 0.005
    lr_quats: float = 0.001
    lr_colors: float = 0.0025
    lr_opacity: float = 0.05
    lr_kf_pose_mult: float = 0.5
    optimize_kf_poses: bool = False
    isotropy_weight: float = 10.0
    map_alpha_depth: float = 0.0
    map_coverage_weight: float = 0.5
    map_ssim_weight: float = 0.2

    capacity: int = 16384
    capacity_growth: int = 4
    kf_capacity: int = 32
    insert_cell_max: int = 4
    insert_cell_min: int = 2
    insert_color_tol: float = 0.05
    insert_depth_tol: float = 0.05
    insert_fill_holes: bool = True
    insert_alpha: float = 0.5
    insert_depth_err: float = 0.1
    insert_behind: bool = True
    insert_color_err: float = 0.0
    insert_color_all: bool = False
    densify_grad: float = 0.0
    densify_split_px: float = 2.0
    densify_max_new: int = 0
    init_opacity: float = 0.95
    init_scale_mult: float = 0.6
    prune_min_obs: int = 3
    prune_age: int = 6
    prune_opacity: float = 0.05
    prune_max_scale: float = 0.1

    init_pose: str = "identity"
    oracle_poses: bool = False
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        if self.align_depth not in ("none", "scale", "scale_shift"):
            raise ValueError(f"align_depth must be none, scale or scale_shift, got {self.align_depth!r}")
        if self.geo_kernel not in ("l1", "huber", "cauchy"):
            raise ValueError(f"geo_kernel must be l1, huber or cauchy, got {self.geo_kernel!r}")
        if self.prior_conf not in ("none", "map"):
            raise ValueError(f"prior_conf must be none or map, got {self.prior_conf!r}")
        if self.lambda_adapt and self.prior_conf == "none":
            raise ValueError("lambda_adapt needs prior_conf 'map' (the reliability is the mean confidence)")
        if not 0 < self.align_gain <= 1 or self.align_max_step < 0 or self.align_anchor_kfs < 0:
            raise ValueError("align_gain must be in (0, 1], align_max_step and align_anchor_kfs >= 0")
        if not 0 <= self.align_shape_order <= 3 or self.align_shape_max <= 0:
            raise ValueError(f"align_shape_order must be in 0 .. 3 and align_shape_max > 0, got "
                             f"{self.align_shape_order!r}, {self.align_shape_max!r}")
        if not 0 <= self.align_leak < 1:
            raise ValueError(f"align_leak must be in [0, 1), got {self.align_leak!r}")
        if not (self.geo_kernel_scale > 0 and self.prior_conf_tau > 0 and self.kf_fuse_gate > 0 and self.kf_fuse_weight >= 0):
            raise ValueError("geo_kernel_scale, prior_conf_tau, kf_fuse_gate must be > 0 and kf_fuse_weight >= 0")
        if self.mvs_sources < 2 or self.mvs_hypotheses < 5 or not self.mvs_range > 1 or not self.mvs_sigma > 0 \
                or self.mvs_reduce < 1:
            raise ValueError("mvs_sources must be >= 2, mvs_hypotheses >= 5, mvs_range > 1, mvs_sigma > 0, mvs_reduce >= 1")
        if self.align_unanchored not in ("map", "hold"):
            raise ValueError(f"align_unanchored must be map or hold, got {self.align_unanchored!r}")
        if not self.depth_edge_mask >= 0:
            raise ValueError(f"depth_edge_mask must be >= 0 (0 = off), got {self.depth_edge_mask}")
        if self.iqr_mode not in ("local", "global"):
            raise ValueError(f"iqr_mode must be local or global, got {self.iqr_mode!r}")
        if self.init_pose not in ("identity", "gt"):
            raise ValueError(f"init_pose must be identity or gt, got {self.init_pose!r}")
        if self.window_size < 2:
            raise ValueError("window_size must be >= 2")
        if self.track_geo_form not in ("mapping", "expected"):
            raise ValueError(f"track_geo_form must be mapping or expected, got {self.track_geo_form!r}")
        if self.track_method not in ("gn", "adam"):
            raise ValueError(f"track_method must be gn or adam, got {self.track_method!r}")
        if self.track_gn_iters < 1 or not self.track_huber > 0:
            raise ValueError("track_gn_iters must be >= 1 and track_huber > 0")
        if not 0 < self.track_scale <= 1:
            raise ValueError("track_scale must be in (0, 1]")
        for k in ("track_iters", "init_iters", "map_iters_kf", "map_iters_frame", "final_refine_iters", "capacity", "kf_capacity"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be >= 0")
        if not (self.track_lambda_color == -1 or 0 <= self.track_lambda_color <= 1):
            raise ValueError(f"track_lambda_color must be -1 (lambda_color) or in [0, 1], got {self.track_lambda_color!r}")
        if not (isinstance(self.capacity_growth, int) and self.capacity_growth >= 2):
            raise ValueError(f"capacity_growth must be an integer >= 2, got {self.capacity_growth!r}")

    @property
    def lambda_track(self) -> float:
        """The photometric weight of Eq. 10 in tracking (``track_lambda_color``, else ``lambda_color``)."""
        return self.lambda_color if self.track_lambda_color < 0 else self.track_lambda_color

    @property
    def map_readout(self) -> float:
        """The rolling-shutter readout the map models (``track_rolling_shutter`` with
        ``map_rolling_shutter``), 0 for a global-shutter map."""
        return float(self.track_rolling_shutter) if self.map_rolling_shutter else 0.0

    def replace(self, **kw: Any) -> "SlamConfig":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _coerce(name: str, value: Any) -> Any:
    field = {f.name: f for f in dataclasses.fields(SlamConfig)}[name]
    default = field.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"config key {name!r} must be true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not float(value).is_integer():
            raise ValueError(f"config key {name!r} must be an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool):
            raise ValueError(f"config key {name!r} must be a number, got {value!r}")
        return float(value)
    return str(value)


def config_from_dict(d: Mapping[str, Any], base: Optional[SlamConfig] = None) -> SlamConfig:
    """A config from ``d`` over ``base`` (default: the defaults). Unknown keys raise."""
    names = [f.name for f in dataclasses.fields(SlamConfig)]
    for k in d:
        if k not in names:
            close = difflib.get_close_matches(k, names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(f"unknown config key {k!r}{hint}")
    base = base or SlamConfig()
    return base.replace(**{k: _coerce(k, v) for k, v in d.items()})


#: The monocular overlay: what a run whose depth comes from a network (anything but the
#: sensor; the simulated ``sim:`` prior too, as it stands in for one) gets on top of its
#: config file, before the command line's ``--set``. Chosen by experiments.prior_study
#: (experiments/results/prior_study.md); each setting and why:
MONOCULAR: dict[str, Any] = {
    # All measured together against the default configuration with FastDepth at 320x240
    # (fr1_xyz 37 frames: 7.15 -> 0.66 cm ATE Sim(3) without lambda_color, Gaussians 62k -> 23k;
    # fr3_teddy 60 frames: 5.38 -> 4.02 cm with it, PSNR 19.6 -> 25.2 dB).
    # A network's scale changes from frame to frame (FastDepth: std of log scale 0.27 / 0.30
    # on fr1_xyz / fr3_teddy), so each prediction is scaled onto the map; the estimate is
    # anchored to the first keyframes' Gaussians, damped and bounded per frame: the
    # unanchored per-frame median ratio ran away on fr3_teddy (26 cm, slam_grid.md).
    "align_depth": "scale",
    "align_anchor_kfs": 3,
    "align_gain": 0.3,
    "align_max_step": 0.02,
    # No map-agreement weights on the prior (prior_conf "map", lambda_adapt): they weigh the
    # prior down wherever the map disagrees, so an error the map has taken on is confirmed
    # rather than corrected (experiments/results/prior_study.md, 2026-12-22: fr3_teddy, simulated
    # prior at AbsRel 0.08, 2.05 -> 1.33 cm and +0.4 dB without them; fr1_xyz FastDepth 0.339 ->
    # 0.335 cm, 25.50 dB both; fr1_xyz simulated 0.318 -> 0.316 cm). The prior's reliability q
    # is still measured: it picks whose scale the depth sweep keeps (mvs_keep_scale_q).
    # gross prior errors (FastDepth's aligned AbsRel 0.3-0.8) must not pull the pose or the map
    "geo_kernel": "cauchy",
    # a keyframe's depth target becomes the prior fused with the multi-view map
    "kf_depth_fuse": True,
    # ... and the map's Gaussians that a new keyframe sees take its depth into a running mean
    # (mapping alone moves them by millimetres per keyframe: each kept the warp of the
    # keyframe that seeded it). Simulated 0.08 prior, 320x240, seeds 0 / 1 / 2 (experiments/
    # results/prior_study.md, 2026-12-24 seventh): fr3_teddy 1.022 / 0.547 / 1.392 -> 0.923 /
    # 0.584 / 1.050 cm, PSNR within 0.02 dB; fr1_xyz 0.364 / 0.297 / 0.292 -> 0.294 / 0.288 /
    # 0.293 cm, +0.35-0.58 dB; fr1_xyz FastDepth 0.283 -> 0.281 cm, 24.88 -> 24.98 dB.
    # fr3_teddy FastDepth, a failure either way: 11.25 -> 14.23 cm Sim(3), 18.97 -> 15.34 cm
    # SE(3), scale 1.39 -> 1.12
    "map_depth_fuse": True,
    # ... and, before that, the prior with its shape corrected by a depth sweep against the
    # neighbouring keyframes (experiments/results/multiview.md: fr3_teddy 60 frames 6.5 ->
    # 2.5 cm and 23.7 -> 27.5 dB, fr1_xyz 0.56 -> 0.52 cm and 20.5 -> 23.8 dB; over all 200
    # fr3_teddy frames a failure with it and without it, 19.4 against 17.8 cm)
    "kf_depth_mvs": True,
    # when the sweep corrects an unreliable prior's keyframe (q < mvs_keep_scale_q), the
    # Gaussians that keyframe seeded at the old depth follow it, instead of leaving the
    # mapping to pull them there or to seed a second surface (experiments/results/
    # prior_study.md, 2026-12-22 third: fr1_xyz FastDepth 0.335 -> 0.320 cm, 25.50 -> 25.61 dB,
    # 24.8k -> 21.6k Gaussians; fr3_teddy simulated 0.08 1.36 -> 1.33 cm. Reseating a reliable
    # prior's keyframes too cost 0.1 cm and 0.3 dB there: the sweep's noise moved good seeds)
    "mvs_reseat": True,
    # a network's depth is off the map by tens of percent where the map is right (FastDepth:
    # aligned AbsRel 0.3-0.8), so a 25 % depth test judged the prior, not the pose, and
    # dropped frames whose colour agreed (fr3_teddy FastDepth with mvs_reseat: 91 of 200 frames
    # lost at 0.25, none at 1.0); at 1.0 a depth off by more than 2x still fails the frame
    "agree_depth": 1.0,
    # a prediction has a value everywhere: across silhouettes and what the sensor cannot see
    # (Kinect shadows) it ramps from the near surface to the far one, inside the IQR filter's
    # fences, and those ramps seeded floaters. Masking pixels whose log depth changes by more
    # than 0.03 per pixel at 640 px (experiments/results/prior_study.md, 2026-12-23), fr3_teddy
    # 200 frames: simulated prior with only the holes filled 1.11 -> 0.65 cm and 72.8k -> 52.2k
    # Gaussians (sensor run 0.57 cm, 60.8k); simulated 0.08 prior 1.33 -> 0.86 cm, 81.5k ->
    # 48.6k; FastDepth 31.0 -> 20.7 cm (still a failure), 114k -> 95.5k; fr1_xyz FastDepth
    # 0.320 -> 0.285 cm (-0.8 dB: one view whose bottom rows no keyframe covered), simulated
    # 0.08 0.316 -> 0.361 cm. 0.02 was better on the filled-only prior (0.58 cm), worse on the
    # 0.08 one (1.09 cm), and takes 3x as many of FastDepth's pixels. Not in the sensor default:
    # a sensor's silhouettes are steps, and the two sequences disagreed (0.02: fr3_teddy 0.574
    # -> 0.508 cm, fr1_xyz 0.296 -> 0.307 cm)
    "depth_edge_mask": 0.03,
    # seed new Gaussians only where the prior disagrees with the map by > 35 % (at 10 % the
    # map grew to 2.5-4x the sensor run's: every frame's shape error looked like new surface;
    # 0.25 -> 0.35 with GN tracking (Huber depth channel): fr3_teddy 200 frames, simulated prior,
    # 2.11 -> 1.96 cm and 102k -> 86k Gaussians; fr1_xyz FastDepth 0.344 -> 0.336 cm,
    # 29.7k -> 24.6k, -0.3 dB; experiments/results/multiview.md, last section)
    "insert_depth_err": 0.35,
    # ... and, at a keyframe whose prior is unreliable (q < mvs_keep_scale_q), only where the
    # map's colour is off too (mean |residual| > 0.05 after an exposure gain): a prediction
    # off a map that already renders the frame is more likely the prediction's error than new
    # surface (experiments/results/prior_study.md, 2026-12-23 second): fr3_teddy 200 frames,
    # FastDepth 20.7 -> 14.4 cm, 95.5k -> 74.3k Gaussians, 19.60 -> 21.31 dB; simulated 0.3
    # prior 2.63 -> 2.73 cm, 94.6k -> 63.9k; fr1_xyz FastDepth 0.285 -> 0.283 cm, 20.3k ->
    # 18.2k; simulated 0.3 0.687 -> 0.694 cm, 24.8k -> 19.2k. At every keyframe
    # (insert_color_all) the reliable simulated 0.08 prior lost 0.86 -> 1.10 cm on fr3_teddy;
    # gated, it is unchanged. 0.10 cost fr1_xyz FastDepth 0.06 cm
    "insert_color_err": 0.05,
    # colour carries more of Eq. 10 (measured on fr3_teddy 60 frames: 5.53 -> 4.02 cm)
    "lambda_color": 0.8,
    # Gauss-Newton tracking (with the camera's rolling shutter, as for sensor depth, and
    # geo_kernel's Cauchy depth channel) against Adam, 320x240 (experiments/results/
    # multiview.md, last section): fr1_xyz FastDepth 0.58 -> 0.34 cm ATE Sim(3); fr3_teddy
    # FastDepth the same over the first 60 frames (2.72 -> 2.78 cm; with a Huber depth channel
    # GN had 3.97), both breaking down after frame 80; fr3_teddy 200 frames with the simulated
    # UniDepth-class prior 2.63 -> 2.56 cm, 106k -> 88k Gaussians, 0.77 -> 0.99 FPS
    "track_method": "gn",
    # 20 mapping iterations per keyframe and 1 per frame: the sensor default's 10 / 0 let the
    # map grow 1.6x and lost 1.6 cm on fr3_teddy with the simulated UniDepth-class prior
    "map_iters_kf": 20,
    "map_iters_frame": 1,
    # a network's prior seeds more Gaussians than sensor depth (fr1_xyz: 13.7k + 3.5k by the
    # second keyframe, 25-30k at the end; fr3_teddy 86-160k), so the map starts at the
    # capacity it reaches anyway: one compilation of each step less (fr1_xyz 24.0 -> 13.2 s)
    "capacity": 65536,
}


def is_monocular_source(depth: str) -> bool:
    """Whether a depth source text (experiments.tum ``--depth``) is a prediction rather than
    the sensor: the monocular overlay applies (:data:`MONOCULAR`)."""
    return depth.strip().lower() != "sensor"


def load_config(path: Optional[Union[str, Path]] = None, overrides: Optional[Mapping[str, Any]] = None,
                monocular: bool = False) -> SlamConfig:
    """Load a YAML config (a flat mapping of keys of :class:`SlamConfig`), then with
    ``monocular`` the overlay :data:`MONOCULAR`, then the overrides."""
    import yaml

    cfg = SlamConfig()
    if path is not None:
        with open(path, "r", encoding="utf-8") as f:
            data = yaml.safe_load(f) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a config file must be a mapping of keys to values")
        try:
            cfg = config_from_dict(data, cfg)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    if monocular:
        cfg = config_from_dict(MONOCULAR, cfg)
    if overrides:
        cfg = config_from_dict(overrides, cfg)
    return cfg


def to_yaml(cfg: Optional[SlamConfig] = None, header: str = "") -> str:
    """``cfg`` (default: the defaults) as a YAML config, each key under its documentation."""
    import yaml

    cfg = cfg or SlamConfig()
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    for f in dataclasses.fields(SlamConfig):
        lines.append(f"# {DOCS[f.name]}")
        lines.append(yaml.safe_dump({f.name: getattr(cfg, f.name)}, default_flow_style=False).strip())
    return "\n".join(lines) + "\n"


def describe() -> str:
    """Every key with its default and documentation (for --help-config and the README)."""
    lines = []
    for f in dataclasses.fields(SlamConfig):
        lines.append(f"{f.name} (default {f.default!r}): {DOCS[f.name]}")
    return "\n".join(lines)
