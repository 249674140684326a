$schema: "https://json-schema.org/draft/2020-12/schema"
description: >-
  Per-scene settings: the file <scene_overrides>/<scene>.yaml (config key scene_overrides, default
  config/scenes), merged over the config for that scene's jobs only. Only the keys below may be set; each
  takes the type and range of the same key in config.schema.yaml (the $refs). Precedence for
  frame_shards: the scene sheet's frame_shards column, then this file, then the config.
type: object
additionalProperties: false
properties:
  extract:
    $ref: "config.schema.yaml#/properties/extract"
    description: every extract key (downscale, held_out_every, sharp.*, blurry.*)
  reconstruct:
    type: object
    additionalProperties: false
    properties:
      camera_model: {$ref: "config.schema.yaml#/properties/reconstruct/properties/camera_model"}
      max_image_size: {$ref: "config.schema.yaml#/properties/reconstruct/properties/max_image_size"}
      matching: {$ref: "config.schema.yaml#/properties/reconstruct/properties/matching"}
      min_registered_share: {$ref: "config.schema.yaml#/properties/reconstruct/properties/min_registered_share"}
  estimate_pose:
    type: object
    additionalProperties: false
    properties:
      ratio: {$ref: "config.schema.yaml#/properties/estimate_pose/properties/ratio"}
      max_error_px: {$ref: "config.schema.yaml#/properties/estimate_pose/properties/max_error_px"}
      min_inliers: {$ref: "config.schema.yaml#/properties/estimate_pose/properties/min_inliers"}
      min_inlier_ratio: {$ref: "config.schema.yaml#/properties/estimate_pose/properties/min_inlier_ratio"}
      min_registered_share: {$ref: "config.schema.yaml#/properties/estimate_pose/properties/min_registered_share"}
  train_3dgs:
    type: object
    additionalProperties: false
    properties:
      max_steps: {$ref: "config.schema.yaml#/properties/train_3dgs/properties/max_steps"}
      gate_psnr: {$ref: "config.schema.yaml#/properties/train_3dgs/properties/gate_psnr"}
  sharding:
    type: object
    additionalProperties: false
    properties:
      frame_shards: {$ref: "config.schema.yaml#/properties/sharding/properties/frame_shards"}
