"""The CutMix-Dynamic bank: its sources (paired datasets in two layouts, our own split verified against the
render), the weights-free detector on real photos of people, and the bank's record of every patch."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import repo_data
from gsrealblur.config import ConfigError, validate_config
from gsrealblur.deblur.bank import BankSource, box_iou, build_bank, lowfreq_psnr, source_pairs
from gsrealblur.deblur.bank_rule import DynamicBankSettings, bank_sources, run_dynamic_bank
from gsrealblur.deblur.data import PairRecord
from gsrealblur.deblur.detect import HogPeopleDetector
from gsrealblur.io import read_image, write_image

# Hand-checked centres of the people in the test photos (pixels): the walker of people/01.jpg (1024x768)
# and the group at the left of images/24.jpg (800x600). images/16.jpg has nobody in it.
WALKER = (447, 499)
GROUP = (45, 360)


def motion_blur(image: np.ndarray, length: int = 5) -> np.ndarray:
    """A known blur: a horizontal line kernel of ``length`` px."""
    k = np.zeros((length, length), np.float32)
    k[length // 2, :] = 1.0 / length
    return cv2.filter2D(image, -1, k, borderType=cv2.BORDER_REFLECT)


def photos() -> dict[str, np.ndarray]:
    lund = repo_data("lund")
    return {"01": read_image(lund / "people" / "01.jpg"), "24": read_image(lund / "images" / "24.jpg"), "16": read_image(lund / "images" / "16.jpg")}


def contains(box, point) -> bool:
    x, y, w, h = box
    return x <= point[0] < x + w and y <= point[1] < y + h


def test_the_weights_free_detector_finds_real_people_and_only_reports_person():
    det = HogPeopleDetector()  # the bank's default min_score 0.5
    assert det.classes == (0,)
    imgs = photos()
    for img in (imgs["01"], motion_blur(imgs["01"])):
        found = det(img)
        assert found and all(d.class_id == 0 for d in found)
        best = max(found, key=lambda d: d.score)
        assert contains(best.box, WALKER) and best.score > 1.0
        assert 60 <= best.box[2] <= 160  # the walker is ~73 px wide: the box is the person, not the street
    assert any(contains(d.box, GROUP) for d in det(motion_blur(imgs["24"])))
    assert det(imgs["16"]) == [] and det(motion_blur(imgs["16"])) == []


def write_gopro_tree(root: Path, imgs: dict[str, np.ndarray]) -> Path:
    """A GoPro-layout dataset: root/<sequence>/{blur,sharp}/<frame>.png, blurred by the known kernel."""
    for seq, names in (("GOPR0001_00_00", ["01", "16"]), ("GOPR0002_00_00", ["24"])):
        for name in names:
            write_image(root / seq / "sharp" / f"{name}.png", imgs[name])
            write_image(root / seq / "blur" / f"{name}.png", motion_blur(imgs[name]))
    return root


def test_a_paired_dataset_with_people_fills_the_bank_with_their_boxes(tmp_path):
    root = write_gopro_tree(tmp_path / "GOPRO_Large" / "train", photos())
    settings = {"extra": [{"name": "gopro", "layout": "gopro", "root": str(root)}]}
    table = run_dynamic_bank(None, settings, tmp_path / "bank")
    assert len(table) == 3 and set(table.class_name) == {"person"} and set(table.dataset) == {"gopro"}  # as docs/deblurring.md says
    assert (table.detector == "opencv-hog-people").all() and not table.verified.any()
    by_file = {name: g for name, g in table.groupby("source")}
    assert set(by_file) == {"GOPR0001_00_00/01.png", "GOPR0002_00_00/24.png"}  # nobody in frame 16
    walker = by_file["GOPR0001_00_00/01.png"]
    assert sorted(walker.score.round(1)) == [0.7, 2.3] and by_file["GOPR0002_00_00/24.png"].score.round(1).tolist() == [1.6]
    assert all(contains(b, WALKER) for b in walker[["x", "y", "width", "height"]].values.tolist())
    assert any(contains(b, GROUP) for b in by_file["GOPR0002_00_00/24.png"][["x", "y", "width", "height"]].values.tolist())
    assert (table.score >= 0.5).all() and table.lowfreq_psnr.gt(30).all()  # a 5 px blur hardly changes a x4-downsampled patch
    # the patches are the boxes of the blurry and the sharp frame, aligned
    r = walker.sort_values("score").iloc[-1]
    blurry = read_image(tmp_path / "bank" / r.blurry_path)
    sharp = read_image(tmp_path / "bank" / r.sharp_path)
    src = read_image(root / "GOPR0001_00_00" / "sharp" / "01.png")
    assert blurry.shape == sharp.shape == (r.height, r.width, 3)
    np.testing.assert_array_equal(sharp, src[r.y : r.y + r.height, r.x : r.x + r.width])
    summary = json.loads((tmp_path / "bank" / "summary.json").read_text())
    assert summary["detector_classes"] == ["person"] and summary["frames"] == {"gopro": 3} and summary["patches"] == len(table)
    assert summary["by_class"] == {"person": len(table)}


def test_the_folders_layout_matches_relative_names_and_bad_entries_say_what_is_wrong(tmp_path):
    imgs = photos()
    for name in ("01", "16"):  # REDS-style: train_blur/<seq>/<frame> beside train_sharp/<seq>/<frame>
        write_image(tmp_path / "train_blur" / "000" / f"{name}.png", motion_blur(imgs[name]))
        write_image(tmp_path / "train_sharp" / "000" / f"{name}.png", imgs[name])
    src = source_pairs({"name": "reds", "blurry": str(tmp_path / "train_blur"), "sharp": str(tmp_path / "train_sharp")})
    assert src.name == "reds" and [p.name for p in src.pairs] == ["000/01.png", "000/16.png"] and not src.verify
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"dynamic_bank.extra\[0\]: no sequence folder in .*empty has a 'blur/' folder"):
        bank_sources(DynamicBankSettings(extra=[{"layout": "gopro", "root": str(tmp_path / "empty")}]), None)
    with pytest.raises(FileNotFoundError, match="no sharp counterpart"):
        (tmp_path / "train_sharp" / "000" / "16.png").unlink()
        source_pairs({"blurry": str(tmp_path / "train_blur"), "sharp": str(tmp_path / "train_sharp")})
    with pytest.raises(ValueError, match="own_dataset is true but no dataset folder"):
        bank_sources(DynamicBankSettings(own_dataset=True), None)


def test_the_config_schema_takes_both_layouts_and_refuses_half_entries():
    import yaml

    root = Path(__file__).parents[1]
    config = yaml.safe_load((root / "config" / "config.yaml").read_text())
    schema = root / "workflow" / "schemas" / "config.schema.yaml"
    ok = [{"name": "a", "blurry": "x", "sharp": "y"}, {"name": "g", "layout": "gopro", "root": "r", "blur_folder": "blur_gamma"}]
    validate_config({**config, "dynamic_bank": {**config["dynamic_bank"], "extra": ok}}, schema, [])
    for bad, why in (({"blurry": "x"}, "sharp"), ({"layout": "gopro", "blurry": "x", "sharp": "y"}, "root"), ({"root": "r"}, "blurry")):
        with pytest.raises(ConfigError, match=f"dynamic_bank.extra.0.*'{why}'"):
            validate_config({**config, "dynamic_bank": {**config["dynamic_bank"], "extra": [bad]}}, schema, [])


def test_our_own_pairs_bank_a_detection_only_where_the_render_confirms_it(tmp_path):
    """Own-dataset mining: the sharp side is a static render. A walker present in both is banked (IoU and
    low-frequency agreement recorded); one the render lacks, or one whose patches disagree at low frequency
    (the render far darker there), is not."""
    walker_frame = photos()["01"]
    x, y, w, h = 380, 300, 140, 290  # the walker and his surroundings
    erased = walker_frame.copy()
    erased[y : y + h, x : x + w] = walker_frame[y : y + h, x - 250 : x - 250 + w]  # street from further left: nobody there
    darker = walker_frame.copy()
    darker[y : y + h, x : x + w] *= 0.45
    cases = {"present": walker_frame, "erased": erased, "darker": darker, "holed": walker_frame}
    full = np.full(walker_frame.shape[:2], 255, np.uint8)
    holed = full.copy()
    holed[WALKER[1] - 5 : WALKER[1] + 5, WALKER[0] - 5 : WALKER[0] + 5] = 0  # a 10 px hole of the render on the walker
    pairs = []
    for name, sharp in cases.items():
        write_image(tmp_path / "blurry" / f"{name}.png", motion_blur(walker_frame))
        write_image(tmp_path / "sharp" / f"{name}.png", sharp)
        write_image(tmp_path / "mask" / f"{name}.png", holed if name == "holed" else full)
        pairs.append(PairRecord(f"scene/{name}.png", tmp_path / "blurry" / f"{name}.png", tmp_path / "sharp" / f"{name}.png",
                                tmp_path / "mask" / f"{name}.png"))
    table = build_bank([BankSource("own", pairs, verify=True)], HogPeopleDetector(), tmp_path / "bank", min_iou=0.5, min_lowfreq_psnr=25.0)
    assert set(table.source) == {"scene/present.png"} and table.verified.all() and (table.dataset == "own").all()
    assert table.match_iou.ge(0.5).all() and table.sharp_score.ge(0.5).all() and table.lowfreq_psnr.ge(25).all()
    rejected = json.loads((tmp_path / "bank" / "summary.json").read_text())["rejected"]
    assert rejected["no_match_in_sharp"] >= 1 and rejected["lowfreq_mismatch"] >= 1 and rejected["holes"] >= 1  # a patch is pasted as covered
    # the same pairs unverified (a source that is not a render) bank all three
    loose = build_bank([BankSource("paired", pairs)], HogPeopleDetector(), tmp_path / "bank2")
    assert set(loose.source) == {f"scene/{n}.png" for n in cases} - {"scene/holed.png"} and loose.match_iou.isna().all()


def test_box_iou_and_lowfreq_psnr():
    assert box_iou((0, 0, 10, 10), (5, 0, 10, 10)) == pytest.approx(50 / 150)
    assert box_iou((0, 0, 10, 10), (20, 20, 5, 5)) == 0.0
    rng = np.random.default_rng(0)
    a = rng.random((64, 64, 3)).astype(np.float32)
    assert lowfreq_psnr(a, a) == float("inf")
    assert lowfreq_psnr(a, np.clip(a + 0.1, 0, 1)) < 21.0


def test_cutmix_dynamic_pastes_the_bank_patches_and_the_log_counts_them(tmp_path):
    from gsrealblur.deblur.nafnet import NAFNetConfig
    from gsrealblur.deblur.settings import CutMixSettings, TrainDeblurSettings
    from gsrealblur.deblur.train import DeblurTrainer

    root = write_gopro_tree(tmp_path / "gopro", photos())
    bank = tmp_path / "bank"
    n_patches = len(run_dynamic_bank(None, {"extra": [{"layout": "gopro", "root": str(root)}]}, bank))
    pairs = []
    for i, name in enumerate(["16", "24"]):  # training pairs: two street frames, 200x150
        img = cv2.resize(photos()[name], (200, 150), interpolation=cv2.INTER_AREA)
        write_image(tmp_path / "train" / "b" / f"{i}.png", motion_blur(img))
        write_image(tmp_path / "train" / "s" / f"{i}.png", img)
        pairs.append(PairRecord(f"{i}.png", tmp_path / "train" / "b" / f"{i}.png", tmp_path / "train" / "s" / f"{i}.png"))
    s = TrainDeblurSettings(model=NAFNetConfig(width=4, enc_blocks=[1], middle_blocks=1, dec_blocks=[1]), iterations=40, batch_size=4, crop_size=64,
                            val_every=0, checkpoint_every=0, log_every=10, cutmix=CutMixSettings(mode="dynamic", prob=0.5, soft_border=2))
    trainer = DeblurTrainer(pairs, [], bank, s)
    assert len(trainer.bank) == n_patches >= 2
    trainer.train()
    rows = trainer.log_rows
    assert [r["samples"] for r in rows] == [40] * 4 and [r["epoch"] for r in rows] == [20.0, 40.0, 60.0, 80.0]  # 2 pairs, batch 4
    pasted = sum(r["pasted"] for r in rows)
    assert pasted == trainer.pasted and 0 < pasted < 160, [r["pasted"] for r in rows]  # prob 0.5 of 160 samples
    always = DeblurTrainer(pairs, [], bank, TrainDeblurSettings(**{**s.__dict__, "iterations": 10, "cutmix": CutMixSettings(mode="dynamic", prob=1.0, soft_border=2)}))
    always.train()
    assert always.pasted == sum(r["pasted"] for r in always.log_rows) == 40  # prob 1: every one of the 10 x 4 samples
    none = DeblurTrainer(pairs, [], bank, TrainDeblurSettings(**{**s.__dict__, "cutmix": CutMixSettings(mode="none")}))
    none.train()
    assert sum(r["pasted"] for r in none.log_rows) == 0


def test_a_line_kernel_has_the_length_and_direction_asked():
    """The demo set's motion kernel: unit sum, and the second moments of a line of length L (variance L^2/12 along
    it, to the width of one anti-aliased pixel across it) at the angle asked (y down, so 60 degrees rises)."""
    from gsrealblur.deblur.demo_pairs import line_kernel

    for length, angle in ((9.0, 0.0), (9.0, 60.0), (5.0, 90.0)):
        k = line_kernel(length, angle)
        assert k.shape[0] % 2 == 1 and k.sum() == pytest.approx(1.0, abs=1e-6)
        ys, xs = np.mgrid[: k.shape[0], : k.shape[1]] - (k.shape[0] - 1) / 2
        direction = np.array([np.cos(np.radians(angle)), -np.sin(np.radians(angle))])
        along = xs * direction[0] + ys * direction[1]
        across = -xs * direction[1] + ys * direction[0]
        assert (k * along).sum() == pytest.approx(0.0, abs=1e-3) and (k * across).sum() == pytest.approx(0.0, abs=1e-3)
        assert (k * along**2).sum() == pytest.approx((length**2 - 1) / 12, rel=0.2)
        assert (k * across**2).sum() < 0.25


def test_the_demo_dynamic_set_blurs_the_people_only_and_the_bank_finds_them(tmp_path):
    """Rule demo_dynamic on the walker and the group photos: one pair per photo, length and angle; the blurry image
    equals the photo away from the people and is smoother on them; the bank (HOG, no weights) banks patches from
    every pair, each within the blurred box. A photo with nobody in it gives no pair."""
    from gsrealblur.deblur.bank import build_bank, source_pairs
    from gsrealblur.deblur.demo_pairs import DemoDynamicSettings, make_demo_pairs

    lund = repo_data("lund")
    photos = [lund / "people" / "01.jpg", lund / "images" / "24.jpg", lund / "images" / "16.jpg"]
    summary = make_demo_pairs(photos, DemoDynamicSettings(blur_px=[5.0, 9.0], angles_deg=[0.0]), tmp_path / "pairs")
    assert [p["name"] for p in summary["pairs"]] == ["01_l5_a0.png", "01_l9_a0.png", "24_l5_a0.png", "24_l9_a0.png"]
    assert summary["photos_without_people"] == ["16.jpg"]
    walker = summary["pairs"][1]
    assert any(contains(b, WALKER) for b in walker["boxes"])
    blurry, sharp = (read_image(tmp_path / "pairs" / role / "01_l9_a0.png") for role in ("blurry", "sharp"))
    x, y, w, h = next(b for b in walker["boxes"] if contains(b, WALKER))
    far = np.ones(sharp.shape[:2], bool)
    far[max(0, y - h) : y + 2 * h, max(0, x - w) : x + 2 * w] = False
    assert np.abs(blurry - sharp)[far].max() <= 1 / 255  # untouched away from the person (8-bit rounding)
    grad = lambda im: np.abs(np.diff(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)[y : y + h, x : x + w], axis=1)).mean()  # noqa: E731
    assert grad(blurry) < 0.7 * grad(sharp)  # horizontal motion smooths the person along x
    table = build_bank([source_pairs({"name": "demo-people", "blurry": str(tmp_path / "pairs" / "blurry"), "sharp": str(tmp_path / "pairs" / "sharp")})],
                       HogPeopleDetector(0.5), tmp_path / "bank")
    assert {"01_l5_a0.png", "24_l5_a0.png"} <= set(table.source) and (table.dataset == "demo-people").all()
