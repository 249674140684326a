$schema: "https://json-schema.org/draft/2020-12/schema"
description: gs-realblur workflow configuration
type: object
additionalProperties: false
required: [scenes, sharding, demo, extract, reconstruct, estimate_pose, train_3dgs, refine_bpr, render, score, filter, pack, review, dynamic_bank, train_deblur, evaluate, blur_stats, blur_kernel, pose_benchmark]
properties:
  scenes:
    type: string
    description: path of the scene sheet (TSV)
  scene_overrides:
    type: string
    default: config/scenes
    description: >-
      folder of per-scene settings: <folder>/<scene>.yaml is merged over this config for that scene's jobs
      (the keys workflow/schemas/scene_overrides.schema.yaml allows); a missing folder means none
  sharding:
    type: object
    additionalProperties: false
    required: [frame_shards]
    properties:
      frame_shards:
        type: integer
        minimum: 1
        maximum: 999
        description: jobs per scene for estimate_pose, refine_bpr, render and score (a scene sheet column frame_shards overrides it per scene)
  demo:
    type: object
    additionalProperties: false
    required: [seed, width, height]
    properties:
      seed: {type: integer, minimum: 0}
      width: {type: integer, minimum: 16, multipleOf: 2, description: even (H.264 4:2:0)}
      height: {type: integer, minimum: 16, multipleOf: 2}
      hfov_deg: {type: number, exclusiveMinimum: 10, exclusiveMaximum: 150}
      sharp_frames: {type: integer, minimum: 2}
      blurry_frames: {type: integer, minimum: 1}
      blur_samples: {type: integer, minimum: 1}
      blur_min_px: {type: number, minimum: 0}
      blur_max_px: {type: number, minimum: 0}
      sharp_supersample: {type: integer, minimum: 1, maximum: 8}
      shot_noise: {type: number, minimum: 0}
      read_noise: {type: number, minimum: 0}
      fps: {type: number, exclusiveMinimum: 0}
      crf: {type: integer, minimum: 0, maximum: 51}
      texture_px_per_m: {type: number, exclusiveMinimum: 0}
      rolling_shutter_ms: {type: number, minimum: 0, default: 0.0, description: "readout time of the handheld pass, top row to bottom (0: global shutter)"}
      exposure_ms: {type: number, exclusiveMinimum: 0, default: 16.0, description: "the handheld exposure the shake spans (the readout's share of it)"}
      tone_curve: {enum: [srgb, gamma22, filmic], default: srgb, description: "how linear light becomes the videos' 8-bit values"}
      highlight_gain: {type: number, exclusiveMinimum: 0, default: 1.0, description: "linear gain before the tone curve; light above 1 clips"}
  extract:
    type: object
    additionalProperties: false
    properties:
      downscale: {type: number, minimum: 1}
      held_out_every: {type: integer, minimum: 0}
      sharp: {$ref: "#/$defs/role"}
      blurry: {$ref: "#/$defs/role"}
  check_capture:
    type: object
    additionalProperties: false
    description: "rule check_capture / gsrealblur check-capture: the report on a scene's two captures and its warning thresholds (optional section)"
    properties:
      sample_points: {type: integer, minimum: 1, default: 16, description: "places sampled per capture (a video is sought there)"}
      run_length: {type: integer, minimum: 1, default: 3, description: "consecutive frames decoded at each place (3 or more for the stabilisation check)"}
      analysis_side: {type: integer, minimum: 16, default: 960, description: "frames are analysed with their long side at most this many pixels (area filter)"}
      max_exposure_stops: {type: number, exclusiveMinimum: 0, default: 0.5, description: "warn when the blurry pass is more than this many stops darker or brighter (linear brightness ratio)"}
      max_white_balance_shift: {type: number, exclusiveMinimum: 0, default: 0.1, description: "warn when the blurry/sharp grey-world red/green or blue/green ratio differs from 1 by more"}
      min_sharpness_ratio: {type: number, minimum: 0, default: 1.25, description: "warn when the sharp pass's median sharpness is below this times the blurry pass's"}
      min_sharpness: {type: number, minimum: 0, default: 10.0, description: "warn when the sharp pass's median sharpness (variance of the Laplacian at the analysis size) is below this"}
      max_scale_jitter: {type: number, exclusiveMinimum: 0, default: 0.004, description: "warn of stabilisation cropping when the frame-to-frame scale steps differ by more than this (median |delta log scale|)"}
      min_sharp_frames: {type: integer, minimum: 0, default: 20, description: "warn when the sharp pass gives fewer frames to train 3DGS on (after extract.sharp's stride and max_frames, less the held-out frames)"}
      min_overlap_matches: {type: integer, minimum: 0, default: 40, description: "warn when neighbouring sampled sharp frames share fewer verified SIFT matches (judged where the samples are at most two kept frames apart)"}
      min_parallax_px: {type: number, minimum: 0, default: 2.0, description: "warn when no pair of sampled sharp frames departs from a homography by this many pixels (90th percentile, analysis size; 0: off)"}
  reconstruct:
    type: object
    additionalProperties: false
    properties:
      camera_model: {enum: [SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE]}
      max_num_features: {type: integer, minimum: 64}
      max_image_size: {type: integer, minimum: -1}
      matching: {enum: [auto, sequential, exhaustive]}
      exhaustive_max_frames: {type: integer, minimum: 0}
      sequential_overlap: {type: integer, minimum: 1}
      quadratic_overlap: {type: boolean}
      mapper: {enum: [global, incremental]}
      fallback_share: {type: number, minimum: 0, maximum: 1}
      min_registered_share: {type: number, minimum: 0, maximum: 1}
      min_covisible_points: {type: integer, minimum: 1}
      seed: {type: integer, minimum: 0}
      num_threads: {type: integer, minimum: 1}
  estimate_pose:
    type: object
    additionalProperties: false
    properties:
      mode: {enum: [register, joint], description: "register (into the fixed sharp model) or joint (one GLOMAP model of sharp and blurry frames, Sim(3)-aligned to the sharp model)"}
      max_num_features: {type: integer, minimum: 64}
      retrieval_top_k: {type: integer, minimum: 1}
      ratio: {type: number, exclusiveMinimum: 0, maximum: 1}
      max_error_px: {type: number, exclusiveMinimum: 0}
      min_inliers: {type: integer, minimum: 4}
      min_inlier_ratio: {type: number, minimum: 0, maximum: 1}
      min_registered_share: {type: number, minimum: 0, maximum: 1}
      seed: {type: integer, minimum: 0}
      joint_mapper: {enum: [global, incremental]}
      joint_fallback_share: {type: number, minimum: 0, maximum: 1}
      joint_blurry_overlap: {type: integer, minimum: 0}
      joint_max_alignment_error: {type: number, exclusiveMinimum: 0}
      joint_min_covisible_points: {type: integer, minimum: 1}
      num_threads: {type: integer, minimum: 1}
  train_3dgs:
    type: object
    additionalProperties: false
    properties:
      max_steps: {type: integer, minimum: 1}
      sh_degree: {type: integer, minimum: 0, maximum: 3}
      sh_degree_interval: {type: integer, minimum: 1}
      init_opacity: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
      init_scale: {type: number, exclusiveMinimum: 0}
      ssim_lambda: {type: number, minimum: 0, maximum: 1}
      means_lr: {type: number, minimum: 0}
      means_lr_final_factor: {type: number, exclusiveMinimum: 0, maximum: 1}
      scales_lr: {type: number, minimum: 0}
      opacities_lr: {type: number, minimum: 0}
      quats_lr: {type: number, minimum: 0}
      sh0_lr: {type: number, minimum: 0}
      shN_lr: {type: number, minimum: 0}
      densify:
        type: object
        additionalProperties: false
        properties:
          prune_opacity: {type: number, minimum: 0, maximum: 1}
          grow_grad2d: {type: number, minimum: 0}
          grow_scale3d: {type: number, minimum: 0}
          prune_scale3d: {type: number, minimum: 0}
          refine_start: {type: integer, minimum: 0}
          refine_stop: {type: integer, minimum: 0}
          refine_every: {type: integer, minimum: 1}
          reset_every: {type: integer, minimum: 0}
          max_gaussians: {type: integer, minimum: 1}
      gate_psnr: {type: number}
      eval_every: {type: integer, minimum: 1}
      checkpoint_every: {type: integer, minimum: 0}
      log_every: {type: integer, minimum: 1}
      seed: {type: integer, minimum: 0}
      num_threads: {type: integer, minimum: 1, default: 2, description: "threads of the job (its threads:, capped by --cores); the script reads snakemake.threads, so changing it reruns nothing"}
      device: {enum: [auto, cpu, cuda], default: auto, description: "torch device of the stage; auto = CUDA when torch sees one, else the CPU"}
      backend: {enum: [auto, torch, gsplat], default: auto, description: "rasterizer; auto = gsplat on CUDA when it imports, else the project's torch rasterizer"}
      pin_frames: {type: boolean, default: true, description: "on CUDA, copy each uint8 frame to the device through one page-locked staging buffer"}
  refine_bpr:
    type: object
    additionalProperties: false
    properties:
      alpha: {type: number, minimum: 0, maximum: 1}
      appearance: {type: boolean}
      centroid: {type: boolean}
      iterations: {type: integer, minimum: 0}
      lr_rotation: {type: number, minimum: 0}
      lr_translation: {type: number, minimum: 0}
      lr_final_factor: {type: number, exclusiveMinimum: 0, maximum: 1}
      downsample: {type: integer, minimum: 1}
      appearance_render_scale: {type: number, exclusiveMinimum: 0, maximum: 1}
      appearance_intensity_scale: {type: number, exclusiveMinimum: 0}
      kernel_render_scale: {type: number, exclusiveMinimum: 0, maximum: 1}
      kernel_from_full_render: {type: boolean}
      kernel_size: {type: integer, minimum: 3}
      kernel_lambda: {type: number, minimum: 0}
      kernel_threshold: {type: number, minimum: 0, maximum: 1}
      colour_model: {enum: [none, gain_offset, affine], description: "colour model render -> blurry frame (exposure / white balance), refitted each iteration"}
      colour_fit_downsample: {type: integer, minimum: 1, description: "the colour model is fitted on the x downsample appearance images averaged over this many more pixels per side"}
      step_px: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "per-direction optimiser steps: each pose parameter moves the image by this many pixels per step (null: lr_rotation / lr_translation)"}
      model: {enum: [bpr, trajectory], default: trajectory, description: "trajectory (default): the blurry frame as the mean of renders along a fitted exposure path, the target at its mean pose | bpr: the paper's two terms at one pose (config/paper.yaml)"}
      trajectory_samples: {type: integer, minimum: 1, default: 4, description: "model trajectory: full-resolution renders along the path per loss evaluation"}
      trajectory_order: {type: integer, minimum: 1, maximum: 3, default: 2, description: "model trajectory: Bezier order of the path (1: start and end pose; 2: also a middle control)"}
      trajectory_iterations: {type: integer, minimum: 1, default: 12, description: "solver adam: Adam iterations"}
      trajectory_downsample: {type: integer, minimum: 1, default: 4, description: "model trajectory: mean render and blurry frame compared area-downsampled by this"}
      trajectory_lr_factor: {type: number, exclusiveMinimum: 0, default: 4.0, description: "model trajectory, solver adam: x lr_rotation / lr_translation for the path's control points"}
      trajectory_solver: {enum: [lm, adam], default: lm, description: "model trajectory: lm = Levenberg-Marquardt on the residual image (forward renders only, bpr.levenberg) | adam = trajectory_iterations Adam steps"}
      trajectory_evaluations: {type: integer, minimum: 1, default: 10, description: "solver lm: at most this many loss evaluations after the start's (each trajectory_samples forward renders)"}
      trajectory_min_step_px: {type: number, minimum: 0, default: 0.01, description: "solver lm: stop once a kept step moves no sample's image by more than this (RMS px)"}
      rolling_shutter_ms: {type: number, minimum: 0, default: 0.0, description: "model trajectory: read-out time top row to bottom row (phones ~10-30 ms); each row seen at its own time along the path; 0 = global shutter; the start when the read-out is estimated"}
      exposure_ms: {type: number, exclusiveMinimum: 0, default: 16.0, description: "the exposure the fitted path spans (sets the read-out's share of it)"}
      rolling_shutter_bands: {type: integer, minimum: 1, default: 8, description: "row bands rendered at one time each (rolling_shutter_model: bands)"}
      rolling_shutter_model: {type: string, enum: [warp, bands], default: warp, description: "warp: each sample rendered once and its rows moved to their read-out pose through its depth (first order); bands: each band of rows rendered at its own pose"}
      rolling_shutter_range_ms:
        description: "model trajectory, solver lm: estimate the read-out within [min, max] ms (started at rolling_shutter_ms clamped into it) instead of fixing it; null (or model bpr, solver adam) = fixed at rolling_shutter_ms"
        default: [0.0, 40.0]
        oneOf:
          - {type: "null"}
          - {type: array, items: {type: number, minimum: 0}, minItems: 2, maxItems: 2}
      min_coverage: {type: number, minimum: 0, maximum: 1}
      divergence_factor: {type: number, exclusiveMinimum: 1}
      seed: {type: integer, minimum: 0}
      num_threads: {type: integer, minimum: 1, default: 2, description: "threads of the job (its threads:, capped by --cores); the script reads snakemake.threads, so changing it reruns nothing"}
      device: {enum: [auto, cpu, cuda], default: auto, description: "torch device of the stage; auto = CUDA when torch sees one, else the CPU"}
      backend: {enum: [auto, torch, gsplat], default: auto, description: "rasterizer; auto = gsplat on CUDA when it imports, else the project's torch rasterizer"}
  render:
    type: object
    additionalProperties: false
    properties:
      backend: {enum: [auto, torch, gsplat], default: auto, description: "rasterizer; auto = gsplat on CUDA when it imports, else the project's torch rasterizer"}
      num_threads: {type: integer, minimum: 1, default: 2, description: "threads of the job (its threads:, capped by --cores); the script reads snakemake.threads, so changing it reruns nothing"}
      device: {enum: [auto, cpu, cuda], default: auto, description: "torch device of the stage; auto = CUDA when torch sees one, else the CPU"}
  scene:
    description: the scene the review page opens (snakemake review --config scene=NAME)
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"
  score:
    type: object
    additionalProperties: false
    properties:
      scorer: {enum: [auto, musiq, piqe]}
      weights: {type: [string, "null"]}
      hole_alpha: {type: number, minimum: 0, maximum: 1}
      colour_model: {enum: [none, gain_offset, affine], description: "colour model render -> blurry frame fitted per pair, applied before lowfreq_psnr and the kernel"}
      colour_fit_downsample: {type: integer, minimum: 1, description: "full-resolution pixels per side averaged for the colour fit"}
      flow_downsample: {type: integer, minimum: 1, default: 4, description: "flow_lowfreq_px: render and blurry frame area-downsampled by this factor before the optical flow (result in full-resolution pixels)"}
      num_threads: {type: integer, minimum: 1, default: 2, description: "threads of the job (its threads:, capped by --cores); the script reads snakemake.threads, so changing it reruns nothing"}
      device: {enum: [auto, cpu, cuda], default: auto, description: "torch device of the stage; auto = CUDA when torch sees one, else the CPU"}
  filter:
    type: object
    additionalProperties: false
    properties:
      scene_gate: {type: boolean}
      musiq_min: {type: [number, "null"]}
      piqe_max: {type: [number, "null"]}
      max_hole_share: {type: [number, "null"], minimum: 0, maximum: 1}
      max_camera_distance: {type: [number, "null"], minimum: 0}
      max_centroid_offset_px: {type: [number, "null"], minimum: 0}
      min_lowfreq_psnr: {type: [number, "null"]}
      max_flow_px: {type: [number, "null"], minimum: 0, default: null, description: "reject a pair as flow_misaligned when score's flow_lowfreq_px exceeds this (px); null: off"}
      patches:
        type: object
        additionalProperties: false
        properties:
          size: {type: integer, minimum: 8}
          stride: {type: integer, minimum: 1}
          max_hole_share: {type: number, minimum: 0, maximum: 1}
  pack:
    type: object
    additionalProperties: false
    properties:
      test_scenes: {type: array, items: {type: string}, default: [], description: "two or more scenes: the scenes of the test split (empty: test_share of them, seeded)"}
      test_share: {type: number, minimum: 0, maximum: 1, default: 0.25, description: "share of the scenes (at least one) or, for a one-scene sheet, of its last blurry frames in the test split"}
      val_scenes: {type: array, items: {type: string}, default: [], description: "two or more scenes: the scenes of the validation split NAFNet validates on (empty: val_share of the others)"}
      val_share: {type: number, minimum: 0, maximum: 1, default: 0.125, description: "share of the non-test scenes, or for one scene the block of frames before the test block, in the validation split (0: no validation)"}
      seed: {type: integer, minimum: 0, default: 0, description: "seed of the choice of test and validation scenes by share"}
      match_colour: {type: boolean, default: false, description: "apply each pair's colour model (score's colour_coefficients) to the packed sharp image, so it matches the blurry frame's exposure and white balance"}
      write_patches: {type: boolean, default: true}
      contact_sheet_pairs: {type: integer, minimum: 1, default: 6}
  review:
    type: object
    additionalProperties: false
    properties:
      port: {type: integer, minimum: 0, maximum: 65535}
  demo_dynamic:
    type: object
    additionalProperties: false
    description: "rule demo_dynamic: the demo's paired dynamic set for dynamic_bank.extra (people in the clone's photos, motion-blurred)"
    properties:
      photos: {type: array, items: {type: string}, default: [], description: "photos of people (8-bit sRGB image files); each person found is blurred"}
      blur_px: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1, default: [5.0, 9.0], description: "lengths of the object's motion (px); one pair per length and angle"}
      angles_deg: {type: array, items: {type: number}, minItems: 1, default: [0.0, 60.0], description: "directions of the motion (degrees from the x axis)"}
      min_score: {type: number, minimum: 0, default: 0.5, description: "HOG people detections below this score are not blurred"}
      margin: {type: number, minimum: 0, default: 0.15, description: "the blurred box widens the detection by this share of its size on each side"}
      feather_px: {type: integer, minimum: 0, default: 8, description: "the blurred box fades into the sharp photo over this many pixels"}
  dynamic_bank:
    type: object
    additionalProperties: false
    properties:
      weights: {type: [string, "null"]}
      architecture:
        type: string
        pattern: "^(?!.*://).*\\.ya?ml$"
        default: yolov8n.yaml
        description: >-
          the YOLOv8 network dynamic_bank.weights (a state-dict file) belongs to: a model yaml bundled with ultralytics
          (yolov8n.yaml, yolov8s.yaml, ...) or a local yaml file; never a URL
      min_score: {type: number, minimum: 0}
      min_size: {type: integer, minimum: 1}
      extra:
        type: array
        items: {$ref: "#/$defs/bank_source"}
      own_dataset: {type: boolean}
      own_min_iou: {type: number, minimum: 0, maximum: 1}
      own_min_lowfreq_psnr: {type: number}
  train_deblur:
    type: object
    additionalProperties: false
    properties:
      model:
        type: object
        additionalProperties: false
        properties:
          width: {type: integer, minimum: 1}
          enc_blocks: {type: array, items: {type: integer, minimum: 0}, minItems: 1}
          middle_blocks: {type: integer, minimum: 0}
          dec_blocks: {type: array, items: {type: integer, minimum: 0}, minItems: 1}
      iterations: {type: integer, minimum: 1}
      batch_size: {type: integer, minimum: 1}
      crop_size: {type: integer, minimum: 8}
      lr: {type: number, exclusiveMinimum: 0}
      lr_min: {type: number, minimum: 0}
      betas: {type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 2, maxItems: 2}
      weight_decay: {type: number, minimum: 0}
      loss: {enum: [psnr, l1]}
      cutmix:
        type: object
        additionalProperties: false
        properties:
          mode: {enum: [dynamic, plain, none]}
          prob: {type: number, minimum: 0, maximum: 1}
          soft_border: {type: integer, minimum: 0}
      val_every: {type: integer, minimum: 0}
      val_images: {type: integer, minimum: 0}
      checkpoint_every: {type: integer, minimum: 0}
      log_every: {type: integer, minimum: 1}
      seed: {type: integer, minimum: 0}
      num_threads: {type: integer, minimum: 1, description: "the job's threads (rule threads:), split over the processes"}
      device: {enum: [auto, cpu, cuda]}
      processes:
        type: integer
        minimum: 1
        default: 1
        description: >-
          training processes (DDP via torchrun; one GPU each on CUDA, gloo on the CPU); the job asks for this many GPUs;
          batch_size must be a multiple (each process trains on its slice of the global batch)
      cache:
        enum: [memory, disk]
        default: memory
        description: >-
          where the decoded training pairs (uint8) live: memory, or disk (one .npy per image under
          results/deblur/pair_cache, read through memory maps; host memory need not hold the train split)
  evaluate:
    type: object
    additionalProperties: false
    properties:
      benchmarks:
        type: array
        items:
          type: object
          additionalProperties: false
          required: [name]
          properties:
            name: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"}
            dataset: {type: string}
            split: {enum: [train, test]}
            blurry: {type: string}
            sharp: {type: string}
            protocol: {enum: [realblur, plain]}
      tile: {type: integer, minimum: 64}
      overlap: {type: integer, minimum: 0}
      noref_scorer: {enum: [auto, musiq, piqe]}
      noref_weights: {type: [string, "null"]}
      lpips_weights: {type: [string, "null"]}
      save_outputs: {type: boolean}
      num_threads: {type: integer, minimum: 1, description: "the job's threads (rule threads:)"}
      device: {enum: [auto, cpu, cuda]}
  blur_kernel:
    type: object
    additionalProperties: false
    description: the blur measure of a pair (rules score and blur_stats)
    properties:
      kernel_size: {type: integer, minimum: 3, not: {multipleOf: 2}, description: "kernel window at the analysed resolution (odd)"}
      kernel_lambda: {type: number, minimum: 0, description: "smoothness weight of the kernel estimate (intensities in [0, 255])"}
      downscale: {type: integer, minimum: 1, description: "average both images over downscale x downscale blocks first"}
  blur_stats:
    type: object
    additionalProperties: false
    properties:
      datasets:
        type: array
        items:
          type: object
          additionalProperties: false
          required: [name, blurry, sharp]
          properties:
            name: {type: string}
            blurry: {type: string}
            sharp: {type: string}
      num_threads: {type: integer, minimum: 1, description: "the job's threads (rule threads:)"}
      device: {enum: [auto, cpu, cuda], description: where the blur kernels are estimated}
  pose_benchmark:
    type: object
    additionalProperties: false
    properties:
      views: {type: integer, minimum: 1}
      blurs_per_view: {type: integer, minimum: 1}
      samples: {type: integer, minimum: 2}
      translation_factor: {type: number, minimum: 0, default: 0.5, description: "GS-Blur's path translation, x mean spacing of consecutive sharp cameras (its size with size_by spacing, else its shape)"}
      rotation_range: {type: number, minimum: 0, description: "GS-Blur's path rotation, rad per axis (its size with size_by spacing, else its shape)"}
      size_by:
        enum: [pixels, spacing]
        default: pixels
        description: >-
          pixels: each path is scaled as a whole so its blur length (mean image path of the view's scene points) is drawn from blur_px;
          spacing: GS-Blur's sizes as they are (translation_factor, rotation_range)
      blur_px:
        type: array
        items: {type: number, minimum: 0}
        minItems: 2
        maxItems: 2
        default: [4.0, 20.0]
        description: "[min, max] blur length in pixels with size_by pixels (the demo capture's blur_min_px..blur_max_px)"
      noise: {type: number, minimum: 0}
      initial_offset_spacing: {type: number, minimum: 0}
      initial_offset_deg: {type: number, minimum: 0}
      trajectory_iterations:
        type: array
        items: {type: integer, minimum: 1}
        default: []
        description: "more variants: trajectory@N, the trajectory model fitted by Adam with N iterations, one per entry (config/pose_ablation.yaml: [30])"
      blur_source: {enum: [renders, exact, both], default: renders, description: "renders: blurry frames from the 3DGS model (GS-Blur style; the trajectory model's own forward model) | exact: ray cast from the demo's own scene (demo scenes only) | both: one frame of each per path"}
      seed: {type: integer, minimum: 0}
      device: {enum: [auto, cpu, cuda], default: auto, description: "torch device of the stage; auto = CUDA when torch sees one, else the CPU"}
$defs:
  bank_source:
    description: >-
      a paired dataset for the CutMix-Dynamic bank: layout folders (blurry and sharp folders with the same relative
      file names) or gopro (root/<sequence>/<blur_folder>/ and root/<sequence>/sharp/)
    type: object
    additionalProperties: false
    properties:
      name: {type: string}
      layout: {enum: [folders, gopro]}
      blurry: {type: string}
      sharp: {type: string}
      root: {type: string}
      blur_folder: {type: string}
    if: {properties: {layout: {const: gopro}}, required: [layout]}
    then: {required: [root]}
    else: {required: [blurry, sharp]}
  role:
    type: object
    additionalProperties: false
    properties:
      stride: {type: integer, minimum: 1}
      max_frames: {type: [integer, "null"], minimum: 1}
      sharpest_of: {type: integer, minimum: 1}
