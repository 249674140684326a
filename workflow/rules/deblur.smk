# The deblurring model: CutMix-Dynamic bank, NAFNet training, evaluation, blur statistics.


def deblur_gpus():
    """GPUs of train_deblur: one per process (train_deblur.processes), none on a CPU-only config."""
    section = config["train_deblur"]
    return 0 if section.get("device", "auto") == "cpu" else section.get("processes", 1)


rule dynamic_bank:
    """Detect dynamic objects (9 COCO classes) in the blurry frames of paired datasets (dynamic_bank.extra, and our
    train split with dynamic_bank.own_dataset, verified against the render); bank aligned patch pairs."""
    input:
        dataset="results/dataset" if config["dynamic_bank"].get("own_dataset") else [],
        weights=optional_file("dynamic_bank", "weights"),  # YOLOv8 weights (a plain state dict)
        architecture=local_yaml("dynamic_bank", "architecture"),  # a local model yaml (a bundled name is none)
        extra=external_folders(config["dynamic_bank"].get("extra"), roles=("blurry", "sharp", "root")),  # the paired datasets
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
        gpu=1,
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
    script:
        "../scripts/blur_stats.py"
