"""End to end through Snakemake on a tiny demo: build, params discipline, DAG, bad scene isolation."""

import pytest

from conftest import edit_config, make_workdir, planned_jobs, run_snakemake, write_sheet

pytestmark = pytest.mark.slow

# (config key, new value, the rules that must rerun: that stage and everything downstream of it).
# Each stage's rules and everything downstream of it (pose_benchmark also takes the BPR and registration settings).
AFTER_PACK = {"pack", "dynamic_bank", "train_deblur", "evaluate", "blur_stats", "all"}
AFTER_SCORE = {"score", "filter"} | AFTER_PACK
AFTER_BPR = {"refine_bpr", "render", "bpr_accuracy", "pose_benchmark"} | AFTER_SCORE
AFTER_3DGS = {"train_3dgs"} | AFTER_BPR
AFTER_POSE = {"estimate_pose", "pose_accuracy"} | AFTER_BPR
AFTER_SFM = {"reconstruct"} | AFTER_POSE | AFTER_3DGS
PARAM_CHANGES = [
    ("evaluate.tile", 256, {"evaluate", "all"}),
    ("train_deblur.lr", 2e-3, {"train_deblur", "evaluate", "all"}),
    ("dynamic_bank.min_score", 0.7, {"dynamic_bank", "train_deblur", "evaluate", "all"}),
    ("pack.test_share", 0.5, AFTER_PACK),
    ("filter.max_hole_share", 0.5, {"filter"} | AFTER_PACK),
    ("filter.patches.size", 48, {"filter"} | AFTER_PACK),
    ("score.hole_alpha", 0.3, AFTER_SCORE),
    ("pose_benchmark.views", 2, {"pose_benchmark", "all"}),
    ("refine_bpr.alpha", 0.2, AFTER_BPR),
    ("train_3dgs.max_steps", 31, AFTER_3DGS),
    ("estimate_pose.ratio", 0.8, AFTER_POSE),
    ("reconstruct.sequential_overlap", 5, AFTER_SFM),
    ("extract.held_out_every", 4, {"extract"} | AFTER_SFM),
    ("demo.blur_max_px", 7.0, {"demo_capture", "extract"} | AFTER_SFM),
]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    work = make_workdir(tmp_path_factory.mktemp("wf"))
    run_snakemake(work)
    return work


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
    assert len(refined) == len(frames[frames.role == "blurry"]) and set(renders.index) <= set(range(len(refined)))
    # (a 30-step 3DGS renders too poorly for its synthetic frames to register reliably: only the table's form is checked here;
    # the benchmark's numbers come from the demo build)
    bench = pd.read_parquet(built / "results/scenes/demo/pose_benchmark/errors.parquet")
    assert list(bench.columns) == ["scene", "view", "variant", "reference", "rotation_error_deg", "translation_error", "translation_error_spacing", "blur_px"]
    assert (built / "results/scenes/demo/pose_benchmark/summary.md").read_text().startswith("# Pose benchmark: demo")
    assert "refined" in (built / "results/scenes/demo/bpr_accuracy.md").read_text()
    # curated and packed: one manifest row per blurry frame, every one with its verdict
    import pyarrow.parquet as pq

    from gsrealblur.curate.pack import MANIFEST_SCHEMA

    manifest = pq.read_table(built / "results/dataset/manifest.parquet")
    assert manifest.schema.equals(MANIFEST_SCHEMA)
    pairs = manifest.to_pandas().query("kind == 'pair'")
    assert len(pairs) == len(refined) and ((pairs.reasons != "") | pairs.kept).all()
    assert (built / "results/dataset/README.md").read_text().startswith("# gs-realblur dataset")
    assert (built / "results/report/contact_sheet.png").exists()
    # the model and its evaluation
    assert (built / "results/deblur/nafnet.pt").exists()
    summary = pd.read_parquet(built / "results/evaluate/summary.parquet")
    assert set(summary.method) == {"input", "nafnet"} and (summary.protocol == "realblur").all()
    assert (built / "results/evaluate/summary.md").read_text().startswith("# Deblurring evaluation")
    stats = pd.read_parquet(built / "results/blur_stats/blur_stats.parquet")
    assert len(stats) == pairs.kept.sum() and (stats.magnitude_px > 0).all()
    assert planned_jobs(built) == {}  # finished: nothing left to do


@pytest.mark.parametrize("key, value, expected", PARAM_CHANGES)
def test_changing_one_setting_reruns_exactly_that_stage_and_downstream(built, key, value, expected):
    import yaml

    path = built / "config" / "config.yaml"
    original = path.read_text()
    try:
        edit_config(built, key, value)
        assert set(planned_jobs(built)) == expected
    finally:
        path.write_text(original)
    assert planned_jobs(built) == {}


def test_editing_a_review_file_reruns_only_filter_pack_and_the_model(built):
    path = built / "config" / "reviews" / "demo.tsv"
    try:
        path.write_text("name\tdecision\tnote\ttime\n000001.png\treject\tghosting\t\n")
        assert set(planned_jobs(built)) == {"filter"} | AFTER_PACK
        run_snakemake(built)
        import pandas as pd

        pairs = pd.read_parquet(built / "results/scenes/demo/pairs.parquet").set_index("name")
        assert pairs.loc["000001.png", "review"] == "reject" and "rejected_in_review" in pairs.loc["000001.png", "reasons"]
        path.write_text(path.read_text() + "000002.png\taccept\t\t\n")
        assert set(planned_jobs(built)) == {"filter"} | AFTER_PACK
    finally:
        path.unlink(missing_ok=True)
    assert set(planned_jobs(built)) <= {"filter"} | AFTER_PACK  # removing the file changes filter's input set
    run_snakemake(built)


def test_adding_a_scene_runs_only_its_jobs_and_the_dataset_rules(built):
    sheet = built / "config" / "scenes.tsv"
    original = sheet.read_text()
    try:
        write_sheet(built, [("demo", "results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4"),
                            ("demo2", "results/demo/demo2/sharp.mp4", "results/demo/demo2/blurry.mp4")])
        jobs = planned_jobs(built)
        per_scene = {"demo_capture", "extract", "reconstruct", "estimate_pose", "pose_accuracy", "train_3dgs", "refine_bpr", "render",
                     "bpr_accuracy", "pose_benchmark", "score", "filter"}
        assert set(jobs) == per_scene | AFTER_PACK
        assert all(jobs[r] == 1 for r in per_scene)  # the new scene's jobs only: nothing reruns for 'demo'
    finally:
        sheet.write_text(original)
    assert planned_jobs(built) == {}


def test_dry_run_and_rulegraph(tmp_path):
    work = make_workdir(tmp_path)
    assert set(planned_jobs(work)) == {"demo_capture", "extract", "reconstruct", "estimate_pose", "pose_accuracy", "train_3dgs", "refine_bpr", "render", "bpr_accuracy", "pose_benchmark", "score", "filter", "pack",
                                        "dynamic_bank", "train_deblur", "evaluate", "blur_stats", "all"}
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
