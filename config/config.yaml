# gs-realblur: the embedded demo (CPU-sized). `snakemake --cores 2` builds it with no data of yours.
# Every key is checked against workflow/schemas/config.schema.yaml at start-up.

# The scene sheet: one row per capture (scene, sharp, blurry, notes).
scenes: config/scenes.tsv

# Per-scene settings: <this folder>/<scene>.yaml is merged over this config for that scene's jobs only
# (editing it reruns only that scene's jobs and the dataset rules after them). It may set only:
#   extract.* (downscale, held_out_every, sharp.*, blurry.*), reconstruct.camera_model, .max_image_size,
#   .matching, .min_registered_share, estimate_pose.ratio, .max_error_px, .min_inliers, .min_inlier_ratio,
#   .min_registered_share, train_3dgs.max_steps, .gate_psnr, sharding.frame_shards
# (workflow/schemas/scene_overrides.schema.yaml). frame_shards: the sheet's column wins over the file,
# the file over sharding.frame_shards below. No folder or no file: the scene takes this config as it is.
scene_overrides: config/scenes

# Per-frame stages (estimate_pose, refine_bpr, render, score) run as this many jobs per scene, each on
# every n-th blurry frame, merged before filter: a long capture spreads over several cluster nodes. The
# results do not depend on it. A column frame_shards in the scene sheet sets it for one scene.
sharding:
  frame_shards: 1

# The synthetic demo capture (rule demo_capture), used by scene-sheet rows whose sharp/blurry paths are
# results/demo/<name>/sharp.mp4 and results/demo/<name>/blurry.mp4.
demo:
  seed: 0               # the scene named "demo" uses this seed; other demo names mix their name in
  width: 320
  height: 240
  hfov_deg: 60.0
  sharp_frames: 60      # gimbal video length
  blurry_frames: 40     # handheld video length
  blur_samples: 64      # renders averaged per blurry frame (linear RGB)
  blur_min_px: 4.0      # blur length of each blurry frame is drawn in [min, max] pixels
  blur_max_px: 20.0
  sharp_supersample: 2  # n x n rays per pixel for the sharp video (anti-aliasing)
  shot_noise: 0.002     # variance per unit linear intensity
  read_noise: 0.002     # standard deviation, linear
  fps: 30.0
  crf: 12               # H.264 quality (lower = better)
  texture_px_per_m: 80.0   # texel density of the photo textures
  # real-camera effects, off by default (src/gsrealblur/capture/demo.py): rolling shutter, tone curve, clipping
  rolling_shutter_ms: 0.0  # readout time of the handheld pass, top row to bottom row (phones: ~10-30); 0 = global
  exposure_ms: 16.0        # the handheld exposure the shake spans (with rolling_shutter_ms)
  tone_curve: srgb         # srgb | gamma22 | filmic (a phone-like S-curve)
  highlight_gain: 1.0      # linear gain before the tone curve; above 1, highlights clip

# The capture check (rule check_capture, `gsrealblur check-capture SHARP BLURRY`): a report per scene,
# results/scenes/<scene>/capture_check.md, built first. Warnings only; it changes nothing downstream.
check_capture:
  sample_points: 16             # places sampled per capture (a video is sought there)
  run_length: 3                 # consecutive frames decoded at each place
  analysis_side: 960            # analysed with the long side at most this (area filter)
  max_exposure_stops: 0.5       # warn: blurry pass this many stops darker/brighter than the sharp one
  max_white_balance_shift: 0.1  # warn: grey-world red/green or blue/green ratio off 1 by more
  min_sharpness_ratio: 1.25     # warn: sharp pass's median sharpness below this x the blurry pass's
  min_sharpness: 10.0           # warn: sharp pass's median sharpness below this (at analysis_side)
  max_scale_jitter: 0.004       # warn of stabilisation cropping: frame-to-frame scale steps jitter more
  min_sharp_frames: 20          # warn: fewer sharp frames to train 3DGS on (after extract's selection and held-out split)
  min_overlap_matches: 40       # warn: neighbouring sharp frames share fewer verified matches (short passes)
  min_parallax_px: 2.0          # warn: no pair of sampled sharp frames departs this far from a homography (a pan, a wall)

# Frame extraction (rule extract).
extract:
  downscale: 1.0        # divide both sides by this (area filter)
  held_out_every: 8     # every n-th kept sharp frame (0, n, 2n, ...) is held out of 3DGS training
  sharp:
    stride: 1           # keep every stride-th frame
    max_frames: null    # then at most this many, evenly spread
    sharpest_of: 1      # keep the sharpest frame of each window of this many (1 = keep all)
  blurry:
    stride: 1
    max_frames: null
    sharpest_of: 1

# Structure-from-motion of the sharp frames (rule reconstruct).
reconstruct:
  camera_model: SIMPLE_RADIAL   # one shared camera per video (SIMPLE_RADIAL, OPENCV, PINHOLE, ...)
  max_num_features: 4096
  max_image_size: -1            # SIFT on frames downsized to this side (-1: as extracted)
  matching: auto                # auto | sequential | exhaustive
  exhaustive_max_frames: 40     # auto: exhaustive matching up to this many frames
  sequential_overlap: 10
  quadratic_overlap: true
  mapper: global                # global (GLOMAP) | incremental
  fallback_share: 0.95          # global registers less -> try incremental too, keep the better model
  min_registered_share: 0.8     # the scene fails below this share of sharp frames
  min_covisible_points: 15      # frames sharing fewer 3D points are not connected
  seed: 0
  num_threads: 2                # matching and undistortion; SIFT extraction and the mappers run on one thread (a fixed model: docs/method.md)

# Localisation of the blurry frames in the sharp model (rule estimate_pose). mode register: 2D-3D registration
# of each blurry frame into the fixed sharp model. mode joint: the blurry frames join the sharp frames in one
# GLOMAP model (the paper's calibration; sharp SIFT reused, the sharp camera shared and fixed), which is
# Sim(3)-aligned to the sharp model by the shared sharp frames (residual in the log and localisation.json);
# the sharp model stays the one 3DGS trains on. With frame_shards > 1 each shard maps its own blurry frames.
estimate_pose:
  mode: register                # register (fixed sharp model) | joint (one GLOMAP model, aligned to it)
  max_num_features: 4096
  retrieval_top_k: 6            # sharp frames each blurry frame is matched against
  ratio: 0.85                   # descriptor ratio test (nearest vs nearest other 3D point)
  max_error_px: 6.0             # RANSAC threshold
  min_inliers: 25
  min_inlier_ratio: 0.2
  min_registered_share: 0.3     # the scene fails when fewer blurry frames register
  seed: 0
  joint_mapper: global          # joint: global (GLOMAP) | incremental
  joint_fallback_share: 0.95    # joint: global places fewer blurry frames -> try incremental too, keep the better
  joint_blurry_overlap: 5       # joint: each blurry frame also matched with its next 5 blurry frames
  joint_max_alignment_error: 0.5  # joint: Sim(3) inlier threshold on shared sharp centres, mean sharp spacings
  joint_min_covisible_points: 15  # joint: model images sharing fewer 3D points are not connected
  num_threads: 2

# 3D Gaussian Splatting on the undistorted sharp frames (rule train_3dgs). CPU-sized for the demo.
train_3dgs:
  max_steps: 1500             # ~3 min on 2 cores with the native CPU rasterizer (held-out ~32 dB)
  sh_degree: 1                # the demo scene is view independent; paper: 3
  sh_degree_interval: 500
  init_opacity: 0.1
  init_scale: 1.0
  ssim_lambda: 0.2
  means_lr: 1.6e-4            # x scene scale, decays to means_lr_final_factor x
  means_lr_final_factor: 0.01
  scales_lr: 5.0e-3
  opacities_lr: 5.0e-2
  quats_lr: 1.0e-3
  sh0_lr: 2.5e-3
  shN_lr: 1.25e-4
  densify:
    prune_opacity: 0.005
    grow_grad2d: 0.0002
    grow_scale3d: 0.01
    prune_scale3d: 0.1
    refine_start: 100
    refine_stop: 1000
    refine_every: 100
    reset_every: 0            # no opacity reset in a short run
    max_gaussians: 200000
  gate_psnr: 28.0             # the demo's own gate (the paper's 36 dB needs 30k steps)
  eval_every: 500
  checkpoint_every: 250
  log_every: 50
  seed: 0
  num_threads: 2              # the job's threads (Snakemake's threads:, at most --cores); changing it reruns nothing
  device: auto                # auto = CUDA when torch sees one, else the CPU | cpu | cuda
  backend: auto               # gsplat on CUDA when installed, else the project's torch rasterizer
  pin_frames: true            # on CUDA: frames go to the device through one page-locked staging buffer

# Blur-aware pose refinement of the blurry frames in the frozen 3DGS model (rule refine_bpr).
refine_bpr:
  alpha: 0.1                    # L = (1 - alpha) |S_4 - B_4|_1 + alpha |c - c0|_2
  appearance: true              # ablation switches
  centroid: true
  iterations: 30                # measured on the pose benchmark: 60 its at these rates cut the error ~30%
  lr_rotation: 9.0e-4           # radians
  lr_translation: 6.0e-4        # x scene scale
  lr_final_factor: 0.1
  step_px: null                 # per-direction steps: every pose parameter moves the image this many px per step (null: the lr_* above)
  downsample: 4
  appearance_intensity_scale: 255.0  # appearance L1 on the 0-255 scale (centroid term in px)
  appearance_render_scale: 1.0  # render at full resolution, then area-downsample (0.25: splat at 1/4, biased)
  kernel_render_scale: 0.5      # the kernel is estimated on the full render area-downsampled by 2
  kernel_from_full_render: true
  kernel_size: 41               # at full resolution (odd)
  kernel_lambda: 1000.0         # for intensities in [0, 255]
  kernel_threshold: 0.05
  colour_model: gain_offset     # render -> blurry colour model (exposure, white balance): none | gain_offset | affine
  colour_fit_downsample: 4      # fitted on the appearance images averaged 4 x 4 more (x16 at full resolution)
  # trajectory (default, beyond the paper): the blurry frame as the mean, in linear RGB, of renders along a fitted
  # exposure path (start, middle and end pose; each row at its own read-out time), fitted by Levenberg-Marquardt, the
  # target rendered at the path's mean pose | bpr: the paper's two terms at one pose (config/paper.yaml). Demo, 2 cores:
  # trajectory 0.127 px at 5.0 s per frame (make demo's alignment.md), bpr 0.39 px at ~5.5 s (python
  # bench/bench_refine_models.py; docs/method.md, "The exposure-trajectory model").
  model: trajectory
  trajectory_samples: 4         # full-resolution renders along the path per loss evaluation
  trajectory_order: 2           # Bezier order of the path (1: start and end pose; 2: also a middle control, for a curved shake)
  trajectory_iterations: 12    # adam: iterations
  trajectory_downsample: 4      # mean render vs blurry frame, both area-downsampled by this
  trajectory_lr_factor: 4.0     # adam: x lr_rotation / lr_translation for the path's control points
  trajectory_solver: lm         # lm: Levenberg-Marquardt on the residual image, forward renders only | adam: trajectory_iterations Adam steps
  trajectory_evaluations: 10    # lm: at most this many loss evaluations after the start's (trajectory_samples forward renders each)
  trajectory_min_step_px: 0.01  # lm: stop once a kept step moves no sample's image by more than this (RMS px)
  rolling_shutter_ms: 0.0       # trajectory: read-out time, top row to bottom row (phones ~10-30), each row at its own time along the path; 0 = global; the start when estimated
  exposure_ms: 16.0             # the exposure the path spans (with rolling_shutter_ms)
  rolling_shutter_bands: 8      # row bands rendered at one time each (rolling_shutter_model: bands)
  rolling_shutter_model: warp   # warp: each sample rendered once, its rows moved to their read-out pose through its depth | bands: rolling_shutter_bands renders per sample
  rolling_shutter_range_ms: [0.0, 40.0]  # [min, max] ms: the read-out estimated per frame in this range (trajectory + lm; a global shutter gives ~0); null: fixed at rolling_shutter_ms
  min_coverage: 0.9
  divergence_factor: 3.0
  seed: 0
  num_threads: 2
  device: auto
  backend: auto

# Sharp counterparts at the refined poses (rule render).
render:
  backend: auto
  num_threads: 2
  device: auto

# Image quality and reliability indicators of every pair (rule score).
score:
  scorer: auto                  # auto (musiq when weights is set, else piqe) | musiq | piqe
  weights: null                 # local pyiqa MUSIQ KonIQ checkpoint (never downloaded), e.g. models/musiq_koniq.pth
  hole_alpha: 0.5               # render pixels with coverage below this are holes (score's hole_share and filter's patches)
  colour_model: gain_offset     # render -> blurry colour model before lowfreq_psnr and the kernel (recorded per pair)
  colour_fit_downsample: 16     # full-resolution pixels per side averaged for the colour fit
  flow_downsample: 4            # flow_lowfreq_px: render and blurry frame area-downsampled by this before the optical flow
  num_threads: 2
  device: auto                  # where the blur-kernel estimate runs

# The blur measure of a pair: the kernel between its sharp image and its blurry one, its magnitude (2-sigma
# extent of the major axis), minor axis and orientation. One measure for the manifest (rule score) and the blur
# statistics of every dataset (rule blur_stats). BPR's centroid term has its own kernel (refine_bpr.kernel_*).
blur_kernel:
  kernel_size: 41               # window at the analysed resolution (odd): the demo's blur reaches 20 px
  kernel_lambda: 1000.0         # for intensities in [0, 255]
  downscale: 1                  # average both images over downscale x downscale blocks first (4K data)

# Keep or reject every pair (rule filter); a null threshold turns that gate off.
# Manual decisions: config/reviews/<scene>.tsv (written by `snakemake review --config scene=NAME`).
filter:
  scene_gate: true              # drop every pair of a scene whose 3DGS gate failed
  musiq_min: 63.0               # the paper's image gate (MUSIQ, 0-100, higher is better)
  piqe_max: 60.0                # weights-free fallback (PIQE, 0-100, lower is better). Demo-calibrated: its 320x240
                                # renders (held-out ~32 dB) score 52-65, its real sharp frames 24-29; paper.yaml: 50
  max_hole_share: 0.03
  max_camera_distance: 7.0      # x mean sharp-camera spacing to the nearest training camera (demo handheld path:
                                # median 4.8; paper.yaml: 3.0)
  max_centroid_offset_px: 2.0   # residual blur-kernel centroid offset after BPR
  min_lowfreq_psnr: null        # PSNR (dB) of the x4-downsampled render vs blurry frame
  max_flow_px: null             # score's flow_lowfreq_px (px): reject as flow_misaligned above it (null: off; docs/method.md "flow_lowfreq_px")
  patches:
    size: 128                   # paper trains on 256 crops; the demo frames are 320x240
    stride: 96
    max_hole_share: 0.0

# The dataset folder (rule pack): results/dataset/manifest.parquet, README.md, train/, val/, test/, scenes/.
# Two or more scenes split by whole scenes (named, else a seeded choice by share); one scene splits by frames.
# A setting that can only give an empty test (or train) split is refused at start-up.
pack:
  test_scenes: []               # several scenes: the test scenes; empty: test_share of the scenes, chosen by seed
  test_share: 0.25              # several scenes: share of scenes (at least 1); one scene: its last 25% of blurry frames
  val_scenes: []                # several scenes: the validation scenes NAFNet validates on; empty: val_share of the rest
  val_share: 0.125              # several scenes: share of the non-test scenes (may round to 0: no validation); one scene: the block before test
  seed: 0                       # the seeded choice of scenes by share
  match_colour: false           # true: packed sharp images get each pair's colour model (score.colour_model), matching the blurry frame
  write_patches: true
  contact_sheet_pairs: 6

# Review page (snakemake review --config scene=NAME): served on 127.0.0.1 only.
review:
  port: 8765

# CutMix-Dynamic patch bank (rule dynamic_bank): aligned patches of moving objects (9 COCO classes) from paired
# datasets whose sharp frames contain them too (GoPro/REDS/HIDE-style; docs/deblurring.md). No source: an empty bank.
dynamic_bank:
  weights: null                 # local YOLOv8 state-dict file (never downloaded; docs/extras.md); null: OpenCV HOG people detector
  architecture: yolov8n.yaml    # the network the weights belong to: ultralytics' bundled yolov8{n,s,m,l,x}.yaml or a local yaml
  min_score: 0.5
  min_size: 16                  # px; smaller boxes are not banked
  extra:                        # not the default ([]): the demo's own set of people (rule demo_dynamic, below), so the demo banks
                                # patches. Paired datasets: [{name: N, blurry: DIR, sharp: DIR}] (same relative file names) or
                                # [{name: N, layout: gopro, root: DIR}] (DIR/<sequence>/blur/ and sharp/)
    - {name: demo-people, blurry: results/demo/dynamic/blurry, sharp: results/demo/dynamic/sharp}
  own_dataset: false            # also mine our own train split (sharp side = a static render): a detection is kept
  own_min_iou: 0.5              # only if the render shows the same class at the same place (box IoU) and
  own_min_lowfreq_psnr: 25.0    # the patch pair agrees at low frequency (dB, x4-downsampled)

# The demo's paired dynamic set (rule demo_dynamic), read by dynamic_bank.extra above: every person the HOG detector
# finds in these photos (the clone's Lund street photos, BSD-2: tests/data/lund/SOURCE.md) is motion-blurred inside a
# feathered box, the rest of the photo left sharp; one pair per photo, length and angle (8 pairs, ~2 s).
demo_dynamic:
  photos: [tests/data/lund/people/01.jpg, tests/data/lund/images/24.jpg]  # not the default ([]): the demo's people
  blur_px: [5.0, 9.0]           # lengths of the object's motion (px)
  angles_deg: [0.0, 60.0]       # directions of the motion (degrees from the x axis)
  min_score: 0.5                # HOG detections below this are not blurred
  margin: 0.15                  # the blurred box widens the detection by this share of its size on each side
  feather_px: 8                 # the blurred box fades into the sharp photo over this many pixels

# NAFNet (rule train_deblur). The demo trains a tiny one for a few hundred iterations; paper.yaml: width 32, 200k.
train_deblur:
  model:
    width: 8
    enc_blocks: [1, 1]
    middle_blocks: 1
    dec_blocks: [1, 1]
  iterations: 1000              # ~80 s on 2 cores
  batch_size: 4
  crop_size: 96
  lr: 1.0e-3
  lr_min: 1.0e-6
  betas: [0.9, 0.999]
  weight_decay: 0.0
  loss: psnr                    # psnr (NAFNet) | l1
  cutmix:
    mode: dynamic               # dynamic | plain | none
    prob: 0.5
    soft_border: 4
  val_every: 500
  val_images: 4
  checkpoint_every: 250
  log_every: 100
  seed: 0
  num_threads: 2                # the job's threads (split over the processes)
  device: auto
  processes: 1                  # DDP training processes (one GPU each); batch_size must be a multiple
  cache: memory                 # decoded training pairs (uint8): memory | disk (memory-mapped .npy in results/deblur/pair_cache)

# Deblurring benchmarks (rule evaluate): {name, dataset[, split]} or {name, blurry[, sharp]}; protocol realblur | plain.
evaluate:
  benchmarks:                   # not the default ([], no benchmark): the demo scores its own dataset's test split
    - {name: demo-test, dataset: results/dataset, protocol: realblur}
  tile: 512
  overlap: 32
  noref_scorer: auto            # for benchmarks without ground truth
  noref_weights: null
  lpips_weights: null
  save_outputs: true
  num_threads: 2
  device: auto

# Blur statistics (rule blur_stats) of our dataset plus any paired folders: [{name, blurry, sharp}].
blur_stats:
  datasets: []
  num_threads: 2
  device: auto

# Pose-error benchmark on GS-Blur-style synthetic blur (rule pose_benchmark).
pose_benchmark:
  views: 2                      # held-out views used (CPU-sized; paper.yaml uses 50)
  blurs_per_view: 2
  samples: 121                  # renders per synthetic blurry frame (GS-Blur)
  size_by: pixels               # pixels: each path scaled to a blur length drawn from blur_px | spacing: GS-Blur's sizes below
  blur_px: [4.0, 20.0]          # [min, max] px: the demo capture's blur_min_px..blur_max_px
  translation_factor: 0.5       # GS-Blur: x mean spacing of consecutive sharp cameras (with pixels: the path's shape only)
  rotation_range: 0.0094248     # GS-Blur: 0.003 pi rad per axis (likewise)
  initial_offset_spacing: 0.0   # a worse start: > 0 also refines each registered pose after this random offset (x mean camera spacing)
  initial_offset_deg: 0.0       # and this random rotation (deg); config/pose_ablation.yaml runs 0.3 and 0.4 with 24 frames
  trajectory_iterations: []     # more variants: trajectory@N, the trajectory model fitted by Adam with N iterations
  blur_source: renders          # renders: frames from the 3DGS model (GS-Blur) | exact: ray cast from the demo's own scene (demo scenes) | both
  noise: 0.0
  seed: 0
  device: auto
