"""End to end through Snakemake on a tiny demo: build, params discipline, DAG, bad scene isolation."""

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import THREADED_SECTIONS, copy_build, edit_config, kill_build_when, make_workdir, planned_jobs, run_snakemake, write_sheet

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
    ("refine_bpr.model", "trajectory", AFTER_BPR),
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
    assert list(bench.columns) == ["scene", "view", "start", "variant", "reference", "rotation_error_deg", "translation_error", "translation_error_spacing",
                                   "misalignment_px", "seconds", "blur_px", "device", "backend"]
    assert bench.empty or (set(bench.start) == {"registered"} and set(bench.variant) == {"none", "appearance", "centroid", "both", "trajectory"})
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


def test_filter_gates_decide_on_the_computed_scores(built, tmp_path):
    """The build's own scores through the filter rule with three indicator gates on, set at the medians of
    the computed values: exactly the pairs past a threshold carry its reason, and some pairs do."""
    work = tmp_path / "copy"
    shutil.copytree(built, work, symlinks=True)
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


@pytest.mark.parametrize("key, value, expected", PARAM_CHANGES)
def test_changing_one_setting_reruns_exactly_that_stage_and_downstream(built, key, value, expected):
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


def assert_same_dataset(a: Path, b: Path, rtol: float = 1e-3, max_pixel_step: int = 2) -> None:
    """Two builds' datasets: same rows, verdicts and files; numbers and pixels equal up to float rounding.

    CPU float results are not always bit-identical between processes (see test_splat_train; renders now
    and then differ by one 8-bit level in ~0.1% of pixels), so floats are compared with ``rtol`` and images
    to within ``max_pixel_step`` levels. The blur statistics of score come from a regularised deconvolution
    that amplifies such differences (measured: 0.6% on the magnitude, and the orientation of the near-round
    kernels of a 30-step 3DGS, minor/major 0.9, moved 10 degrees): magnitudes are compared at 3%, the
    orientation only for elongated kernels (minor/major < 0.7), within 5 degrees."""
    import cv2

    ma, mb = (pd.read_parquet(w / "results/dataset/manifest.parquet") for w in (a, b))
    assert list(ma.columns) == list(mb.columns) and len(ma) == len(mb) > 0
    for col in ("blur_magnitude_px", "blur_minor_px"):
        np.testing.assert_allclose(ma[col].to_numpy(float), mb[col].to_numpy(float), rtol=0.03, equal_nan=True, err_msg=col)
    elongated = (ma.blur_minor_px / ma.blur_magnitude_px < 0.7).to_numpy()
    turn = np.abs(ma.blur_orientation_deg.to_numpy(float) - mb.blur_orientation_deg.to_numpy(float))[elongated] % 180
    assert (np.minimum(turn, 180 - turn) <= 5).all(), "blur_orientation_deg"
    for col in ma.columns:
        if col.startswith("blur_"):
            continue
        if pd.api.types.is_float_dtype(ma[col]):
            np.testing.assert_allclose(ma[col].to_numpy(float), mb[col].to_numpy(float), rtol=rtol, atol=1e-4, equal_nan=True, err_msg=col)
        elif ma[col].map(lambda v: isinstance(v, (list, np.ndarray))).any():  # list columns (colour coefficients, camera parameters)
            for va, vb in zip(ma[col], mb[col]):
                assert (va is None) == (vb is None), col
                if va is not None:
                    np.testing.assert_allclose(np.asarray(va, float), np.asarray(vb, float), rtol=rtol, atol=1e-4, err_msg=col)
        else:
            assert ma[col].astype(object).where(ma[col].notna(), None).tolist() == mb[col].astype(object).where(mb[col].notna(), None).tolist(), col
    files = lambda w: sorted(p.relative_to(w / "results/dataset") for p in (w / "results/dataset").rglob("*.png") if "figures" not in p.parts)  # noqa: E731
    assert files(a) == files(b) and files(a)
    for rel in files(a):
        pa_, pb_ = (cv2.imread(str(w / "results/dataset" / rel), cv2.IMREAD_UNCHANGED).astype(int) for w in (a, b))
        assert pa_.shape == pb_.shape and np.abs(pa_ - pb_).max() <= max_pixel_step, rel


def test_three_frame_shards_give_the_same_dataset_as_one(built, tmp_path):
    work = copy_build(built, tmp_path)
    edit_config(work, "sharding.frame_shards", 3)
    jobs = planned_jobs(work, "results/dataset")
    assert jobs == {"estimate_pose": 3, "merge_shards": 4, "refine_bpr": 3, "render": 3, "score": 3, "filter": 1, "alignment": 1, "pack": 1}
    run_snakemake(work, "results/dataset")
    for name in ("1of3", "2of3", "3of3"):
        shard = pd.read_parquet(work / f"results/scenes/demo/shards/{name}/poses_refined.parquet")
        k = int(name[0]) - 1
        assert len(shard) > 0 and (shard["index"] % 3 == k).all()
    for table in ("poses_initial", "poses_refined", "scores"):
        one, three = (pd.read_parquet(w / f"results/scenes/demo/{table}.parquet") for w in (built, work))
        assert one["index"].tolist() == three["index"].tolist()
    # registration and BPR are per frame: the same poses whatever the sharding, in whichever process a
    # frame lands (gsrealblur.tensors: a first-call race in MKL's vector math once made one frame 4e-3 off)
    pose_cols = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]
    for table in ("poses_initial", "poses_refined"):
        one, three = (pd.read_parquet(w / f"results/scenes/demo/{table}.parquet") for w in (built, work))
        assert (one.status == three.status).all(), table
        np.testing.assert_allclose(one[pose_cols].to_numpy(float), three[pose_cols].to_numpy(float), atol=2e-4, equal_nan=True,
                                   err_msg=f"{table}; loss traces: {one.get('loss_trace', pd.Series()).tolist()} vs {three.get('loss_trace', pd.Series()).tolist()}")
    assert_same_dataset(built, work)


def test_a_sheet_column_shards_one_scene(built, tmp_path):
    work = copy_build(built, tmp_path)
    (work / "config/scenes.tsv").write_text("scene\tsharp\tblurry\tframe_shards\tnotes\n"
                                            "demo\tresults/demo/demo/sharp.mp4\tresults/demo/demo/blurry.mp4\t2\t\n")
    assert planned_jobs(work, "results/dataset") == {"estimate_pose": 2, "merge_shards": 4, "refine_bpr": 2, "render": 2, "score": 2, "filter": 1,
                                                     "alignment": 1, "pack": 1}
    (work / "config/scenes.tsv").write_text("scene\tsharp\tblurry\tframe_shards\tnotes\n"
                                            "demo\tresults/demo/demo/sharp.mp4\tresults/demo/demo/blurry.mp4\t0\t\n")
    proc = run_snakemake(work, "-n", check=False)
    assert proc.returncode != 0 and "row 2 (scene 'demo'): key 'frame_shards': '0' is not valid; expected jobs for this scene" in proc.stdout + proc.stderr


def test_a_build_killed_in_train_3dgs_and_in_refine_bpr_resumes_and_matches(fast_build, tmp_path):
    """kill -9 a build (Snakemake and its job) mid-training, unlock and rerun; kill it again mid-BPR, unlock and
    rerun: the training resumes from its checkpoint, BPR from its per-frame progress, and the dataset matches
    the uninterrupted build from the same reconstruction (the session's fast build: SfM is not bit-reproducible,
    so the killed build starts from a copy of it and is made to train 3DGS again)."""
    reference = fast_build
    work = copy_build(fast_build, tmp_path)
    scene = work / "results/scenes/demo"
    checkpoint = scene / "3dgs_checkpoint.pt"
    progress = scene / "shards/1of1/poses_refined.progress.parquet"
    kill_build_when(work, checkpoint.exists, "results/dataset", "--forcerun", "train_3dgs")  # Snakemake removes the outputs first
    assert checkpoint.exists() and not (scene / "3dgs/scene.ply").exists()
    assert "cannot be locked" in run_snakemake(work, "results/dataset", check=False).stderr  # what a user sees first
    run_snakemake(work, "--unlock")
    kill_build_when(work, progress.exists, "results/dataset")  # the training finishes from its checkpoint, BPR starts
    assert progress.exists() and (scene / "3dgs/scene.ply").exists() and not checkpoint.exists()
    assert not (scene / "poses_refined.parquet").exists()
    run_snakemake(work, "--unlock")
    run_snakemake(work, "results/dataset")
    train_log = (work / "results/logs/train_3dgs/demo.log").read_text()
    assert "resumed demo from step 10" in train_log, train_log[-2000:]
    assert "resuming BPR, " in (work / "results/logs/refine_bpr/demo/1of1.log").read_text()
    assert not progress.exists() and planned_jobs(work, "results/dataset") == {}
    assert_same_dataset(reference, work)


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


def test_bad_inputs_give_their_messages_and_leave_the_good_scene_alone(built, tmp_path):
    """The bad-input matrix: each fault gives its clear message or recorded reason; 'demo' stays complete."""
    import cv2
    import pyarrow.parquet as pq

    from conftest import LUND, repo_data

    work = copy_build(built, tmp_path)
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
