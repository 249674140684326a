"""Builds from a copy of the session's fast build (conftest.fast_build): frame shards give the same dataset as one
job, and a build killed mid-3DGS and mid-BPR resumes to the uninterrupted one's dataset."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import copy_build, edit_config, kill_build_when, planned_jobs, run_snakemake

pytestmark = pytest.mark.slow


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


def test_three_frame_shards_give_the_same_dataset_as_one(fast_build, tmp_path):
    built = fast_build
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
    # and to the bit: same rows, same pixels, the same dataset digest (gsrealblur dataset-diff)
    from gsrealblur.curate.fingerprint import dataset_diff, diff_text

    diff = dataset_diff(built, work)
    assert diff["identical"], diff_text(diff)


def test_a_sheet_column_shards_one_scene(fast_build, tmp_path):
    work = copy_build(fast_build, tmp_path)
    (work / "config/scenes.tsv").write_text("scene\tsharp\tblurry\tframe_shards\tnotes\n"
                                            "demo\tresults/demo/demo/sharp.mp4\tresults/demo/demo/blurry.mp4\t2\t\n")
    assert planned_jobs(work, "results/dataset") == {"estimate_pose": 2, "merge_shards": 4, "refine_bpr": 2, "render": 2, "score": 2, "filter": 1,
                                                     "alignment": 1, "pack": 1}
    (work / "config/scenes.tsv").write_text("scene\tsharp\tblurry\tframe_shards\tnotes\n"
                                            "demo\tresults/demo/demo/sharp.mp4\tresults/demo/demo/blurry.mp4\t0\t\n")
    proc = run_snakemake(work, "-n", check=False)
    assert proc.returncode != 0 and "row 2 (scene 'demo'): key 'frame_shards': '0' is not valid; expected jobs for this scene" in proc.stdout + proc.stderr


SFM_STAGE = ("frames", "frames.parquet", "sfm", "cameras.parquet", "sharp_poses.parquet")  # extract's and reconstruct's outputs


def keep_only_the_sfm_stage(work: Path) -> None:
    """Remove every output of a build but the captures and the scenes' extract and reconstruct outputs (and the logs):
    the build then starts again from 3DGS, as a first build does once SfM is done. (Snakemake does not remake a
    missing intermediate file whose consumers are up to date, so removing 3DGS's outputs alone would do nothing.)"""
    import shutil

    for path in sorted((work / "results").iterdir()):
        if path.name in ("demo", "logs", "benchmarks"):
            continue
        if path.name == "scenes":
            for scene in path.iterdir():
                for out in scene.iterdir():
                    if out.name not in SFM_STAGE:
                        shutil.rmtree(out) if out.is_dir() else out.unlink()
            continue
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def test_a_build_killed_in_train_3dgs_and_in_refine_bpr_resumes_and_matches(fast_build, tmp_path):
    """kill -9 a build (Snakemake and its job) mid-training, unlock and rerun; kill it again mid-BPR, unlock and
    rerun: the training resumes from its checkpoint, BPR from its per-frame progress, and the dataset matches
    the uninterrupted build from the same reconstruction (the session's fast build: SfM is not bit-reproducible,
    so the killed build starts from a copy of its SfM stage)."""
    reference = fast_build
    work = copy_build(fast_build, tmp_path)
    keep_only_the_sfm_stage(work)
    scene = work / "results/scenes/demo"
    checkpoint = scene / "3dgs_checkpoint.pt"
    progress = scene / "shards/1of1/poses_refined.progress.parquet"
    kill_build_when(work, checkpoint.exists, "results/dataset")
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
