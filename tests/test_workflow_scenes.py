"""Builds from a copy of the session's fast build (conftest.fast_build): two more scenes build side by side and a
fourth plans only its jobs; each bad input gives its message and leaves the good scene alone; the filter's
indicator gates decide on the computed scores."""

import shutil

import pandas as pd
import pytest

from conftest import copy_build, edit_config, planned_jobs, run_snakemake, write_sheet

pytestmark = pytest.mark.slow


def test_filter_gates_decide_on_the_computed_scores(fast_build, tmp_path):
    """The build's own scores through the filter rule with three indicator gates on, set at the medians of
    the computed values: exactly the pairs past a threshold carry its reason, and some pairs do."""
    work = tmp_path / "copy"
    shutil.copytree(fast_build, work, symlinks=True)
    scores = pd.read_parquet(work / "results/scenes/demo/scores.parquet")
    assert len(scores) >= 4
    distance, lowfreq = float(scores.camera_distance.median()), float(scores.lowfreq_psnr.median())
    edit_config(work, "filter.max_camera_distance", distance)
    edit_config(work, "filter.min_lowfreq_psnr", lowfreq)
    flow = float(scores.flow_lowfreq_px.median())
    edit_config(work, "filter.max_flow_px", flow)
    run_snakemake(work, "results/scenes/demo/pairs.parquet")
    pairs = pd.read_parquet(work / "results/scenes/demo/pairs.parquet").set_index("index")
    s = scores.set_index("index")
    reasons = pairs.loc[s.index, "reasons"].str.split()
    far = s.camera_distance > distance
    off = s.lowfreq_psnr < lowfreq
    assert far.any() and (~far).any() and off.any() and (~off).any()
    assert (reasons.map(lambda r: "extrapolated" in r) == far).all()
    assert (reasons.map(lambda r: "lowfreq_mismatch" in r) == off).all()
    misaligned = s.flow_lowfreq_px > flow
    assert misaligned.any() and (reasons.map(lambda r: "flow_misaligned" in r) == misaligned).all()
    assert not pairs.loc[s.index[far | off | misaligned], "kept"].any()


def running_scenes_at_once(log_text: str) -> int:
    """From a Snakemake log: the most scenes that had a job running at the same moment."""
    import re

    running: dict[str, str] = {}  # jobid -> scene
    most, job = 0, None
    for line in log_text.splitlines():
        line = line.strip()
        if re.match(r"^(local)?rule \w+:$", line):
            job = {}
        elif job is not None and line.startswith("jobid:"):
            job["id"] = line.split()[1]
        elif job is not None and line.startswith("wildcards:"):
            match = re.search(r"scene=([\w-]+)", line)
            if match and "id" in job:
                running[job["id"]] = match.group(1)
                most = max(most, len(set(running.values())))
            job = None
        elif line.startswith("Finished jobid:"):
            running.pop(line.split()[2], None)
    return most


def test_three_scenes_build_in_parallel_and_a_fourth_adds_only_its_jobs(fast_build, tmp_path):
    """Two scenes join the built 'demo' (a copy of the session's fast build): they build side by side, one
    thread a job, and the dataset holds all three, split by whole scenes; a fourth plans only its own jobs."""
    single_thread = {f"{k}.num_threads": 1 for k in ("reconstruct", "estimate_pose", "train_3dgs", "refine_bpr", "render", "score")}
    scenes = [(name, f"results/demo/{name}/sharp.mp4", f"results/demo/{name}/blurry.mp4") for name in ("demo", "demo2", "demo3")]
    work = copy_build(fast_build, tmp_path)
    for key, value in single_thread.items():
        edit_config(work, key, value)  # threads rerun nothing
    write_sheet(work, scenes)
    proc = run_snakemake(work, "results/dataset")
    import re

    assert not re.search(r"wildcards: .*\bscene=demo\b", proc.stdout + proc.stderr)  # 'demo' was built: none of its jobs ran again
    assert running_scenes_at_once(proc.stdout + proc.stderr) >= 2  # two cores, two scenes at a time
    manifest = pd.read_parquet(work / "results/dataset/manifest.parquet")
    assert sorted(manifest.scene.unique()) == ["demo", "demo2", "demo3"]
    for name, _, _ in scenes:  # each scene from its own capture (the demo seed differs per scene)
        assert (manifest.scene == name).sum() > 0
    splits = manifest[manifest.kind == "pair"].groupby("scene").split.unique()
    assert all(len(v) == 1 for v in splits)  # several scenes: split by whole scenes, none in two splits
    assert sorted(v[0] for v in splits) == ["test", "train", "train"]  # pack.test_share 0.25 of 3 scenes: one; val_share 0.125 of 2: none
    frames = [pd.read_parquet(work / f"results/scenes/{n}/poses_initial.parquet") for n, _, _ in scenes]
    assert frames[0].tx.tolist() != frames[1].tx.tolist()
    write_sheet(work, scenes + [("demo4", "results/demo/demo4/sharp.mp4", "results/demo/demo4/blurry.mp4")])
    jobs = planned_jobs(work, "results/dataset")
    assert jobs == {"demo_capture": 1, "extract": 1, "reconstruct": 1, "estimate_pose": 1, "train_3dgs": 1, "refine_bpr": 1, "render": 1,
                    "score": 1, "merge_shards": 4, "filter": 1, "alignment": 1, "pack": 1}


def test_bad_inputs_give_their_messages_and_leave_the_good_scene_alone(fast_build, tmp_path):
    """The bad-input matrix: each fault gives its clear message or recorded reason; 'demo' stays complete."""
    import cv2
    import pyarrow.parquet as pq

    from conftest import LUND, repo_data

    work = copy_build(fast_build, tmp_path)
    demo = work / "results/scenes/demo"
    before = {p: p.stat().st_mtime_ns for p in (work / "results").rglob("*") if p.is_file() and "logs" not in p.parts and "benchmarks" not in p.parts}
    video = ("results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4")
    elsewhere = work / "captures/elsewhere"  # blurry frames of another place (a street in Lund): nothing registers
    elsewhere.mkdir(parents=True)
    for i, f in enumerate(sorted(repo_data(LUND).glob("*.jpg"))[:5]):
        cv2.imwrite(str(elsewhere / f"{i:03d}.png"), cv2.resize(cv2.imread(str(f)), (192, 144), interpolation=cv2.INTER_AREA))
    write_sheet(work, [("demo", *video), ("elsewhere", video[0], "captures/elsewhere"), ("corrupt", *video)])
    run_snakemake(work, "results/scenes/corrupt/frames.parquet")
    bad_png = work / "results/scenes/corrupt/frames/sharp/000003.png"
    bad_png.write_bytes(bad_png.read_bytes()[:200])  # a truncated PNG among the extracted frames

    proc = run_snakemake(work, "--keep-going", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "scene 'corrupt': 1 extracted sharp frame(s) are not readable images (corrupt, truncated or deleted): results/scenes/corrupt/frames/sharp/000003.png" in out
    assert "snakemake --forcerun extract" in out
    assert "scene 'elsewhere': only 0/5 blurry frames registered" in out and "Check that both videos show the same scene" in out
    shards = pd.read_parquet(work / "results/scenes/elsewhere/shards/1of1/poses_initial.parquet")
    assert (shards.status == "failed").all() and shards.reason.str.len().gt(0).all()  # every frame keeps its reason
    assert not (work / "results/scenes/elsewhere/poses_initial.parquet").exists() and not (work / "results/scenes/corrupt/sfm").exists()
    after = {p: p.stat().st_mtime_ns for p in before}
    assert after == before  # the good scene and the dataset are complete and untouched
    write_sheet(work, [("demo", *video)])

    # a Parquet table with a missing column: the stage that reads it names the file and the column
    scores = demo / "scores.parquet"
    original = scores.read_bytes()
    pq.write_table(pq.read_table(scores).drop(["quality"]), scores)
    proc = run_snakemake(work, "results/dataset", check=False)
    assert proc.returncode != 0 and "scores.parquet: column 'quality' missing (expected double); rerun the stage that writes it" in proc.stdout + proc.stderr
    scores.write_bytes(original)

    # a truncated PLY: BPR names the file and what to do
    ply = demo / "3dgs/scene.ply"
    ply.write_bytes(ply.read_bytes()[:-1000])
    proc = run_snakemake(work, "results/dataset", check=False)
    assert proc.returncode != 0 and "scene.ply: truncated" in proc.stdout + proc.stderr and "rerun train_3dgs" in proc.stdout + proc.stderr

    # a scene whose 3DGS gate fails: built to the end, every pair rejected with the recorded reason
    edit_config(work, "train_3dgs.gate_psnr", 99.0)
    run_snakemake(work, "results/dataset")
    import json

    gate = json.loads((demo / "3dgs/gate.json").read_text())
    assert gate["passed"] is False and "< gate 99.0 dB" in gate["reason"]
    refined = pd.read_parquet(demo / "poses_refined.parquet")
    assert set(refined["flags"]) <= {"scene_gate_failed", "not_registered"} and (refined.status == "skipped").all()
    manifest = pd.read_parquet(work / "results/dataset/manifest.parquet")
    assert not manifest.kept.any() and manifest.reasons.str.contains("scene_gate_failed").all()
    assert "scene_gate_failed" in (work / "results/dataset/README.md").read_text()
