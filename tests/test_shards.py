"""Frame shards: naming, round-robin selection, and the checks of the merge."""

import numpy as np
import pandas as pd
import pytest

from gsrealblur.io import POSES_INITIAL_SCHEMA, read_table, write_table
from gsrealblur.shards import RegistrationError
from gsrealblur.shards import Shard, ShardError, merge_scene_shards, merge_shard_tables, shard_names


def poses_table(indices, registered=True) -> pd.DataFrame:
    n = len(indices)
    return pd.DataFrame({
        "scene": "s", "index": list(indices), "name": [f"{i:06d}.png" for i in indices],
        "status": "registered" if registered else "failed", "reason": "" if registered else "too few 2D-3D matches (3 < 25)",
        "num_keypoints": 100, "num_matches": 50, "num_inliers": 40, "inlier_ratio": 0.8, "reprojection_error": 1.0,
        "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0, "tx": np.arange(n, dtype=float), "ty": 0.0, "tz": 0.0,
        "retrieved": "", "undistorted_path": "",
    })


def test_names_parse_and_reject_bad_ones():
    assert shard_names(3) == ["1of3", "2of3", "3of3"]
    assert Shard.parse("2of3") == Shard(2, 3) and Shard(2, 3).name == "2of3"
    for bad in ("0of3", "4of3", "2-3", "of3", "1of0"):
        with pytest.raises(ShardError, match="shard"):
            Shard.parse(bad)
    with pytest.raises(ShardError, match="integer 1..999"):
        shard_names(0)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20])
def test_shards_partition_the_frames_round_robin(n):
    frames = pd.DataFrame({"index": np.arange(17), "role": "blurry"})
    parts = [Shard(k, n).select(frames)["index"].tolist() for k in range(1, n + 1)]
    assert sorted(sum(parts, [])) == list(range(17))  # every frame exactly once
    assert max(map(len, parts)) - min(map(len, parts)) <= 1  # balanced
    assert parts[0][:2] == ([0, n] if n < 17 else [0])  # every n-th frame: each shard samples the whole video


def test_merge_restores_the_scene_table_in_frame_order():
    full = poses_table(range(10))
    shards = {s: Shard.parse(s).select(full) for s in shard_names(3)}
    merged = merge_shard_tables(shards, POSES_INITIAL_SCHEMA, "t")
    pd.testing.assert_frame_equal(merged, full[POSES_INITIAL_SCHEMA.names])
    # more shards than frames: empty shards are fine
    shards = {s: Shard.parse(s).select(full.head(2)) for s in shard_names(4)}
    assert merge_shard_tables(shards, POSES_INITIAL_SCHEMA, "t")["index"].tolist() == [0, 1]


def test_merge_refuses_incomplete_or_mixed_shards():
    full = poses_table(range(9))
    shards = {s: Shard.parse(s).select(full) for s in shard_names(3)}
    with pytest.raises(ShardError, match=r"scene 'x' poses_initial: shards \['1of3', '3of3'\] are not a complete set"):
        merge_shard_tables({k: v for k, v in shards.items() if k != "2of3"}, POSES_INITIAL_SCHEMA, "scene 'x' poses_initial")
    with pytest.raises(ShardError, match="not a complete set"):
        merge_shard_tables({**shards, "1of2": shards["1of3"]}, POSES_INITIAL_SCHEMA, "t")
    wrong = {**shards, "2of3": full.iloc[[0, 1]]}
    with pytest.raises(ShardError, match=r"shard 2of3 holds frames \[0\] of other shards"):
        merge_shard_tables(wrong, POSES_INITIAL_SCHEMA, "t")


def test_merged_poses_must_pass_the_scene_registration_share(tmp_path):
    failed = poses_table(range(6), registered=False)
    failed.loc[0, "status"] = "registered"
    paths = []
    for name in shard_names(2):
        path = tmp_path / "shards" / name / "poses_initial.parquet"
        write_table(Shard.parse(name).select(failed), path, POSES_INITIAL_SCHEMA)
        paths.append(path)
    out = tmp_path / "poses_initial.parquet"
    with pytest.raises(RegistrationError, match=r"scene 's': only 1/6 blurry frames registered \(17% < estimate_pose.min_registered_share = 30%\).*too few 2D-3D matches"):
        merge_scene_shards("s", "poses_initial", paths, out, min_registered_share=0.3)
    assert not out.exists()
    merged = merge_scene_shards("s", "poses_initial", paths, out, min_registered_share=0.1)
    assert read_table(out, POSES_INITIAL_SCHEMA)["index"].tolist() == list(range(6)) == merged["index"].tolist()
