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


def test_every_job_declares_threads_memory_runtime_and_gpu_under_the_slurm_profile(tmp_path):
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
        assert re.search(r"threads: \d+", body) or "threads" not in body, rule
        if rule in GPU_RULES:
            assert res.get("gpu") == "1" and res["slurm_partition"] == "gpu", rule
        else:
            assert "gpu" not in res and res["slurm_partition"] == "cpu", rule
    assert GPU_RULES | {"extract", "reconstruct", "estimate_pose", "score", "filter", "pack", "dynamic_bank", "blur_stats"} <= seen


def test_paper_config_under_two_cores_plans_no_job_with_more_than_two_threads(tmp_path):
    """paper.yaml asks 16 threads per stage; with --cores 2 every job gets at most 2 (its scripts use them)."""
    work = make_workdir(tmp_path)
    out = run_snakemake(work, "-n", "--configfile", "config/paper.yaml").stdout
    threads = [int(n) for n in re.findall(r"^\s+threads: (\d+)", out, flags=re.M)]
    assert len(threads) > 10 and max(threads) == 2
    mem = {rule: int(m) for rule, m in re.findall(r"^rule (\w+):\n(?:.*\n)*?\s+resources: .*?mem_mb=(\d+)", out, flags=re.M)}
    # before any frame exists, train_3dgs is sized for paper.yaml's bound: 300 sharp 4K frames as uint8 (7.4 GB) and more
    assert mem["train_3dgs"] >= 300 * 3840 * 2160 * 3 / 2**20
