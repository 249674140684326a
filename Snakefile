# gs-realblur: real blurry frames + 3DGS-rendered sharp counterparts -> a deblurring dataset.
# `snakemake --cores 2` builds the embedded demo; see README.md.
from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/capture.smk"
include: "workflow/rules/scene.smk"
include: "workflow/rules/align.smk"
include: "workflow/rules/curate.smk"
include: "workflow/rules/shards.smk"
include: "workflow/rules/deblur.smk"


# Under the SLURM executor (workflow/profiles/slurm): stop before the first submission when no controller answers.
onstart:
    refuse_without_controller(workflow)


localrules:
    all,
    review,
    merge_shards,


rule all:
    input:
        expand("results/scenes/{scene}/capture_check.json", scene=SCENES),  # first (priority), input of no stage
        expand("results/scenes/{scene}/poses_initial.parquet", scene=SCENES),
        "results/dataset",
        "results/evaluate/summary.md",
        "results/blur_stats/blur_stats.md",
        expand("results/scenes/{scene}/pose_benchmark/summary.md", scene=DEMO_SCENES),
        expand("results/scenes/{scene}/bpr_accuracy.md", scene=DEMO_SCENES),
        expand("results/scenes/{scene}/alignment.md", scene=DEMO_SCENES),
        expand("results/scenes/{scene}/pose_accuracy.json", scene=DEMO_SCENES),
    default_target: True
