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
