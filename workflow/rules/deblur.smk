# The deblurring model: CutMix-Dynamic bank, NAFNet training, evaluation, blur statistics.


def deblur_gpus():
    """GPUs of train_deblur: one per process (train_deblur.processes), none on a CPU-only config."""
    section = config["train_deblur"]
    return 0 if section.get("device", "auto") == "cpu" else section.get("processes", 1)


rule demo_dynamic:
    """The demo's paired dynamic set (dynamic_bank.extra names it): photos of people the clone ships, each person
    motion-blurred in a feathered box, the rest of the photo sharp; blurry/ and sharp/ with the same names."""
    input:
        photos=config.get("demo_dynamic", {}).get("photos", []),
    output:
        pairs=directory(DEMO_DYNAMIC),
    params:
        settings=stable({k: v for k, v in config.get("demo_dynamic", {}).items() if k != "photos"}),
    log:
        "results/logs/demo_dynamic/demo_dynamic.log",
    benchmark:
        "results/benchmarks/demo_dynamic/demo_dynamic.tsv"
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/demo_dynamic.py"


rule dynamic_bank:
    """Detect dynamic objects (9 COCO classes) in the blurry frames of paired datasets (dynamic_bank.extra, and our
    train split with dynamic_bank.own_dataset, verified against the render); bank aligned patch pairs."""
    input:
        dataset="results/dataset" if config["dynamic_bank"].get("own_dataset") else [],
        weights=optional_file("dynamic_bank", "weights"),  # YOLOv8 weights (a plain state dict)
        architecture=local_yaml("dynamic_bank", "architecture"),  # a local model yaml (a bundled name is none)
        extra=external_folders(config["dynamic_bank"].get("extra"), roles=("blurry", "sharp", "root")),  # the paired datasets
        demo_pairs=demo_dynamic_pairs(config["dynamic_bank"].get("extra")),  # the demo's own (rule demo_dynamic), when named
    output:
        bank=directory("results/deblur/bank"),
    params:
        settings=stage_settings("dynamic_bank"),
    log:
        "results/logs/dynamic_bank/dynamic_bank.log",
    benchmark:
        "results/benchmarks/dynamic_bank/dynamic_bank.tsv"
    resources:
        mem_mb=4000,
        runtime=60,
    conda:
        "../../envs/gsrealblur-learned.yaml"
    script:
        "../scripts/dynamic_bank.py"


rule train_deblur:
    """NAFNet on the dataset's train split (AdamW, cosine schedule, crops, flips, rot90, CutMix-Dynamic);
    DDP over train_deblur.processes ranks, one GPU each."""
    input:
        dataset="results/dataset",
        bank="results/deblur/bank",
    output:
        model="results/deblur/nafnet.pt",
        log_table="results/deblur/train_log.parquet",
        plot=report("results/deblur/training.png", caption="../report/deblur_training.rst", category="Deblurring"),
    params:
        settings=stage_settings("train_deblur"),
        checkpoint="results/deblur/nafnet_checkpoint.pt",
        cache_dir="results/deblur/pair_cache",  # cache: disk (decoded uint8 pairs, rebuilt when stale; not an output)
    log:
        "results/logs/train_deblur/train_deblur.log",
    benchmark:
        "results/benchmarks/train_deblur/train_deblur.tsv"
    threads: config["train_deblur"]["num_threads"]
    resources:
        mem_mb=train_deblur_mem_mb,
        runtime=1440,
        gpu=deblur_gpus(),
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/train_deblur.py"


rule evaluate:
    """Deblur every configured benchmark; PSNR/SSIM (RealBlur protocol) or no-reference scores; input baseline."""
    input:
        model="results/deblur/nafnet.pt",
        dataset="results/dataset",
        noref_weights=optional_file("evaluate", "noref_weights"),
        lpips_weights=optional_file("evaluate", "lpips_weights"),
        benchmarks=external_folders(config["evaluate"]["benchmarks"], roles=("dataset", "blurry", "sharp")),
    output:
        table="results/evaluate/metrics.parquet",
        summary="results/evaluate/summary.parquet",
        markdown=report("results/evaluate/summary.md", caption="../report/evaluate.rst", category="Deblurring"),
        outputs=directory("results/evaluate/outputs"),
    params:
        settings=stage_settings("evaluate"),
    log:
        "results/logs/evaluate/evaluate.log",
    benchmark:
        "results/benchmarks/evaluate/evaluate.tsv"
    threads: config["evaluate"]["num_threads"]
    resources:
        mem_mb=8000,
        runtime=240,
        gpu=stage_gpus("evaluate"),
    conda:
        "../../envs/gsrealblur-learned.yaml"
    script:
        "../scripts/evaluate.py"


rule blur_stats:
    """Blur-kernel magnitude and orientation of every pair of our dataset (and any configured paired folders)."""
    input:
        dataset="results/dataset",
        datasets=external_folders(config["blur_stats"]["datasets"]),  # paired folders
    output:
        table="results/blur_stats/blur_stats.parquet",
        plot=report("results/blur_stats/blur_distribution.png", caption="../report/blur_stats.rst", category="Deblurring"),
        markdown="results/blur_stats/blur_stats.md",
    params:
        settings=stage_settings("blur_stats"),
        kernel=stage_settings("blur_kernel"),  # the blur measure, shared with score
    log:
        "results/logs/blur_stats/blur_stats.log",
    benchmark:
        "results/benchmarks/blur_stats/blur_stats.tsv"
    threads: config["blur_stats"]["num_threads"]
    resources:
        mem_mb=4000,
        runtime=60,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/blur_stats.py"
