$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row of the scene sheet (config/scenes.tsv)
type: object
additionalProperties: false
required: [scene, sharp, blurry]
properties:
  scene:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"
    description: scene name (letters, digits, _ and -), used in output paths
  sharp:
    type: string
    minLength: 1
    description: gimbal (sharp) capture, a video file or a folder of images
  blurry:
    type: string
    minLength: 1
    description: handheld (blurry) capture, a video file or a folder of images
  frame_shards:
    type: string
    pattern: "^([1-9][0-9]{0,2})?$"
    description: jobs for this scene's per-frame stages (1-999); empty = sharding.frame_shards of the config
  notes:
    type: [string, "null"]
