"""Files the config names are rule inputs (DESIGN: weights and external datasets are input:, not only params):
a missing one stops the dry run before any job, naming it; a present one is listed as the job's input; a newer
one reruns its rule and what follows, nothing upstream. Dry runs only: no weights file is ever real."""

import os
import re
import time

import pytest

from conftest import ROOT, make_workdir, planned_jobs, run_snakemake

# Each rule's configured files and folders (relative to the workdir), set one rule at a time.
FILES = {
    "score": {"score.weights": "models/musiq_koniq.pth"},
    "dynamic_bank": {"dynamic_bank.weights": "models/yolov8n.state_dict.pt", "dynamic_bank.architecture": "models/yolov8n-custom.yaml",
                     "dynamic_bank.extra": [{"blurry": "ext/bank/blurry", "sharp": "ext/bank/sharp"},
                                            {"name": "gopro", "layout": "gopro", "root": "ext/GOPRO_Large/train"}]},
    "evaluate": {"evaluate.noref_weights": "models/musiq_noref.pth", "evaluate.lpips_weights": "models/lpips.pth",
                 "evaluate.benchmarks": [{"name": "demo-test", "dataset": "results/dataset", "protocol": "realblur"},
                                         {"name": "realblur-j", "blurry": "ext/rbj/blurry", "sharp": "ext/rbj/sharp"},
                                         {"name": "other", "dataset": "ext/other_dataset"}]},
    "blur_stats": {"blur_stats.datasets": [{"name": "gopro", "blurry": "ext/gopro/blurry", "sharp": "ext/gopro/sharp"}]},
}
UPSTREAM_OF_SCORE = {"demo_capture", "check_capture", "extract", "reconstruct", "estimate_pose", "train_3dgs", "refine_bpr",
                     "render", "pose_benchmark", "bpr_accuracy", "pose_accuracy"}


def paths(settings: dict) -> list[str]:
    """Every path a rule's settings name, except the folder the workflow builds itself."""
    out = []
    for value in settings.values():
        for entry in value if isinstance(value, list) else [value]:
            out += [v for k, v in entry.items() if k not in ("name", "protocol", "layout")] if isinstance(entry, dict) else [entry]
    return [p for p in out if isinstance(p, str) and p != "results/dataset"]


def create(work, settings: dict) -> None:
    for p in paths(settings):
        target = work / p
        if p.startswith("models/"):
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(b"")  # an empty file: never loaded in a dry run
        else:
            target.mkdir(parents=True, exist_ok=True)


def job_inputs(out: str, rule: str) -> list[str]:
    """The input files `snakemake -n` lists for the (first) job of ``rule`` (none: [])."""
    assert re.search(rf"^rule {rule}:$", out, re.M), f"no job of rule {rule} in the dry run"
    match = re.search(rf"^rule {rule}:\n    input: (.*)$", out, re.M)
    return match.group(1).split(", ") if match else []


@pytest.mark.parametrize("rule", FILES)
def test_a_missing_weights_file_or_folder_stops_the_dry_run_naming_it(tmp_path, rule):
    work = make_workdir(tmp_path, FILES[rule])
    proc = run_snakemake(work, "-n", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert f"MissingInputException in rule {rule}" in out, out[-3000:]
    assert "Job stats:" not in out  # before any job is planned
    named = out.split("affected files:", 1)[1]
    for p in paths(FILES[rule]):
        assert p in named, (p, named)
    assert "results/dataset" not in named  # a folder the workflow builds is never an external input


def test_present_files_are_the_jobs_inputs_and_unset_ones_add_none(tmp_path):
    config = {k: v for settings in FILES.values() for k, v in settings.items()}
    work = make_workdir(tmp_path, config)
    for settings in FILES.values():
        create(work, settings)
    out = run_snakemake(work, "-n").stdout
    for rule, settings in FILES.items():
        inputs = job_inputs(out, rule)
        assert set(paths(settings)) <= set(inputs), (rule, inputs)
        assert len(inputs) == len(set(inputs)), inputs  # results/dataset once, as the rule's own input
    assert "results/dataset" in job_inputs(out, "evaluate")


def test_own_dataset_mining_makes_the_bank_read_our_dataset(tmp_path):
    work = make_workdir(tmp_path, {"dynamic_bank.own_dataset": True})
    # our dataset, beside the demo's own paired dynamic set (config.yaml's dynamic_bank.extra, rule demo_dynamic)
    assert job_inputs(run_snakemake(work, "-n").stdout, "dynamic_bank") == ["results/dataset", "results/demo/dynamic"]


def test_a_newer_weights_file_or_folder_reruns_its_rule_and_what_follows_only(tmp_path):
    """Outputs are created by hand (a dry run's list, all with one mtime) instead of a build."""
    config = {**FILES["score"], **FILES["blur_stats"]}
    work = make_workdir(tmp_path, config)
    create(work, config)
    out = run_snakemake(work, "-n").stdout
    # with the default config the other rules list no extra input
    assert job_inputs(out, "evaluate") == ["results/deblur/nafnet.pt", "results/dataset"]
    # the demo's paired set only (rule demo_dynamic, named by dynamic_bank.extra); our own split only with own_dataset
    assert job_inputs(out, "dynamic_bank") == ["results/demo/dynamic"]
    outputs = {p for line in re.findall(r"^    output: (.*)$", out, re.M) for p in line.split(", ")}
    for p in sorted(outputs):
        target = work / p
        if target.suffix:  # every file output has a suffix; directory() outputs have none
            target.parent.mkdir(parents=True, exist_ok=True)
            target.touch()
        else:
            target.mkdir(parents=True, exist_ok=True)
    import pandas as pd  # the resource functions read these two tables when they exist

    pd.DataFrame({"width": [192], "height": [144]}).to_parquet(work / "results/scenes/demo/cameras.parquet")
    pd.DataFrame({"registered": [True] * 24}).to_parquet(work / "results/scenes/demo/sharp_poses.parquet")
    built = time.time() - 100
    for p in outputs:
        os.utime(work / p, (built, built))
    for p in paths(config):
        os.utime(work / p, (built - 100, built - 100))
    assert planned_jobs(work) == {}, "the hand-made outputs should be up to date"

    os.utime(work / "models/musiq_koniq.pth")  # now: newer than the scores
    jobs = planned_jobs(work)
    assert not UPSTREAM_OF_SCORE & set(jobs), jobs
    assert jobs == {"score": 1, "merge_shards": 1, "filter": 1, "pack": 1, "train_deblur": 1, "evaluate": 1,
                    "blur_stats": 1, "all": 1}  # merge_shards: the scores table only; the bank does not read our dataset

    os.utime(work / "models/musiq_koniq.pth", (built - 100, built - 100))
    os.utime(work / "ext/gopro/sharp")  # a file added to a paired folder
    assert planned_jobs(work) == {"blur_stats": 1, "all": 1}


def test_the_review_folders_reach_the_script_through_params_and_match_the_cli(capsys):
    """rule review passes results/ and the reviews folder (common.smk's REVIEWS, also filter's review_file);
    `gsrealblur review`'s defaults are the same folders."""
    from gsrealblur import cli

    common = (ROOT / "workflow/rules/common.smk").read_text()
    reviews = re.search(r'^REVIEWS = "([^"]+)"$', common, re.M).group(1)
    curate = (ROOT / "workflow/rules/curate.smk").read_text()
    review_rule = curate.split("rule review:", 1)[1]
    assert 'results="results"' in review_rule and "reviews=REVIEWS" in review_rule
    assert "config/reviews" not in curate and '{REVIEWS}/{scene}.tsv' in curate
    script = (ROOT / "workflow/scripts/review.py").read_text()
    assert "snakemake.params.results" in script and "snakemake.params.reviews" in script
    assert not re.search(r"[\"'](results|config/reviews)[\"']", script), "review.py must take its folders from params"
    with pytest.raises(SystemExit):
        cli.main(["review", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"(default: {reviews})" in help_text and "(default: results)" in help_text, help_text
