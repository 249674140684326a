"""Curation: PIQE, gates and reasons, review decisions, patches, the packed manifest."""

import threading

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import skimage.data

from gsrealblur.io import POSES_REFINED_SCHEMA
from gsrealblur.curate.filter import (FilterSettings, PatchSettings, ReviewFileError, count_reasons, filter_scene, patch_boxes,
                                      read_reviews)
from gsrealblur.curate.pack import PackSettings, SceneInputs, pack_dataset
from gsrealblur.metrics import make_scorer, piqe
from gsrealblur.curate.review import ReviewStore
from gsrealblur.io import SCORES_SCHEMA
from gsrealblur.io import MANIFEST_SCHEMA, POSE_COLUMNS, read_image, write_image


def photo(name="astronaut", size=(320, 240)):
    img = getattr(skimage.data, name)()
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


@pytest.mark.parametrize("name", ["astronaut", "coffee", "chelsea"])
def test_piqe_ranks_clean_photos_above_noisy_and_blurred_copies(name):
    img = getattr(skimage.data, name)() / 255.0
    noisy = np.clip(img + np.random.default_rng(0).normal(0, 0.08, img.shape), 0, 1)
    blurred = cv2.GaussianBlur(img, (0, 0), 3)
    clean = piqe(img)
    assert 0 <= clean <= 100
    assert clean < piqe(noisy) - 10
    assert clean < piqe(blurred) - 10


def test_piqe_rejects_an_image_smaller_than_one_block_and_scores_a_flat_image_worst():
    with pytest.raises(ValueError, match="at least 16x16"):
        piqe(np.zeros((8, 30, 3)))
    assert piqe(np.full((64, 64, 3), 0.5)) == 100.0


def test_scorer_choice_and_missing_weights(tmp_path):
    assert make_scorer("auto", None).name == "piqe"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        make_scorer("musiq", str(tmp_path / "nope.pth"))
    with pytest.raises(ValueError, match="score.weights"):
        make_scorer("musiq", None)


def test_review_file_errors_name_the_file_and_line(tmp_path):
    path = tmp_path / "demo.tsv"
    path.write_text("name\tdecision\tnote\ttime\na.png\taccept\t\t\nb.png\tmaybe\t\t\n")
    with pytest.raises(ReviewFileError, match=r"demo.tsv line 3: decision 'maybe'"):
        read_reviews(path)
    path.write_text("frame\tverdict\n")
    with pytest.raises(ReviewFileError, match="header lacks"):
        read_reviews(path)
    path.write_text("name\tdecision\tnote\ttime\na.png\taccept\t\t\na.png\treject\tsecond thoughts\t\n")
    assert read_reviews(path).to_dict("records") == [{"name": "a.png", "decision": "reject", "note": "second thoughts", "time": ""}]
    assert read_reviews(tmp_path / "missing.tsv").empty


def test_patch_boxes_cover_the_image_flush_with_the_border():
    boxes = patch_boxes(320, 240, 128, 96)
    assert {(x, y) for x, y, _, _ in boxes} == {(x, y) for x in (0, 96, 192) for y in (0, 96, 112)}
    cover = np.zeros((240, 320), bool)
    for x, y, w, h in boxes:
        assert x + w <= 320 and y + h <= 240
        cover[y : y + h, x : x + w] = True
    assert cover.all()
    assert patch_boxes(100, 80, 128, 96) == [(0, 0, 100, 80)]


# ---------------------------------------------------------------- a small synthetic scene on disk
def make_scene(tmp_path, scene="s1", n=6):
    """Blurry/sharp/alpha PNGs of real photos and the refine, render and score tables of ``n`` frames.

    Frame 0: not registered (no render). Frame 1: BPR flagged. Frame 2: holes in the render. Frame 3:
    off-centre kernel. Frames 4, 5: good."""
    d = tmp_path / scene
    for sub in ("blurry", "sharp", "alpha", "inspect"):
        (d / sub).mkdir(parents=True)
    refined, renders, scores = [], [], []
    for i in range(n):
        name = f"{i:06d}.png"
        status = "skipped" if i == 0 else "flagged" if i == 1 else "refined"
        pose = dict(zip(POSE_COLUMNS, [1.0, 0, 0, 0, 0.1 * i, 0, 0]))
        refined.append({"scene": scene, "index": i, "name": name, "status": status, "flags": "not_registered" if i == 0 else "diverged" if i == 1 else "",
                        **pose, **{c + "_init": v for c, v in pose.items()}, "delta_rotation_deg": 0.05 * i, "delta_translation": 0.01 * i,
                        "loss_initial": 0.1, "loss_final": 0.05, "centroid_offset_initial_px": 1.0, "centroid_offset_final_px": 3.0 if i == 3 else 0.2,
                        "coverage": 1.0, "iterations": 10, "seconds": 1.0, "kernel_magnitude_px": 5.0 + i, "kernel_orientation_deg": 10.0 * i,
                        "loss_trace": [0.1, 0.05]})
        if i == 0:
            continue
        sharp = photo(["astronaut", "coffee", "chelsea"][i % 3])
        blurry = cv2.GaussianBlur(sharp, (0, 0), 2)
        alpha = np.ones((240, 320), np.float32)
        if i == 2:
            alpha[:, :80] = 0  # a quarter of the render uncovered
        for sub, img in (("blurry", blurry), ("sharp", sharp), ("alpha", alpha), ("inspect", sharp)):
            write_image(d / sub / name, img)
        renders.append({"scene": scene, "index": i, "name": name, "pose_status": status, "flags": "", "blurry_path": str(d / "blurry" / name),
                        "sharp_path": str(d / "sharp" / name), "alpha_path": str(d / "alpha" / name), "inspect_path": str(d / "inspect" / name),
                        "coverage": float((alpha > 0.5).mean())})
        scores.append({"scene": scene, "index": i, "name": name, "quality": 30.0, "quality_scorer": "piqe", "hole_share": float((alpha < 0.5).mean()),
                       "camera_distance": 0.5, "centroid_offset_px": 3.0 if i == 3 else 0.2, "lowfreq_psnr": 30.0, "blur_magnitude_px": 4.0 + i,
                       "blur_minor_px": 1.0, "blur_orientation_deg": 15.0 * i, "flow_lowfreq_px": 1.8 if i == 5 else float("nan") if i == 4 else 0.3})
    return (pd.DataFrame(refined, columns=POSES_REFINED_SCHEMA.names), pd.DataFrame(renders), pd.DataFrame(scores, columns=SCORES_SCHEMA.names))


GATE = {"passed": True, "mean_holdout_psnr": 31.0, "gate_psnr": 28.0}


def run_filter(tmp_path, reviews=None, gate=GATE, **settings):
    refined, renders, scores = make_scene(tmp_path)
    s = FilterSettings(patches=PatchSettings(size=128, stride=96, max_hole_share=0.0), **settings)
    reviews = reviews if reviews is not None else read_reviews(None)
    pairs, patches = filter_scene("s1", refined, scores, renders, gate, reviews, s, tmp_path / "pairs.parquet", tmp_path / "patches.parquet")
    return pairs.set_index("name"), patches, (refined, renders, scores)


def test_filter_gives_every_pair_all_its_reasons(tmp_path):
    pairs, patches, _ = run_filter(tmp_path)
    reasons = pairs.reasons.to_dict()
    assert reasons == {"000000.png": "not_registered", "000001.png": "pose_flagged", "000002.png": "holes", "000003.png": "kernel_off_centre",
                       "000004.png": "", "000005.png": ""}
    assert pairs.kept.to_dict() == {n: r == "" for n, r in reasons.items()}
    assert count_reasons(pairs.reset_index()) == {"not_registered": 1, "pose_flagged": 1, "holes": 1, "kernel_off_centre": 1}
    assert set(patches["index"]) == {4, 5} and len(patches) == 2 * 9 and patches.kept.all()
    # the same pairs with a stricter quality gate and a failed scene gate
    pairs, _, _ = run_filter(tmp_path / "b", gate={"passed": False, "mean_holdout_psnr": 20.0}, piqe_max=25.0)
    assert pairs.loc["000004.png", "reasons"] == "scene_gate_failed low_quality" and not pairs.kept.any()


def test_the_flow_gate_rejects_misaligned_pairs_and_null_switches_it_off(tmp_path):
    """``filter.max_flow_px`` on score's ``flow_lowfreq_px``: frame 5 reads 1.8 px, frame 4 could not be measured
    (NaN: no texture), the others 0.3 px."""
    pairs, _, _ = run_filter(tmp_path / "a", max_flow_px=1.0)
    assert pairs.loc["000005.png", "reasons"] == "flow_misaligned" and not pairs.loc["000005.png", "kept"]
    assert pairs.loc["000004.png", "kept"]  # unmeasured is not misaligned
    assert pairs.loc["000003.png", "reasons"] == "kernel_off_centre"  # 0.3 px: not this gate's
    pairs, _, _ = run_filter(tmp_path / "b", max_flow_px=2.0)
    assert pairs.loc["000005.png", "kept"]
    pairs, _, _ = run_filter(tmp_path / "c", max_flow_px=None)
    assert "flow_misaligned" not in " ".join(pairs.reasons) and FilterSettings().max_flow_px is None  # off by default


def test_review_decisions_reject_or_rescue_pairs_but_not_frames_without_a_render(tmp_path):
    reviews = pd.DataFrame([{"name": "000002.png", "decision": "accept", "note": "holes are in the sky", "time": ""},
                            {"name": "000004.png", "decision": "reject", "note": "ghosting", "time": ""},
                            {"name": "000001.png", "decision": "accept", "note": "", "time": ""}])
    pairs, patches, _ = run_filter(tmp_path, reviews=reviews)
    assert pairs.loc["000002.png", "kept"] and pairs.loc["000002.png", "reasons"] == "holes"
    assert not pairs.loc["000004.png", "kept"] and pairs.loc["000004.png", "reasons"] == "rejected_in_review"
    assert not pairs.loc["000001.png", "kept"]  # a flagged BPR pose cannot be accepted into the dataset
    holes = patches[patches["index"] == 2]
    assert (~holes.kept).sum() > 0 and (holes.loc[~holes.kept, "reason"] == "holes").all()
    assert (holes.loc[holes.kept, "x"] >= 80).all()  # only patches clear of the uncovered left quarter survive


def test_pack_writes_a_manifest_pandas_and_pyarrow_read_with_the_declared_schema(tmp_path):
    pairs, patches, (refined, renders, scores) = run_filter(tmp_path)
    scene = SceneInputs("s1", pairs.reset_index(), patches, scores, refined, renders, GATE)
    out = tmp_path / "dataset"
    manifest = pack_dataset([scene], PackSettings(test_share=0.34), out)
    table = pq.read_table(out / "manifest.parquet")
    assert table.schema.equals(MANIFEST_SCHEMA)
    df = pd.read_parquet(out / "manifest.parquet")
    pair_rows = df[df.kind == "pair"].set_index("frame")
    assert len(pair_rows) == 6 and pair_rows.kept.sum() == 2
    assert pair_rows.split.tolist() == ["train"] * 3 + ["val"] + ["test"] * 2  # one scene: by frames (tests/test_splits.py)
    for rel in pair_rows.loc[pair_rows.kept, "blurry_path"].tolist() + df.loc[df.kind == "patch", "sharp_path"].tolist():
        assert (out / rel).is_file()
    assert pair_rows.loc[~pair_rows.kept, "blurry_path"].isna().all()
    assert pair_rows.loc["000003.png", "reasons"] == "kernel_off_centre"
    assert pair_rows.loc["000004.png", "image_width"] == 320 and pair_rows.loc["000004.png", "blur_magnitude_px"] == pytest.approx(8.0)
    assert pair_rows.loc["000005.png", "flow_lowfreq_px"] == pytest.approx(1.8) and np.isnan(pair_rows.loc["000004.png", "flow_lowfreq_px"])
    assert "`flow_lowfreq_px`" in (out / "README.md").read_text()  # the card says what the column is
    patch_rows = df[df.kind == "patch"]
    assert len(patch_rows) == 18 and (patch_rows.patch_width == 128).all()
    p = patch_rows.iloc[4]
    crop = cv2.imread(str(out / p.blurry_path))
    full = cv2.imread(str(out / pair_rows.loc[p.frame, "blurry_path"]))
    x, y = int(p.patch_x), int(p.patch_y)
    np.testing.assert_array_equal(crop, full[y : y + 128, x : x + 128])
    card = (out / "README.md").read_text()
    assert "**2 of 6 pairs kept**" in card and "| kernel_off_centre | 1 |" in card
    for fig in ("holdout_psnr", "pose_corrections", "blur_distribution", "reasons", "contact_sheet"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 1000
    assert manifest.shape[0] == table.num_rows


def test_review_store_survives_concurrent_writers_and_undo(tmp_path):
    path = tmp_path / "reviews" / "s1.tsv"
    store = ReviewStore(path)

    errors: list[str] = []

    def worker(k):
        try:
            for i in range(20):
                store.set(f"{k}_{i:02d}.png", "accept" if i % 2 else "reject")
                seen = read_reviews(path)  # the file is a valid table at every moment, holding this writer's decision
                assert f"{k}_{i:02d}.png" in set(seen.name), f"{k}_{i:02d}.png missing after its write"
        except Exception as e:  # noqa: BLE001 - an exception in a thread would only be a warning: report it to the test
            errors.append(f"writer {k}: {type(e).__name__}: {e}")

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    table = read_reviews(path)
    assert len(table) == 80 and set(table.decision) == {"accept", "reject"}
    store.set("0_00.png", "accept")
    assert store.undo() == "0_00.png"
    assert read_reviews(path).set_index("name").loc["0_00.png", "decision"] == "reject"
    assert ReviewStore(path).decisions["3_19.png"]["decision"] == "accept"  # reloaded from disk
    assert not list(path.parent.glob(".*.tmp"))


def test_pack_records_the_colour_model_and_match_colour_applies_it_to_the_sharp_images(tmp_path):
    pairs, patches, (refined, renders, scores) = run_filter(tmp_path)
    coeffs = [1.2, 0, 0, 0.02, 0, 1.0, 0, 0.0, 0, 0, 0.8, -0.01]  # warmer and brighter blurry frames
    scores["colour_model"] = "gain_offset"
    scores["colour_coefficients"] = [coeffs] * len(scores)
    manifests = {}
    for match in (False, True):
        scene = SceneInputs("s1", pairs.reset_index(), patches, scores, refined, renders, GATE)
        out = tmp_path / f"dataset_{match}"
        manifests[match] = pack_dataset([scene], PackSettings(test_share=0.34, match_colour=match), out).set_index("frame")
        m = manifests[match]
        row = m[(m.kind == "pair")].loc["000004.png"]
        assert row.colour_model == "gain_offset" and list(row.colour_coefficients) == coeffs
        assert row.sharp_colour_matched == match
        original = read_image(renders.set_index("name").loc["000004.png", "sharp_path"])
        packed = read_image(out / row.sharp_path)
        expected = np.clip(original * [1.2, 1.0, 0.8] + [0.02, 0.0, -0.01], 0, 1) if match else original
        assert np.abs(packed - expected).max() <= 1 / 255 + 1e-6
        patch = m[m.kind == "patch"].iloc[0]
        crop = read_image(out / patch.sharp_path)
        full = read_image(out / m[m.kind == "pair"].loc[patch.name, "sharp_path"])
        np.testing.assert_array_equal(crop, full[int(patch.patch_y):int(patch.patch_y) + 128, int(patch.patch_x):int(patch.patch_x) + 128])
    assert not manifests[True][manifests[True].kind == "pair"].loc["000003.png", "sharp_colour_matched"]  # rejected: nothing packed
