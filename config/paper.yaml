# gs-realblur with the GS-RealBlur paper's settings: 4K phone video, full-resolution frames.
# Use: snakemake --configfile config/paper.yaml --cores N   (fill config/scenes.tsv with your captures)

scenes: config/scenes.tsv

# Per-frame stages (estimate_pose, refine_bpr, render, score) run as this many jobs per scene, each on
# every n-th blurry frame, merged before filter: a long capture spreads over several cluster nodes. The
# results do not depend on it. A column frame_shards in the scene sheet sets it for one scene.
sharding:
  frame_shards: 4

demo:
  seed: 0
  width: 320
  height: 240
  hfov_deg: 60.0
  sharp_frames: 60
  blurry_frames: 40
  blur_samples: 121     # GS-Blur's sample count
  blur_min_px: 4.0
  blur_max_px: 20.0
  sharp_supersample: 2
  shot_noise: 0.002
  read_noise: 0.002
  fps: 30.0
  crf: 12
  texture_px_per_m: 80.0   # texel density of the photo textures

extract:
  downscale: 1.0        # the paper keeps 4K frames
  held_out_every: 8
  sharp:
    stride: 5           # 30 fps gimbal video: every 5th frame keeps ample overlap
    max_frames: 300
    sharpest_of: 2      # drop the softer frame of each pair (gimbal micro-blur)
  blurry:
    stride: 10
    max_frames: 200
    sharpest_of: 1

reconstruct:
  camera_model: OPENCV          # phone main camera: radial + tangential
  max_num_features: 8192
  max_image_size: 3200
  matching: auto
  exhaustive_max_frames: 60
  sequential_overlap: 15
  quadratic_overlap: true
  mapper: global
  fallback_share: 0.95
  min_registered_share: 0.8
  min_covisible_points: 15
  seed: 0
  num_threads: 16

estimate_pose:
  mode: register                # joint: the blurry frames in one GLOMAP model with the sharp ones (docs/method.md, Estimate pose)
  max_num_features: 8192
  retrieval_top_k: 8
  ratio: 0.85
  max_error_px: 8.0
  min_inliers: 40
  min_inlier_ratio: 0.2
  min_registered_share: 0.3
  seed: 0
  num_threads: 16

train_3dgs:
  max_steps: 30000
  sh_degree: 3
  sh_degree_interval: 1000
  init_opacity: 0.1
  init_scale: 1.0
  ssim_lambda: 0.2
  means_lr: 1.6e-4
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
    refine_start: 500
    refine_stop: 15000
    refine_every: 100
    reset_every: 3000
    max_gaussians: 6000000
  gate_psnr: 36.0
  eval_every: 5000
  checkpoint_every: 2000
  log_every: 500
  seed: 0
  num_threads: 16
  device: auto
  backend: auto
  pin_frames: true

refine_bpr:
  alpha: 0.1
  appearance: true
  centroid: true
  iterations: 200
  lr_rotation: 3.0e-4
  lr_translation: 2.0e-4
  lr_final_factor: 0.1
  step_px: null
  downsample: 4
  appearance_intensity_scale: 255.0  # appearance L1 on the 0-255 scale (centroid term in px)
  appearance_render_scale: 1.0
  kernel_render_scale: 0.5
  kernel_from_full_render: true
  kernel_size: 101
  kernel_lambda: 1000.0
  kernel_threshold: 0.05
  colour_model: gain_offset     # render -> blurry colour model (exposure, white balance): none | gain_offset | affine
  colour_fit_downsample: 4      # fitted on the appearance images averaged 4 x 4 more (x16 at full resolution)
  model: bpr                    # the paper's; trajectory (this project's default): the exposure-path model (docs/method.md)
  trajectory_samples: 8         # for model: trajectory (on a GPU)
  trajectory_order: 1
  trajectory_solver: lm
  trajectory_evaluations: 16
  trajectory_min_step_px: 0.01
  rolling_shutter_ms: 0.0       # set to the phone's read-out time (model trajectory; ~10-30 ms)
  exposure_ms: 16.0
  rolling_shutter_bands: 8
  rolling_shutter_model: warp
  rolling_shutter_range_ms: null  # [min, max] ms: estimate the read-out in this range (trajectory + lm), e.g. [0, 33] for phone video
  trajectory_iterations: 60     # solver adam only
  trajectory_downsample: 4
  trajectory_lr_factor: 2.0     # solver adam only
  min_coverage: 0.9
  divergence_factor: 3.0
  seed: 0
  num_threads: 16
  device: auto
  backend: auto

render:
  backend: auto
  num_threads: 16
  device: auto

pose_benchmark:
  views: 50
  blurs_per_view: 2
  samples: 121
  size_by: pixels               # pixels | spacing (GS-Blur's sizes: translation_factor, rotation_range)
  blur_px: [12.0, 60.0]         # the demo's 4-20 px x 3 for 4K frames (not measured on a real 4K capture)
  translation_factor: 0.5
  rotation_range: 0.0094248
  noise: 0.0
  seed: 0
  device: auto

score:
  scorer: musiq
  weights: models/musiq_koniq.pth   # pyiqa's KonIQ MUSIQ as a plain state dict (docs/extras.md)
  hole_alpha: 0.5
  colour_model: gain_offset     # render -> blurry colour model before lowfreq_psnr and the kernel (recorded per pair)
  colour_fit_downsample: 16     # full-resolution pixels per side averaged for the colour fit
  num_threads: 16
  device: auto

filter:
  scene_gate: true
  musiq_min: 63.0
  piqe_max: 50.0
  max_hole_share: 0.02
  max_camera_distance: 3.0
  max_centroid_offset_px: 2.0
  min_lowfreq_psnr: null
  patches:
    size: 256
    stride: 256
    max_hole_share: 0.0

pack:
  test_scenes: []       # name the held-out test scenes here; empty: a seeded fifth of the scenes (at least one)
  test_share: 0.2       # (test_share 0 with no test_scenes would leave the test split empty: refused at start-up)
  val_scenes: []        # the scenes NAFNet validates on; empty: val_share of the others
  val_share: 0.1
  seed: 0
  match_colour: false           # true: packed sharp images get each pair's colour model (score.colour_model), matching the blurry frame
  write_patches: true
  contact_sheet_pairs: 8

review:
  port: 8765

dynamic_bank:
  weights: models/yolov8x.state_dict.pt   # ultralytics YOLOv8-x as a plain state dict (docs/extras.md: convert yolov8x.pt once)
  architecture: yolov8x.yaml
  min_score: 0.5
  min_size: 32
  extra:                         # paired datasets whose sharp frames show the moving objects (the paper's bank source)
    - {name: GoPro, layout: gopro, root: data/GOPRO_Large/train}
    - {name: REDS, blurry: data/REDS/train/train_blur, sharp: data/REDS/train/train_sharp}
  own_dataset: false

train_deblur:
  model:
    width: 32
    enc_blocks: [1, 1, 1, 28]
    middle_blocks: 1
    dec_blocks: [1, 1, 1, 1]
  iterations: 200000
  batch_size: 8
  crop_size: 256
  lr: 1.0e-3
  lr_min: 1.0e-6
  betas: [0.9, 0.999]
  weight_decay: 0.0
  loss: psnr
  cutmix:
    mode: dynamic
    prob: 0.5
    soft_border: 4
  val_every: 5000
  val_images: 50
  checkpoint_every: 2000
  log_every: 200
  seed: 0
  num_threads: 16
  device: auto
  processes: 1                   # DDP processes, one GPU each (e.g. 4 with batch_size 8: 2 crops per GPU)
  cache: disk                    # decoded pairs as memory-mapped uint8 .npy (results/deblur/pair_cache)

evaluate:
  benchmarks:
    - {name: gs-realblur-test, dataset: results/dataset, protocol: realblur}
    - {name: RealBlur-J, blurry: data/RealBlur-J/test/blur, sharp: data/RealBlur-J/test/gt, protocol: realblur}
    - {name: RSBlur, blurry: data/RSBlur/test/blur, sharp: data/RSBlur/test/gt, protocol: realblur}
    - {name: BSD, blurry: data/BSD/test/blur, sharp: data/BSD/test/gt, protocol: realblur}
    - {name: RWBI, blurry: data/RWBI/images}
  tile: 1024
  overlap: 64
  noref_scorer: musiq
  noref_weights: models/musiq_koniq.pth
  lpips_weights: null
  save_outputs: true
  num_threads: 16
  device: auto

blur_kernel:
  kernel_size: 101              # 4K blur of 60 px and more
  kernel_lambda: 1000.0
  downscale: 2

blur_stats:
  datasets: []
  num_threads: 16
  device: auto
