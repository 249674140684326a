"""Cluster profile: it parses, and every job of a full build declares the resources the profile relies on."""

import re

import yaml

from conftest import ROOT, make_workdir, run_snakemake

GPU_RULES = {"train_3dgs", "refine_bpr", "render", "pose_benchmark", "train_deblur", "evaluate"}


def test_slurm_profile_parses_and_names_the_gpu_rules():
    profile = yaml.safe_load((ROOT / "workflow/profiles/slurm/config.yaml").read_text())
    assert profile["executor"] == "slurm"
    assert {"mem_mb", "runtime", "slurm_partition"} <= set(profile["default-resources"])
    assert set(profile["set-resources"]) == GPU_RULES


# The rules that run torch/COLMAP work on several threads, and the config section whose num_threads they take
THREADED_RULES = {"reconstruct": "reconstruct", "estimate_pose": "estimate_pose", "train_3dgs": "train_3dgs", "refine_bpr": "refine_bpr",
                  "pose_benchmark": "refine_bpr", "render": "render", "score": "score", "train_deblur": "train_deblur",
                  "evaluate": "evaluate", "blur_stats": "blur_stats", "alignment": "render"}


def _expected_threads() -> dict[str, int]:
    """{rule: threads}: THREADED_RULES at config.yaml's num_threads, other rules at the number their rule
    file gives (1 when it gives none). A threaded rule that lost its ``threads:`` fails here."""
    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())
    out, from_config = {}, set()
    for smk in (ROOT / "workflow/rules").glob("*.smk"):
        for rule, body in re.findall(r"^rule (\w+):\n(.*?)(?=^\S|\Z)", smk.read_text(), flags=re.M | re.S):
            m = re.search(r"^\s+threads: (?:(\d+)|config\[\"(\w+)\"\]\[\"num_threads\"\])\s*$", body, flags=re.M)
            if m and m.group(1):
                out[rule] = int(m.group(1))
            elif m:
                from_config.add(rule)
                assert THREADED_RULES.get(rule) == m.group(2), (rule, m.group(2))
    assert from_config == set(THREADED_RULES), sorted(set(THREADED_RULES) ^ from_config)
    return {**out, **{rule: int(config[section]["num_threads"]) for rule, section in THREADED_RULES.items()}}


def test_every_job_declares_threads_memory_runtime_and_gpu_under_the_slurm_profile(tmp_path):
    """Each planned job shows the threads its rule declares (the number, or its section's num_threads), its
    memory, runtime and partition, and a GPU exactly for the GPU rules."""
    expected = _expected_threads()
    assert all(expected[rule] == 2 for rule in THREADED_RULES)  # config.yaml's num_threads: each shows as "threads: 2"
    work = make_workdir(tmp_path)
    out = run_snakemake(work, "-n", "--profile", str(ROOT / "workflow/profiles/slurm"), "--executor", "dryrun").stdout
    jobs = re.findall(r"^(?:local)?rule (\w+):\n(.*?)(?=^\S|\Z)", out, flags=re.M | re.S)
    seen = set()
    for rule, body in jobs:
        if rule == "all":
            continue
        seen.add(rule)
        res = dict(kv.split("=", 1) for kv in re.search(r"resources: (.*)", body).group(1).split(", "))
        assert int(res["mem_mb"]) >= 1000 and int(res["runtime"]) >= 10, rule
        threads = re.search(r"^\s+threads: (\d+)", body, flags=re.M)
        assert (int(threads.group(1)) if threads else 1) == expected.get(rule, 1), (rule, body)
        if rule in GPU_RULES:
            assert res.get("gpu") == "1" and res["slurm_partition"] == "gpu", rule
        else:
            assert "gpu" not in res and res["slurm_partition"] == "cpu", rule
    assert GPU_RULES | {"extract", "reconstruct", "estimate_pose", "score", "filter", "pack", "dynamic_bank", "blur_stats"} <= seen


def stand_in_paper_inputs(work) -> None:
    """Empty stand-ins for the files and folders paper.yaml names (weights, benchmark datasets): they are rule
    inputs, so a dry run without them is refused at start-up (tests/test_rule_inputs.py)."""
    paper = yaml.safe_load((work / "config/paper.yaml").read_text())
    for section, key in (("score", "weights"), ("dynamic_bank", "weights"), ("evaluate", "noref_weights"), ("evaluate", "lpips_weights")):
        if paper[section].get(key):
            (work / paper[section][key]).parent.mkdir(parents=True, exist_ok=True)
            (work / paper[section][key]).touch()
    for entry in paper["evaluate"]["benchmarks"] + paper["dynamic_bank"].get("extra", []) + paper["blur_stats"]["datasets"]:
        for role in ("blurry", "sharp", "dataset", "root"):
            if role in entry and entry[role] != "results/dataset":
                (work / entry[role]).mkdir(parents=True, exist_ok=True)


def test_paper_config_under_two_cores_plans_no_job_with_more_than_two_threads(tmp_path):
    """paper.yaml asks 16 threads per stage; with --cores 2 every job gets at most 2 (its scripts use them)."""
    work = make_workdir(tmp_path)
    stand_in_paper_inputs(work)
    out = run_snakemake(work, "-n", "--configfile", "config/paper.yaml").stdout
    threads = [int(n) for n in re.findall(r"^\s+threads: (\d+)", out, flags=re.M)]
    assert len(threads) > 10 and max(threads) == 2
    mem = {rule: int(m) for rule, m in re.findall(r"^rule (\w+):\n(?:.*\n)*?\s+resources: .*?mem_mb=(\d+)", out, flags=re.M)}
    # before any frame exists, train_3dgs is sized for paper.yaml's bound: 300 sharp 4K frames as uint8 (7.4 GB) and more
    assert mem["train_3dgs"] >= 300 * 3840 * 2160 * 3 / 2**20


def test_a_cpu_only_config_asks_the_scheduler_for_no_gpu(tmp_path):
    """Resources follow the device: with every torch stage on device: cpu, no job asks SLURM for a GPU."""
    devices = {f"{section}.device": "cpu" for section in ("train_3dgs", "refine_bpr", "render", "pose_benchmark", "train_deblur", "evaluate")}
    work = make_workdir(tmp_path, devices)
    out = run_snakemake(work, "-n", "--profile", str(ROOT / "workflow/profiles/slurm"), "--executor", "dryrun").stdout
    jobs = re.findall(r"^(?:local)?rule (\w+):\n(.*?)(?=^\S|\Z)", out, flags=re.M | re.S)
    gpus = {rule: dict(kv.split("=", 1) for kv in re.search(r"resources: (.*)", body).group(1).split(", ")).get("gpu", "0")
            for rule, body in jobs if rule != "all"}
    assert GPU_RULES <= set(gpus) and set(gpus.values()) == {"0"}, gpus
