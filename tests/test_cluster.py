"""The cluster path run for real: the fast workflow through ``workflow/profiles/slurm`` on the one-node SLURM
cluster of ``tests/cluster/start-slurm.sh`` (``.ci/run`` starts it before ``make test`` and stops it after).

One build of the tiny demo with its per-frame stages in 2 frame shards, the torch stages on ``device: cpu`` (a
CPU-only cluster config) and a second scene whose sharp video is truncated, under ``--keep-going``; while it runs,
one shard's ``refine_bpr`` job is cancelled with ``scancel`` after its first frame. Then the broken scene leaves
the sheet and a second build finishes the dataset. The tests read what SLURM recorded (``sacct``) and what the
builds left: every job a SLURM job with the threads, memory, time limit and partition Snakemake planned for it and
no GPU; the shards as 2 jobs each; the cancelled job retried and resumed; the broken scene's error in its logs and
the other scene built; the dataset the local build's, to the bit. Last, a build with the controller stopped is
refused before its first submission with the reason.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from conftest import ROOT, SNAKEMAKE, make_workdir

pytestmark = [pytest.mark.slow, pytest.mark.cluster]

START = ROOT / "tests/cluster/start-slurm.sh"
SECTIONS_WITH_DEVICE = ("train_3dgs", "refine_bpr", "render", "score", "train_deblur", "evaluate", "blur_stats", "pose_benchmark")
SHARDED_RULES = ("estimate_pose", "refine_bpr", "render", "score")
SHARDS = ("1of2", "2of2")  # two shards, not more: every SLURM job here costs ~10 s, whatever its work
VIDEOS = ("results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4")
BROKEN_VIDEO = "captures/broken/sharp.mp4"
BUILD_TIMEOUT_S = 1200
QUICK_POLLS = ROOT / "tests/cluster/snakemake_quick_polls.py"  # snakemake with the plugin's status polls at most 1 s apart


def slurm_up() -> str | None:
    """None when the cluster tests may run here; otherwise why not. They run only with GSREALBLUR_CLUSTER_TESTS=1
    (`.ci/run` sets it after starting the test cluster), so that `make test` on a real cluster's login node never
    submits jobs there."""
    if os.environ.get("GSREALBLUR_CLUSTER_TESTS") != "1":
        return ("the SLURM cluster tests run with GSREALBLUR_CLUSTER_TESTS=1 on a machine with the test cluster of "
                "tests/cluster/start-slurm.sh (as .ci/run does)")
    if shutil.which("sbatch") is None or shutil.which("sacct") is None:
        return "no SLURM client commands here (sbatch, sacct): bash tests/cluster/start-slurm.sh installs and starts a one-node SLURM cluster"
    ping = subprocess.run(["scontrol", "ping"], capture_output=True, text=True, timeout=30)
    if " is UP" not in ping.stdout:
        return f"no SLURM controller answers ({ping.stdout.strip() or ping.stderr.strip()}): bash tests/cluster/start-slurm.sh starts one"
    return None


def cluster_profile(work: Path) -> Path:
    """The repository's SLURM profile with this cluster's account (and partitions, when GSREALBLUR_SLURM_CPU_PARTITION /
    GSREALBLUR_SLURM_GPU_PARTITION name others than the profile's cpu / gpu), --max-threads at the node's CPUs or this
    machine's cores, whichever is fewer (the fast workflow's num_threads is 16), and the plugin's first status check
    after 1 s instead of 40 s."""
    profile = yaml.safe_load((ROOT / "workflow/profiles/slurm/config.yaml").read_text())
    rename = {"cpu": os.environ.get("GSREALBLUR_SLURM_CPU_PARTITION", "cpu"), "gpu": os.environ.get("GSREALBLUR_SLURM_GPU_PARTITION", "gpu")}
    profile["default-resources"]["slurm_partition"] = rename[profile["default-resources"]["slurm_partition"]]
    for resources in profile["set-resources"].values():
        resources["slurm_partition"] = rename[resources["slurm_partition"]]
    profile["default-resources"]["slurm_account"] = os.environ.get("GSREALBLUR_SLURM_ACCOUNT", "gsrealblur")
    cores = subprocess.run(["sinfo", "-h", "-o", "%c"], capture_output=True, text=True, check=True).stdout.split()
    # at most the node's CPUs and this machine's cores: the test node offers more job slots than cores (start-slurm.sh)
    profile["max-threads"] = min([*(int(c.rstrip("+")) for c in cores), os.cpu_count() or 1])
    profile["slurm-init-seconds-before-status-checks"] = 1
    folder = work / "profiles/slurm-test"
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text(yaml.safe_dump(profile, sort_keys=False))
    return folder


def start_build(work: Path, profile: Path, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, str(QUICK_POLLS), "--profile", str(profile)], cwd=work, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env=env, start_new_session=True, text=True)


def run_build(work: Path, profile: Path, log: Path, during=None):
    """A build under ``profile`` with its output in ``log``: ``during(proc)``'s result (None without it) and the exit
    status. A build still running after BUILD_TIMEOUT_S is killed with its SLURM jobs."""
    proc = start_build(work, profile, log)
    try:
        result = during(proc) if during is not None else None
        proc.wait(timeout=BUILD_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            subprocess.run(["scancel", "-u", os.environ.get("USER", "root")], capture_output=True)
    return result, proc.returncode


def running_jobs() -> dict[str, str]:
    """{comment (rule_<rule>_wildcards_<wildcards>, as the executor plugin sets it): SLURM job id} of the running jobs."""
    out = subprocess.run(["squeue", "-h", "-t", "RUNNING", "-o", "%i|%k"], capture_output=True, text=True).stdout
    return {comment: job for job, comment in (line.split("|", 1) for line in out.splitlines() if "|" in line)}


def cancel_one_refine_bpr_after_its_first_frame(work: Path, proc: subprocess.Popen) -> dict:
    """Watch the shards' refine_bpr jobs; for the first whose progress file appears while frames are left, stop the
    job's steps (SIGSTOP, so that it cannot finish meanwhile), check that frames were left, and scancel it."""
    import pandas as pd

    scene = work / "results/scenes/demo"
    tried: set[str] = set()
    deadline = time.monotonic() + BUILD_TIMEOUT_S
    while proc.poll() is None and time.monotonic() < deadline:
        for comment, job in running_jobs().items():
            shard = comment.removeprefix("rule_refine_bpr_wildcards_demo_")
            if shard not in SHARDS or shard in tried:
                continue
            progress = scene / f"shards/{shard}/poses_refined.progress.parquet"
            polls = 0
            while not progress.exists() and (polls % 50 or job in running_jobs().values()):  # the file every 10 ms, squeue every 0.5 s
                time.sleep(0.01)
                polls += 1
            tried.add(shard)
            if subprocess.run(["scancel", "--signal=STOP", job], capture_output=True).returncode != 0:
                continue  # finished meanwhile
            done = len(pd.read_parquet(progress)) if progress.exists() else 0
            initial = pd.read_parquet(scene / f"shards/{shard}/poses_initial.parquet")
            frames = int((initial.status == "registered").sum())  # the frames BPR refines (the progress file's rows)
            if 0 < done < frames and subprocess.run(["scancel", job], capture_output=True).returncode == 0:
                return {"shard": shard, "job": job, "done": done, "frames": frames}
            subprocess.run(["scancel", "--signal=CONT", job], capture_output=True)
        time.sleep(0.2)
    raise AssertionError(f"no refine_bpr job could be cancelled with frames left (tried shards {sorted(tried)})")


@dataclass
class PlannedJob:
    rule: str
    snakemake_id: int
    threads: int
    resources: dict[str, str]
    slurm_id: str


def submitted_jobs(log_text: str) -> list[PlannedJob]:
    """The jobs a build submitted, each with the threads and resources Snakemake printed for it (the last print
    before its submission: a retry prints its job again)."""
    blocks: dict[int, tuple[str, int, dict[str, str]]] = {}
    jobs = []
    pattern = re.compile(r"^rule (\w+):\n(.*?)(?=^\S)|^Job (\d+) has been submitted with SLURM jobid (\d+)", flags=re.M | re.S)
    for m in pattern.finditer(log_text):
        if m.group(1):
            body = m.group(2)
            sm_id = int(re.search(r"^\s+jobid: (\d+)", body, flags=re.M).group(1))
            threads = re.search(r"^\s+threads: (\d+)", body, flags=re.M)
            res = dict(kv.split("=", 1) for kv in re.search(r"^\s+resources: (.*)$", body, flags=re.M).group(1).split(", "))
            blocks[sm_id] = (m.group(1), int(threads.group(1)) if threads else 1, res)
        else:
            rule, threads, res = blocks[int(m.group(3))]
            jobs.append(PlannedJob(rule, int(m.group(3)), threads, res, m.group(4)))
    return jobs


def sacct(job_ids: list[str]) -> dict[str, dict[str, str]]:
    fields = ["JobIDRaw", "JobName", "Comment", "Partition", "ReqCPUS", "ReqMem", "Timelimit", "State", "ReqTRES", "AllocTRES", "Account"]
    out = subprocess.run(["sacct", "-X", "-n", "-P", "-j", ",".join(job_ids), f"--format={','.join(fields)}"],
                         capture_output=True, text=True, check=True).stdout
    rows = [dict(zip(fields, line.split("|"))) for line in out.splitlines() if line.strip()]
    return {row["JobIDRaw"]: row for row in rows}


def minutes(limit: str) -> int:
    """sacct's Timelimit ([D-]HH:MM:SS) in minutes."""
    days, _, clock = limit.rpartition("-")
    h, m, s = (int(x) for x in clock.split(":"))
    return (int(days) if days else 0) * 1440 + h * 60 + m + (s > 0)


@pytest.fixture(scope="module")
def cluster_builds(tmp_path_factory):
    """Both builds (see the module docstring): the work folder, each build's log text, SLURM run id and exit status, and
    the cancelled job."""
    problem = slurm_up()
    if problem:
        pytest.skip(problem)
    work = make_workdir(tmp_path_factory.mktemp("cluster"), {**{f"{s}.device": "cpu" for s in SECTIONS_WITH_DEVICE}, "sharding.frame_shards": len(SHARDS)})
    (work / BROKEN_VIDEO).parent.mkdir(parents=True)
    sheet = work / "config/scenes.tsv"
    demo_sheet = sheet.read_text()  # the demo's row as the local build has it (its notes reach the manifest)
    sheet.write_text(demo_sheet.rstrip("\n") + f"\nbroken\t{BROKEN_VIDEO}\t{VIDEOS[1]}\tnot a video\n")
    profile = cluster_profile(work)
    logs = [work / "cluster-build-1.log", work / "cluster-build-2.log"]

    (work / BROKEN_VIDEO).write_bytes(b"\x00" * 20_000)  # 20 kB of zeros under a video's name: extract cannot open it
    cancelled, first = run_build(work, profile, logs[0], lambda proc: cancel_one_refine_bpr_after_its_first_frame(work, proc))
    sheet.write_text(demo_sheet)
    _, second = run_build(work, profile, logs[1])
    runs = [first, second]
    texts = [log.read_text() for log in logs]
    run_ids = [re.search(r"SLURM run ID: (\S+)", text).group(1) for text in texts]
    return {"work": work, "texts": texts, "run_ids": run_ids, "returncodes": runs, "cancelled": cancelled}


LOCAL_RULES = {"all", "review", "merge_shards"}  # Snakefile's localrules: they run in the submitting process


def all_jobs(builds) -> list[PlannedJob]:
    return [job for text in builds["texts"] for job in submitted_jobs(text)]


def test_every_job_ran_as_a_slurm_job_with_the_threads_memory_time_and_partition_planned_for_it(cluster_builds):
    builds = cluster_builds
    jobs = all_jobs(builds)
    records = sacct([job.slurm_id for job in jobs])
    assert len(jobs) >= 29 and set(records) == {job.slurm_id for job in jobs}  # 25 in the first build (the cancelled job's retry among them), 4 in the second
    for job in jobs:
        row = records[job.slurm_id]
        where = f"{job.rule} (SLURM job {job.slurm_id}): {row}"
        assert job.rule not in LOCAL_RULES, where
        assert row["JobName"] in builds["run_ids"] and row["Comment"].startswith(f"rule_{job.rule}"), where
        assert row["Account"] == os.environ.get("GSREALBLUR_SLURM_ACCOUNT", "gsrealblur"), where
        assert int(row["ReqCPUS"]) == job.threads, where
        assert row["ReqMem"] == f"{job.resources['mem_mb']}M", where
        assert minutes(row["Timelimit"]) == int(job.resources["runtime"]), where
        assert row["Partition"] == job.resources["slurm_partition"], where
        assert "gpu" not in row["ReqTRES"] + row["AllocTRES"] and job.resources.get("gpu", "0") == "0", where  # device: cpu -> gpu=0
    # every job a build finished was one of those or a local rule (none else ran in the submitting process)
    for text in builds["texts"]:
        submitted = {int(n) for n in re.findall(r"^Job (\d+) has been submitted with SLURM jobid", text, flags=re.M)}
        finished = [(int(n), rule) for n, rule in re.findall(r"^Finished jobid: (\d+) \(Rule: (\w+)\)", text, flags=re.M)]
        assert finished and all(n in submitted or rule in LOCAL_RULES for n, rule in finished), finished
    rules = {job.rule for job in jobs}
    assert {"demo_capture", "extract", "reconstruct", "train_3dgs", "refine_bpr", "render", "score", "filter", "pack", "train_deblur", "evaluate"} <= rules
    threads = {job.rule: job.threads for job in jobs}
    node_cores = yaml.safe_load((builds["work"] / "profiles/slurm-test/config.yaml").read_text())["max-threads"]
    assert threads["train_3dgs"] == threads["refine_bpr"] == min(16, node_cores) and threads["filter"] == 1  # num_threads 16, capped


def test_the_frame_shards_ran_as_one_job_each_and_the_dataset_is_the_local_builds(cluster_builds, request):
    from gsrealblur.curate.fingerprint import dataset_diff, diff_text

    builds = cluster_builds
    records = sacct([job.slurm_id for job in all_jobs(builds)])
    for rule in SHARDED_RULES:  # one completed SLURM job per shard, no more
        done = sorted(row["Comment"] for row in records.values() if row["Comment"].startswith(f"rule_{rule}_wildcards_demo_") and row["State"] == "COMPLETED")
        assert done == [f"rule_{rule}_wildcards_demo_{shard}" for shard in SHARDS], (rule, done)
    assert builds["returncodes"][1] == 0, builds["texts"][1][-3000:]
    local = request.getfixturevalue("fast_build")  # the same tiny demo built on this machine in one job per stage
    diff = dataset_diff(local, builds["work"])
    assert diff["identical"], diff_text(diff)


def test_a_job_cancelled_mid_run_is_retried_and_resumes_from_its_progress(cluster_builds):
    builds = cluster_builds
    cancelled = builds["cancelled"]
    comment = f"rule_refine_bpr_wildcards_demo_{cancelled['shard']}"
    records = sacct([job.slurm_id for job in all_jobs(builds)])
    states = [(job, row["State"]) for job, row in sorted(records.items(), key=lambda kv: int(kv[0])) if row["Comment"] == comment]
    assert states[0] == (cancelled["job"], states[0][1]) and states[0][1].startswith("CANCELLED"), states
    assert [state for _, state in states[1:]] == ["COMPLETED"], states  # the profile's one retry
    assert f"SLURM-job '{cancelled['job']}' failed, SLURM status is: 'CANCELLED" in builds["texts"][0]
    log = (builds["work"] / f"results/logs/refine_bpr/demo/{cancelled['shard']}.log").read_text()
    assert f"resuming BPR, {cancelled['done']} frames already refined" in log, log[-2000:]
    # the retried job refined only the frames left: one "frame ... refined" line each after the resume
    after = log.split("resuming BPR", 1)[1]
    assert len(re.findall(r"frame \S+: (?:refined|flagged)", after)) == cancelled["frames"] - cancelled["done"], after


def test_keep_going_builds_the_good_scene_and_the_broken_scenes_error_reaches_its_logs(cluster_builds):
    builds = cluster_builds
    work, text = builds["work"], builds["texts"][0]
    assert builds["returncodes"][0] != 0
    message = f"{BROKEN_VIDEO}: not a readable video"
    assert "Error in rule extract:" in text and message in (work / "results/logs/extract/broken.log").read_text()
    assert message in text.split("Error in rule extract:", 1)[1]  # the profile's show-failed-logs: the logs in the output
    slurm_log = Path(re.search(r"^\s+log: results/logs/extract/broken.log, (\S+\.log) \(check log", text, flags=re.M).group(1))
    assert slurm_log.parent == work / ".snakemake/slurm_logs/rule_extract/broken"
    assert f"ERROR extract scene 'broken': {message}" in slurm_log.read_text()  # the job's stderr: the one-line reason
    # the good scene went on to its end in the same build: its pairs and patches were filtered there
    first = {job.rule for job in submitted_jobs(text)}
    assert {"refine_bpr", "render", "score", "filter"} <= first
    for out in ("poses_refined.parquet", "scores.parquet", "pairs.parquet", "patches.parquet"):
        assert (work / "results/scenes/demo" / out).exists(), out
    assert not (work / "results/scenes/broken/frames.parquet").exists()


DAEMONS = ("munged", "mariadbd", "slurmdbd", "slurmctld", "slurmd")


def test_starting_the_cluster_again_changes_nothing(cluster_builds):
    """start-slurm.sh is idempotent: with the cluster up it starts nothing, rewrites no config and keeps every daemon."""
    pids = lambda: {d: subprocess.run(["pgrep", "-x", d], capture_output=True, text=True).stdout.split() for d in DAEMONS}  # noqa: E731
    conf = {p: p.stat().st_mtime_ns for p in (Path("/etc/slurm/slurm.conf"), Path("/etc/slurm/slurmdbd.conf"))}
    before = pids()
    assert all(before.values()), before
    out = subprocess.run(["bash", str(START)], capture_output=True, text=True, check=True).stdout
    assert "started" not in out and out.startswith("start-slurm: up: cluster gsrealblur"), out
    assert pids() == before and {p: p.stat().st_mtime_ns for p in conf} == conf


def test_a_build_with_the_controller_stopped_is_refused_before_submitting_with_the_reason(cluster_builds):
    if os.geteuid() != 0:
        pytest.skip("stopping slurmctld needs root (tests/cluster/start-slurm.sh runs as root)")
    work = cluster_builds["work"]
    profile = work / "profiles/slurm-test"
    subprocess.run(["pkill", "-x", "slurmctld"], check=True)
    try:
        for _ in range(100):
            if "DOWN" in subprocess.run(["scontrol", "ping"], capture_output=True, text=True).stdout:
                break
            time.sleep(0.1)
        started = time.monotonic()
        proc = subprocess.run([SNAKEMAKE, "--profile", str(profile), "--forcerun", "pose_accuracy", "results/scenes/demo/pose_accuracy.json"],
                              cwd=work, capture_output=True, text=True, timeout=300)
        seconds = time.monotonic() - started
    finally:
        subprocess.run(["bash", str(START)], check=True, capture_output=True)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "the SLURM controller does not answer (scontrol ping: Slurmctld(primary)" in out, out[-3000:]
    assert "Nothing was submitted" in out and "sbatch --parsable" not in out
    assert seconds < 120, seconds
