"""End to end through Snakemake on a tiny demo: the build's outputs, params discipline (what a change reruns), the DAG,
a broken scene's isolation. The builds that change a copy of the session's fast build live beside this file:
test_workflow_resume.py (frame shards, kill and resume), test_workflow_scenes.py (more scenes, bad inputs, gates)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import THREADED_SECTIONS, copy_build, edit_config, make_workdir, planned_jobs, run_snakemake, write_sheet

pytestmark = pytest.mark.slow

# (config key, new value, the rules that must rerun: that stage and everything downstream of it).
# Each stage's rules and everything downstream of it (pose_benchmark also takes the BPR and registration settings).
AFTER_PACK = {"pack", "train_deblur", "evaluate", "blur_stats", "all"}  # the bank reads our dataset only with dynamic_bank.own_dataset
AFTER_SCORE = {"score", "merge_shards", "filter"} | AFTER_PACK
AFTER_BPR = {"refine_bpr", "render", "bpr_accuracy", "pose_benchmark", "alignment"} | AFTER_SCORE
AFTER_3DGS = {"train_3dgs"} | AFTER_BPR
AFTER_POSE = {"estimate_pose", "pose_accuracy"} | AFTER_BPR
AFTER_SFM = {"reconstruct"} | AFTER_POSE | AFTER_3DGS
PARAM_CHANGES = [
    ("evaluate.tile", 256, {"evaluate", "all"}),
    ("train_deblur.lr", 2e-3, {"train_deblur", "evaluate", "all"}),
    ("dynamic_bank.min_score", 0.7, {"dynamic_bank", "train_deblur", "evaluate", "all"}),
    ("demo_dynamic.blur_px", [7.0], {"demo_dynamic", "dynamic_bank", "train_deblur", "evaluate", "all"}),
    ("pack.test_share", 0.5, AFTER_PACK),
    ("filter.max_hole_share", 0.5, {"filter"} | AFTER_PACK),
    ("filter.patches.size", 48, {"filter"} | AFTER_PACK),
    ("score.hole_alpha", 0.3, AFTER_SCORE | {"alignment"}),  # alignment compares covered pixels only
    ("blur_kernel.kernel_size", 31, AFTER_SCORE),  # the blur measure: score and blur_stats (downstream of score anyway)
    ("pose_benchmark.views", 2, {"pose_benchmark", "all"}),
    ("refine_bpr.alpha", 0.2, AFTER_BPR),
    ("refine_bpr.model", "bpr", AFTER_BPR),
    ("score.flow_downsample", 2, AFTER_SCORE),
    ("filter.max_flow_px", 1.0, {"filter"} | AFTER_PACK),
    ("train_3dgs.max_steps", 31, AFTER_3DGS),
    ("estimate_pose.ratio", 0.8, AFTER_POSE),
    ("reconstruct.sequential_overlap", 5, AFTER_SFM),
    ("extract.held_out_every", 4, {"extract", "check_capture"} | AFTER_SFM),  # the check counts the frames 3DGS trains on
    ("demo.blur_max_px", 7.0, {"demo_capture", "check_capture", "extract"} | AFTER_SFM),
    ("check_capture.min_sharpness", 5.0, {"check_capture", "all"}),  # the capture check feeds no stage
]


@pytest.fixture(scope="module")
def built(fast_build, tmp_path_factory):
    """This module's copy of the session's fast build: its tests change a setting, a review file or the sheet
    in place and put it back."""
    return copy_build(fast_build, tmp_path_factory.mktemp("wf"))


def test_demo_build_outputs(built):
    import pandas as pd

    import json

    frames = pd.read_parquet(built / "results/scenes/demo/frames.parquet")
    assert set(frames.role) == {"sharp", "blurry"}
    assert (built / "results/demo/demo/ground_truth.parquet").exists()
    metrics = json.loads((built / "results/scenes/demo/pose_accuracy.json").read_text())
    assert metrics["sharp"]["registered"] == metrics["sharp"]["total"]
    assert metrics["blurry_initial"]["share"] >= 0.95
    gate = json.loads((built / "results/scenes/demo/3dgs/gate.json").read_text())
    assert gate["passed"] and gate["steps"] == 30
    refined = pd.read_parquet(built / "results/scenes/demo/poses_refined.parquet")
    renders = pd.read_parquet(built / "results/scenes/demo/renders.parquet")
    assert len(refined) == len(frames[frames.role == "blurry"])
    assert set(renders["index"]) == set(refined.loc[refined.status != "skipped", "index"]) and len(renders) == len(set(renders["index"]))
    # (a 30-step 3DGS renders too poorly for its synthetic frames to register reliably: only the table's form is checked here;
    # the benchmark's numbers come from the demo build)
    bench = pd.read_parquet(built / "results/scenes/demo/pose_benchmark/errors.parquet")
    assert list(bench.columns) == ["scene", "view", "blur", "start", "variant", "reference", "rotation_error_deg", "translation_error", "translation_error_spacing",
                                   "misalignment_px", "seconds", "blur_px", "device", "backend"]
    assert bench.empty or (set(bench.start) == {"registered"} and set(bench.variant) == {"none", "appearance", "centroid", "both", "trajectory"}
                           and set(bench.blur) == {"renders"})  # blur_source renders by default
    # every torch stage records where it ran (this machine: the CPU and the project's rasterizer)
    done = refined[refined.status != "skipped"]
    assert len(done) and (done.device == "cpu").all() and (done.backend == "torch").all()
    assert (renders.device == "cpu").all() and (renders.backend == "torch").all()
    assert (pd.read_parquet(built / "results/scenes/demo/scores.parquet").device == "cpu").all()
    assert (gate["device"], gate["backend"]) == ("cpu", "torch")
    assert bench.empty or (bench.device == "cpu").all()
    assert (built / "results/scenes/demo/pose_benchmark/summary.md").read_text().startswith("# Pose benchmark: demo")
    # every synthetic frame is counted, registered or not, with the blur length its path was sized to (pose_benchmark.blur_px)
    bench_frames = pd.read_parquet(built / "results/scenes/demo/pose_benchmark/frames.parquet")
    counts = json.loads((built / "results/scenes/demo/pose_benchmark/summary.json").read_text())
    assert counts["total"] == len(bench_frames) == 1 and counts["registered"] == int(bench_frames.registered.sum()) == bench.view.nunique()
    assert (bench_frames.size_by == "pixels").all() and np.allclose(bench_frames.blur_px, bench_frames.target_px, rtol=0.02)
    assert bench_frames.target_px.between(4.0, 20.0).all()
    assert f"**{counts['registered']} of 1 synthetic frames registered**" in (built / "results/scenes/demo/pose_benchmark/summary.md").read_text()
    assert "refined" in (built / "results/scenes/demo/bpr_accuracy.md").read_text()
    # curated and packed: one manifest row per blurry frame, every one with its verdict
    import pyarrow.parquet as pq

    from gsrealblur.io import MANIFEST_SCHEMA

    manifest = pq.read_table(built / "results/dataset/manifest.parquet")
    assert manifest.schema.equals(MANIFEST_SCHEMA)
    pairs = manifest.to_pandas().query("kind == 'pair'")
    assert len(pairs) == len(refined) and ((pairs.reasons != "") | pairs.kept).all()
    assert (built / "results/dataset/README.md").read_text().startswith("# gs-realblur dataset")
    # the fingerprint: every packed file's SHA-256 in the manifest, the digest of the rows, the config's, the code's
    from gsrealblur.curate.fingerprint import config_digest, dataset_digest
    from gsrealblur.io import file_sha256
    from gsrealblur.provenance import provenance

    table = manifest.to_pandas()
    for path_col, hash_col in (("blurry_path", "blurry_sha256"), ("sharp_path", "sharp_sha256"), ("mask_path", "mask_sha256")):
        named = table[table[path_col].notna()]
        assert len(named) and all(file_sha256(built / "results/dataset" / p) == h for p, h in zip(named[path_col], named[hash_col])), hash_col
        assert table.loc[table[path_col].isna(), hash_col].isna().all()
    dataset_summary = json.loads((built / "results/dataset/summary.json").read_text())
    assert dataset_summary["dataset_digest"] == dataset_digest(table)
    import yaml

    from gsrealblur.config import validate_config

    resolved = yaml.safe_load((built / "config/config.yaml").read_text())
    validate_config(resolved, built / "workflow/schemas/config.schema.yaml", [])  # the schema's defaults filled in, as the build had them
    assert dataset_summary["config_digest"] == config_digest(resolved)
    assert dataset_summary["code"] == provenance()
    assert f"Dataset digest: `{dataset_summary['dataset_digest']}`" in (built / "results/dataset/README.md").read_text()
    assert (built / "results/report/contact_sheet.png").exists()
    # the demo's dynamic set (people of the clone's photos, motion-blurred) fills the bank; NAFNet pastes from it
    demo_pairs = json.loads((built / "results/demo/dynamic/pairs.json").read_text())
    assert [p["photo"] for p in demo_pairs["pairs"]] == ["01.jpg", "24.jpg"]  # FAST_WORKFLOW: one length, one angle
    bank = json.loads((built / "results/deblur/bank/summary.json").read_text())
    assert bank["by_dataset"]["demo-people"] == bank["patches"] >= 2 and bank["by_class"] == {"person": bank["patches"]}
    train_log = (built / "results/logs/train_deblur/train_deblur.log").read_text()
    assert "bank is empty" not in train_log and f"(bank: {bank['patches']})" in train_log
    # the model and its evaluation
    assert (built / "results/deblur/nafnet.pt").exists()
    import torch

    pasted = json.loads(torch.load(built / "results/deblur/nafnet.pt", weights_only=True)["info"])["pasted_patches"]
    assert 0 < pasted < 12  # of 6 iterations x 2 samples, each pasted with probability 0.5 (seeded)
    summary = pd.read_parquet(built / "results/evaluate/summary.parquet")
    assert set(summary.method) == {"input", "nafnet"} and (summary.protocol == "realblur").all()
    assert (built / "results/evaluate/summary.md").read_text().startswith("# Deblurring evaluation")
    stats = pd.read_parquet(built / "results/blur_stats/blur_stats.parquet")
    assert len(stats) == pairs.kept.sum() and (stats.magnitude_px > 0).all()
    assert planned_jobs(built) == {}  # finished: nothing left to do


def test_the_ground_truth_image_lands_on_the_pipeline_pixel_grid_and_alignment_is_measured(built):
    """The alignment rule's truth (the demo's ray cast, sRGB, COLMAP's undistortion) of a *sharp* frame's pose
    matches that frame as the pipeline undistorted it to a tenth of a pixel: the comparison grid is right. Then
    the rule's table: every refined pair at both references and both poses, finite, sub-few-pixel numbers, and
    the dataset card's section."""
    from gsrealblur.analysis.alignment import AlignmentSettings, compare, ground_truth_image, undistorter
    from gsrealblur.capture.demo import DemoSettings, build_scene, intrinsics
    from gsrealblur.io import read_image
    from conftest import SMALL_DEMO

    scene_dir = built / "results/scenes/demo"
    gt = pd.read_parquet(built / "results/demo/demo/ground_truth.parquet")
    frames = pd.read_parquet(scene_dir / "frames.parquet")
    import yaml

    demo = yaml.safe_load((built / "config/config.yaml").read_text())["demo"]
    from gsrealblur.config import scene_seed

    settings = DemoSettings.from_config({**demo, "seed": scene_seed(demo["seed"], "demo")})
    sharp = frames[frames.role == "sharp"].iloc[0]
    row = gt[(gt.role == "sharp") & (gt["index"] == sharp.source_index)].iloc[0]
    truth = undistorter(scene_dir / "sfm")(ground_truth_image(build_scene(settings.seed, settings.texture_px_per_m), row, intrinsics(settings),
                                                               settings.width, settings.height, settings.sharp_supersample))
    frame = read_image(scene_dir / "sfm/undistorted/images" / Path(sharp.path).name)
    m = compare(truth, frame, np.ones(truth.shape[:2], bool), AlignmentSettings())
    assert m["flow_median_px"] < 0.1 and m["psnr"] > 28, m  # the same grid (only H.264 and noise differ)
    assert SMALL_DEMO["width"] == settings.width

    table = pd.read_parquet(scene_dir / "alignment.parquet")
    refined = pd.read_parquet(scene_dir / "poses_refined.parquet")
    n = int((refined.status == "refined").sum())
    assert len(table) == 4 * n and n > 0
    assert set(zip(table.reference, table.pose)) == {(r, p) for r in ("mean", "mid") for p in ("initial", "refined")}
    # the fast workflow's 30-step 3DGS renders poorly (PSNR ~17 dB, flow 2-5 px against the truth): numbers exist and are
    # finite here; their accuracy is the Fourier-shift test's (tests/test_alignment.py) and the grid check's above
    assert np.isfinite(table.flow_median_px).all() and table.flow_median_px.between(0, 30).all() and np.isfinite(table.psnr).all()
    assert (table.flow_pixels > 0).all() and (table.flow_p90_px >= table.flow_median_px).all()
    card = (built / "results/dataset/README.md").read_text()
    assert "## Alignment in pixels (scenes with ground truth)" in card and "| demo | mean exposure pose | refined pose |" in card


def test_bpr_tables_agree_with_the_poses_they_record(built):
    """The refined table's numbers recomputed from its own poses (quaternions and translations before and
    after), and bpr_accuracy's counts and Markdown from its JSON."""
    import json

    from gsrealblur.geometry import quat_to_rotmat, rotation_error_deg

    scene = built / "results/scenes/demo"
    refined = pd.read_parquet(scene / "poses_refined.parquet")
    done = refined[refined.status == "refined"]
    assert len(done) >= 4
    for r in done.itertuples():
        before = quat_to_rotmat([r.qw_init, r.qx_init, r.qy_init, r.qz_init])
        after = quat_to_rotmat([r.qw, r.qx, r.qy, r.qz])
        assert r.delta_rotation_deg == pytest.approx(rotation_error_deg(after, before), abs=1e-6)
        assert r.delta_translation == pytest.approx(np.linalg.norm([r.tx - r.tx_init, r.ty - r.ty_init, r.tz - r.tz_init]), abs=1e-9)
        assert r.loss_final <= r.loss_initial * (1 + 1e-9) and r.iterations == 3  # the best pose seen is kept; FAST_WORKFLOW has 3 iterations
    assert done.delta_rotation_deg.max() > 0  # BPR moved the poses
    acc = json.loads((scene / "bpr_accuracy.json").read_text())
    assert acc["frames"] == len(done) and acc["flagged"] == int((refined.status == "flagged").sum())
    text = (scene / "bpr_accuracy.md").read_text()
    for ref in ("midpoint", "mean"):
        for when in ("initial", "refined"):
            value = acc[ref][when]["rotation_deg_median"]
            assert np.isfinite(value) and f"{value:.3f}" in text, (ref, when)


@pytest.mark.parametrize("key, value, expected", PARAM_CHANGES)
def test_changing_one_setting_reruns_exactly_that_stage_and_downstream(built, key, value, expected):
    path = built / "config" / "config.yaml"
    original = path.read_text()
    try:
        edit_config(built, key, value)
        assert set(planned_jobs(built)) == expected
    finally:
        path.write_text(original)


def test_putting_each_setting_back_leaves_nothing_to_do(built):
    """After the cases above (this file runs in order, on one worker): each put its config back, so the build
    plans nothing; one dry run for all of them (a case that leaked a change leaves it for this one to see)."""
    assert planned_jobs(built) == {}


def test_the_ablation_overlay_reruns_only_the_pose_benchmark(built):
    """The refinement ablation (docs/benchmarks.md) is the pose_benchmark rule under config/pose_ablation.yaml."""
    assert planned_jobs(built, "--configfile", "config/config.yaml", "config/pose_ablation.yaml") == {"pose_benchmark": 1, "all": 1}
    assert planned_jobs(built) == {}


def test_editing_a_review_file_reruns_only_filter_pack_and_the_model(built, tmp_path):
    """On a copy of this module's build (the rerun is not undone afterwards)."""
    work = copy_build(built, tmp_path)
    path = work / "config" / "reviews" / "demo.tsv"
    path.write_text("name\tdecision\tnote\ttime\n000001.png\treject\tghosting\t\n")
    assert set(planned_jobs(work)) == {"filter"} | AFTER_PACK
    run_snakemake(work)
    pairs = pd.read_parquet(work / "results/scenes/demo/pairs.parquet").set_index("name")
    assert pairs.loc["000001.png", "review"] == "reject" and "rejected_in_review" in pairs.loc["000001.png", "reasons"]
    path.write_text(path.read_text() + "000002.png\taccept\t\t\n")
    assert set(planned_jobs(work)) == {"filter"} | AFTER_PACK
    path.unlink()
    assert set(planned_jobs(work)) <= {"filter"} | AFTER_PACK  # removing the file changes filter's input set


def test_adding_a_scene_runs_only_its_jobs_and_the_dataset_rules(built):
    sheet = built / "config" / "scenes.tsv"
    original = sheet.read_text()
    try:
        write_sheet(built, [("demo", "results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4"),
                            ("demo2", "results/demo/demo2/sharp.mp4", "results/demo/demo2/blurry.mp4")])
        jobs = planned_jobs(built)
        per_scene = {"demo_capture", "check_capture", "extract", "reconstruct", "estimate_pose", "pose_accuracy", "train_3dgs", "refine_bpr", "render",
                     "bpr_accuracy", "pose_benchmark", "alignment", "score", "filter"}
        assert set(jobs) == per_scene | {"merge_shards"} | AFTER_PACK
        assert all(jobs[r] == 1 for r in per_scene) and jobs["merge_shards"] == 4  # the new scene's jobs only: nothing reruns for 'demo'
    finally:
        sheet.write_text(original)
    assert planned_jobs(built) == {}


def test_jobs_use_the_threads_snakemake_granted_and_a_thread_change_reruns_nothing(built):
    """FAST_WORKFLOW asks 16 threads of every torch/COLMAP stage; under --cores 2 Snakemake grants 2, and
    each job's log says how many torch / COLMAP threads it started."""
    import re

    logs = {p: p.read_text() for p in (built / "results/logs").rglob("*.log")}
    used = {p.relative_to(built / "results/logs").parts[0]: [int(n) for n in re.findall(r"(?:torch|COLMAP) threads: (\d+)", text)] for p, text in logs.items()}
    torch_rules = {"estimate_pose", "train_3dgs", "refine_bpr", "render", "score", "pose_benchmark", "train_deblur", "evaluate", "blur_stats", "reconstruct"}
    assert torch_rules <= {rule for rule, counts in used.items() if counts}, sorted(used)
    assert max(n for counts in used.values() for n in counts) == 2
    config = built / "config" / "config.yaml"
    original = config.read_text()
    try:
        for section in THREADED_SECTIONS:
            edit_config(built, f"{section}.num_threads", 1)
        assert planned_jobs(built) == {}
    finally:
        config.write_text(original)


def test_dry_run_and_rulegraph(tmp_path):
    work = make_workdir(tmp_path)
    assert planned_jobs(work) == {"demo_capture": 1, "extract": 1, "reconstruct": 1, "estimate_pose": 1, "pose_accuracy": 1, "train_3dgs": 1, "refine_bpr": 1,
                                  "render": 1, "bpr_accuracy": 1, "pose_benchmark": 1, "alignment": 1, "score": 1, "merge_shards": 4, "filter": 1, "pack": 1,
                                  "demo_dynamic": 1, "dynamic_bank": 1, "train_deblur": 1, "evaluate": 1, "blur_stats": 1, "check_capture": 1, "all": 1}
    graph = run_snakemake(work, "--rulegraph").stdout
    assert graph.lstrip().startswith("digraph") and "demo_capture" in graph and "extract" in graph


def test_a_broken_scene_does_not_stop_the_others(built, tmp_path):
    bad = built / "broken.mp4"
    bad.write_bytes(b"not a video at all" * 50)
    sheet = built / "config" / "scenes.tsv"
    original = sheet.read_text()
    demo_frames = built / "results/scenes/demo/frames.parquet"
    stamp = demo_frames.stat().st_mtime_ns
    try:
        write_sheet(built, [("demo", "results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4"), ("broken", "broken.mp4", "results/demo/demo/blurry.mp4")])
        proc = run_snakemake(built, check=False)
        out = proc.stdout + proc.stderr
        assert proc.returncode != 0
        assert "ERROR extract scene 'broken': broken.mp4: not a readable video" in out
        assert not (built / "results/scenes/broken/frames.parquet").exists()
        assert not (built / "results/scenes/broken/frames").exists()
        assert demo_frames.stat().st_mtime_ns == stamp  # the good scene's outputs are untouched
    finally:
        sheet.write_text(original)
        bad.unlink()
