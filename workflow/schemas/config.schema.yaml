$schema: "https://json-schema.org/draft/2020-12/schema"
description: gs-realblur workflow configuration
type: object
additionalProperties: false
required: [scenes, demo, extract]
properties:
  scenes:
    type: string
    description: path of the scene sheet (TSV)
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
  extract:
    type: object
    additionalProperties: false
    properties:
      downscale: {type: number, minimum: 1}
      held_out_every: {type: integer, minimum: 0}
      sharp: {$ref: "#/$defs/role"}
      blurry: {$ref: "#/$defs/role"}
$defs:
  role:
    type: object
    additionalProperties: false
    properties:
      stride: {type: integer, minimum: 1}
      max_frames: {type: [integer, "null"], minimum: 1}
      sharpest_of: {type: integer, minimum: 1}
