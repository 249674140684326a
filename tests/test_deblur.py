"""Deblurring: NAFNet structure, CutMix pasting, the RealBlur protocol, training/resume, evaluation, blur stats."""

import cv2
import numpy as np
import pytest
import skimage.data
import torch

from gsrealblur.bpr.kernel import BlurMeasureSettings
from gsrealblur.deblur.blur_stats import BlurStatsSettings, pair_kernel_stats
from gsrealblur.deblur.bank import BankSource, build_bank
from gsrealblur.deblur.cutmix import paste, soft_mask
from gsrealblur.deblur.detect import DYNAMIC_CLASSES, HogPeopleDetector
from gsrealblur.deblur.data import PairRecord, augment, folder_pairs, pairs_digest
from gsrealblur.metrics import full_reference
from gsrealblur.deblur.nafnet import NAFNet, NAFNetConfig, count_parameters
from gsrealblur.deblur.inference import deblur_image
from gsrealblur.deblur.settings import CutMixSettings, TrainDeblurSettings
from gsrealblur.deblur.train import DeblurTrainer, cosine_lr, psnr_loss
from gsrealblur.io import file_sha256, write_image

# COCO's 80 detection classes in their index order (as YOLOv8 and the COCO API number them)
COCO80 = tuple(n.replace("_", " ") for n in (
    "person bicycle car motorcycle airplane bus train truck boat traffic_light fire_hydrant stop_sign parking_meter bench bird cat dog "
    "horse sheep cow elephant bear zebra giraffe backpack umbrella handbag tie suitcase frisbee skis snowboard sports_ball kite "
    "baseball_bat baseball_glove skateboard surfboard tennis_racket bottle wine_glass cup fork knife spoon bowl banana apple sandwich "
    "orange broccoli carrot hot_dog pizza donut cake chair couch potted_plant bed dining_table toilet tv laptop mouse remote keyboard "
    "cell_phone microwave oven toaster sink refrigerator book clock vase scissors teddy_bear hair_drier toothbrush").split())
TINY = NAFNetConfig(width=8, enc_blocks=[1, 1], middle_blocks=1, dec_blocks=[1, 1])


@pytest.fixture(autouse=True)
def one_torch_thread():
    """These models are tiny: one thread is as fast, and two on busy cores spin (seconds per step, not ms)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_nafnet_is_the_identity_at_initialisation_and_keeps_odd_sizes():
    """Zero-initialised residual scales: a fresh NAFBlock returns its input, so the fresh network is
    ``x + ending(U-Net of plain convolutions)`` (the same net with every block removed)."""
    from gsrealblur.deblur.nafnet import NAFBlock

    torch.manual_seed(0)
    block = NAFBlock(8)
    z = torch.randn(2, 8, 9, 11)
    assert torch.equal(block(z), z)
    model = NAFNet(TINY)
    x = torch.rand(2, 3, 37, 50)
    with torch.no_grad():
        y = model(x)
        assert y.shape == x.shape
        bare = NAFNet(NAFNetConfig(width=TINY.width, enc_blocks=[0] * len(TINY.enc_blocks), middle_blocks=0, dec_blocks=[0] * len(TINY.dec_blocks)))
        bare.load_state_dict({k: v for k, v in model.state_dict().items() if k in bare.state_dict()})
        torch.testing.assert_close(y, bare(x), rtol=0, atol=1e-6)
        trained = NAFNet(TINY)
        trained.load_state_dict(model.state_dict())
        for m in trained.modules():
            if isinstance(m, NAFBlock):
                m.beta.data.fill_(0.1)
        assert (trained(x) - y).abs().max() > 1e-3  # the blocks do act once their scales move
    paper = NAFNet(NAFNetConfig())
    assert 15e6 < count_parameters(paper) < 20e6  # NAFNet-width32 deblurring model: ~17 M parameters


def test_nafnet_backpropagates_into_every_parameter():
    torch.manual_seed(0)
    model = NAFNet(TINY)
    for m in model.modules():  # open the residual branches so every weight is on the gradient path
        if hasattr(m, "beta"):
            m.beta.data.fill_(0.1)
            m.gamma.data.fill_(0.1)
    psnr_loss(model(torch.rand(2, 3, 32, 32)), torch.rand(2, 3, 32, 32)).backward()
    assert all(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in model.parameters())


def test_psnr_loss_and_cosine_schedule():
    a, b = torch.zeros(1, 3, 4, 4), torch.full((1, 3, 4, 4), 0.1)
    assert float(psnr_loss(a, b)) == pytest.approx(-20.0, abs=1e-4)  # MSE 0.01 -> PSNR 20 dB -> loss -20
    assert cosine_lr(0, 100, 1e-3, 1e-6) == pytest.approx(1e-3)
    assert cosine_lr(50, 100, 1e-3, 1e-6) == pytest.approx(0.5 * (1e-3 + 1e-6))
    assert cosine_lr(100, 100, 1e-3, 1e-6) == pytest.approx(1e-6)


def test_paste_changes_input_and_target_exactly_inside_the_box():
    rng = np.random.default_rng(0)
    blurry, sharp = torch.rand(3, 64, 64), torch.rand(3, 64, 64)
    pb, ps = torch.rand(3, 20, 30), torch.rand(3, 20, 30)
    nb, ns, (x, y, w, h) = paste(blurry, sharp, pb, ps, rng, border=0)
    inside = torch.zeros(64, 64, dtype=torch.bool)
    inside[y : y + h, x : x + w] = True
    assert (w, h) == (30, 20)
    assert torch.equal(nb[:, ~inside], blurry[:, ~inside]) and torch.equal(ns[:, ~inside], sharp[:, ~inside])
    assert torch.equal(nb[:, y : y + h, x : x + w], pb) and torch.equal(ns[:, y : y + h, x : x + w], ps)
    # soft border: the same blend weights in input and target; the core is the patch itself
    nb, ns, (x, y, w, h) = paste(blurry, sharp, pb, ps, np.random.default_rng(1), border=4)
    m = soft_mask(h, w, 4)
    torch.testing.assert_close(nb[:, y : y + h, x : x + w], m * pb + (1 - m) * blurry[:, y : y + h, x : x + w])
    torch.testing.assert_close(ns[:, y : y + h, x : x + w], m * ps + (1 - m) * sharp[:, y : y + h, x : x + w])
    assert torch.equal(nb[:, y + 5 : y + h - 5, x + 5 : x + w - 5], pb[:, 5:-5, 5:-5])
    # a patch larger than the crop is cropped to fit
    nb, _, box = paste(blurry, sharp, torch.rand(3, 80, 90), torch.rand(3, 80, 90), rng)
    assert box == (0, 0, 64, 64)


def test_augment_applies_one_transform_to_both():
    rng = np.random.default_rng(3)
    x = torch.arange(3 * 5 * 7, dtype=torch.float32).reshape(3, 5, 7)
    for _ in range(10):
        a, b = augment(x, x.clone(), rng)
        assert torch.equal(a, b) and sorted(a.flatten().tolist()) == sorted(x.flatten().tolist())


def test_realblur_protocol_undoes_a_homography_and_an_intensity_scale():
    big = cv2.resize(skimage.data.astronaut(), (400, 320)).astype(np.float32) / 255
    H = np.array([[1.01, 0.01, 2.5], [-0.008, 0.995, -1.7], [1e-5, -2e-5, 1]], np.float32)
    T = np.array([[1, 0, -40], [0, 1, -40], [0, 0, 1]], np.float32)
    ref = big[40:280, 40:360]
    moved = cv2.warpPerspective(big, T @ H, (320, 240), flags=cv2.INTER_LINEAR) * 0.85
    plain, aligned = full_reference(moved, ref, "plain"), full_reference(moved, ref, "realblur")
    assert plain["psnr"] < 14 and plain["ssim"] < 0.4
    assert aligned["psnr"] > plain["psnr"] + 10 and aligned["ssim"] > 0.97
    same = full_reference(ref, ref, "realblur")
    assert same["psnr"] > 60 and same["ssim"] > 0.999
    with pytest.raises(ValueError, match="protocol"):
        full_reference(ref, ref, "fancy")


def test_tiled_deblurring_matches_whole_image_inference():
    torch.manual_seed(0)
    model = NAFNet(TINY).eval()
    for m in model.modules():
        if hasattr(m, "beta"):
            m.beta.data.fill_(0.05)
    img = np.random.default_rng(0).random((100, 140, 3)).astype(np.float32)
    with torch.no_grad():
        whole = deblur_image(model, img, torch.device("cpu"), tile=512)
        tiled = deblur_image(model, img, torch.device("cpu"), tile=64, overlap=24)
    assert tiled.shape == whole.shape
    assert np.abs(tiled - whole)[20:-20, 20:-20].mean() < 0.02  # blended tiles: no seams (receptive field differs at tile edges)


def make_pairs(tmp_path, n=4, size=(128, 96), blur=5):
    pairs = []
    for i, name in enumerate(["astronaut", "coffee", "chelsea", "rocket"][:n]):
        sharp = cv2.resize(getattr(skimage.data, name)(), size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        k = np.zeros((blur, blur), np.float32)
        k[blur // 2, :] = 1 / blur  # horizontal motion blur
        blurry = cv2.filter2D(sharp, -1, k, borderType=cv2.BORDER_REFLECT)
        for role, img in (("blurry", blurry), ("sharp", sharp)):
            write_image(tmp_path / role / f"{i:03d}.png", img)
        pairs.append(PairRecord(f"{i:03d}.png", tmp_path / "blurry" / f"{i:03d}.png", tmp_path / "sharp" / f"{i:03d}.png"))
    return pairs


def test_training_beats_the_blurry_input_on_held_out_images(tmp_path):
    """Trained on three photos, scored on a fourth it never saw (the same 5-px motion blur)."""
    pairs = make_pairs(tmp_path)
    assert folder_pairs(tmp_path / "blurry", tmp_path / "sharp") == pairs
    train, held_out = pairs[:3], pairs[3:]
    s = TrainDeblurSettings(model=TINY, iterations=300, batch_size=4, crop_size=64, lr=2e-3, val_every=0, checkpoint_every=0, log_every=100,
                            cutmix=CutMixSettings(mode="plain", prob=0.3, soft_border=2))
    trainer = DeblurTrainer(train, held_out, None, s)
    untrained, _ = trainer.validate()
    trainer.train()
    psnr_out, _ = trainer.validate()
    psnr_in = np.mean([full_reference(cv2.imread(str(p.blurry))[..., ::-1] / 255.0, cv2.imread(str(p.sharp))[..., ::-1] / 255.0, "plain")["psnr"] for p in held_out])
    # measured: untrained 14.2 dB (a random ending conv), input 29.78, trained 29.97 (lr 0: stays at 14.2)
    assert untrained < psnr_in - 10 and psnr_out > psnr_in + 0.1, (untrained, psnr_out, psnr_in)
    assert trainer.pasted > 0


def test_a_killed_training_resumes_to_the_uninterrupted_model(tmp_path):
    pairs = make_pairs(tmp_path, n=2)
    s = TrainDeblurSettings(model=TINY, iterations=60, batch_size=2, crop_size=32, val_every=0, checkpoint_every=20, log_every=10,
                            cutmix=CutMixSettings(mode="plain", prob=0.5, soft_border=2))
    full = DeblurTrainer(pairs, pairs, None, s)
    full.train()
    ckpt = tmp_path / "ckpt.pt"
    part = DeblurTrainer(pairs, pairs, None, s)
    part.train(ckpt, until=50)  # killed at 50: the last checkpoint is from iteration 40
    resumed = DeblurTrainer(pairs, pairs, None, s)
    assert resumed.load_checkpoint(ckpt) and resumed.iteration == 40
    resumed.train()
    assert [r["iteration"] for r in resumed.log_rows] == [r["iteration"] for r in full.log_rows]
    assert [(r["samples"], r["pasted"]) for r in resumed.log_rows] == [(r["samples"], r["pasted"]) for r in full.log_rows]  # counters resume too
    for a, b in zip(full.model.state_dict().values(), resumed.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    other = TrainDeblurSettings(**{**s.__dict__, "lr": 5e-4})
    assert not DeblurTrainer(pairs, pairs, None, other).load_checkpoint(ckpt)  # settings changed: start over
    state = torch.load(ckpt, weights_only=True)
    state.pop("format")  # a checkpoint written before the log's sample counters
    torch.save(state, ckpt)
    assert not DeblurTrainer(pairs, pairs, None, s).load_checkpoint(ckpt)  # an older format: start over, no KeyError


def test_a_checkpoint_is_resumed_only_on_the_pairs_and_bank_it_was_trained_on(tmp_path, caplog):
    """A dataset rebuilt between a kill and the rerun (one pair's pixels, the validation pair, the bank): the
    checkpoint is not resumed, and the log says which input changed."""
    import logging
    import shutil

    import pandas as pd

    pairs = make_pairs(tmp_path / "pairs", n=3)
    train, val = pairs[:2], pairs[2:]
    bank = tmp_path / "bank"
    (bank / "b").mkdir(parents=True)
    (bank / "s").mkdir()
    for k in ("b", "s"):
        shutil.copyfile(train[0].blurry if k == "b" else train[0].sharp, bank / k / "p0.png")
    pd.DataFrame([{"blurry_path": "b/p0.png", "sharp_path": "s/p0.png"}]).to_parquet(bank / "bank.parquet")
    s = TrainDeblurSettings(model=TINY, iterations=20, batch_size=2, crop_size=32, val_every=0, checkpoint_every=5, log_every=10,
                            cutmix=CutMixSettings(mode="dynamic", prob=0.5, soft_border=2))
    ckpt = tmp_path / "ckpt.pt"
    DeblurTrainer(train, val, bank, s).train(ckpt, until=12)  # killed at 12: checkpoint of iteration 10
    assert DeblurTrainer(train, val, bank, s).load_checkpoint(ckpt)  # the same inputs: resumed

    def starts_over(changed: str) -> None:
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="gsrealblur.deblur.train"):
            assert not DeblurTrainer(train, val, bank, s).load_checkpoint(ckpt)
        assert f"was trained on other {changed}; starting over" in caplog.text

    sharp = cv2.imread(str(train[1].sharp))
    original = train[1].sharp.read_bytes()
    cv2.imwrite(str(train[1].sharp), np.clip(sharp.astype(int) + 1, 0, 255).astype(np.uint8))  # one training pair rebuilt: +1 level
    starts_over("training pairs")
    train[1].sharp.write_bytes(original)
    original = val[0].blurry.read_bytes()
    cv2.imwrite(str(val[0].blurry), cv2.imread(str(val[0].blurry))[::-1].copy())  # the validation pair changed
    starts_over("validation pairs")
    val[0].blurry.write_bytes(original)
    shutil.copyfile(train[1].sharp, bank / "s" / "p0.png")  # the bank's patch changed
    starts_over("CutMix-Dynamic bank")
    shutil.copyfile(train[0].sharp, bank / "s" / "p0.png")
    assert DeblurTrainer(train, val, bank, s).load_checkpoint(ckpt)  # everything back: resumed again
    # the digests the manifest records stand in for hashing the files (a renamed pair is another pair)
    from dataclasses import replace

    hashed = [replace(p, file_hashes=(file_sha256(p.blurry), file_sha256(p.sharp), None)) for p in train]
    assert pairs_digest(hashed) == pairs_digest(train)
    assert pairs_digest([replace(train[0], name="renamed.png"), train[1]]) != pairs_digest(train)


def test_bank_keeps_only_dynamic_classes_and_records_the_detector(tmp_path):
    pairs = make_pairs(tmp_path, n=2, size=(160, 160))

    class FakeDetector:
        name = "fake"

        def __call__(self, image):
            from gsrealblur.deblur.detect import Detection

            return [Detection(0, 0.9, (10, 20, 40, 60)), Detection(62, 0.9, (0, 0, 50, 50)), Detection(16, 0.8, (150, 150, 30, 30))]

    table = build_bank([BankSource("fakeset", pairs)], FakeDetector(), tmp_path / "bank")
    assert table.class_name.tolist() == ["person", "person"] and (table.detector == "fake").all()  # chair (62) dropped, clipped dog too small
    assert (table.dataset == "fakeset").all() and table.source.tolist() == [p.name for p in pairs] and not table.verified.any()
    assert table[["x", "y", "width", "height"]].values.tolist() == [[10, 20, 40, 60]] * 2
    b = cv2.imread(str(tmp_path / "bank" / table.blurry_path[0]))
    assert b.shape == (60, 40, 3)
    # the ids are COCO's (the 80-class order YOLOv8 predicts in), checked name by name against that list
    assert {COCO80[i] for i in DYNAMIC_CLASSES} == set(DYNAMIC_CLASSES.values()) and len(DYNAMIC_CLASSES) == 9
    assert all(COCO80[i] == name for i, name in DYNAMIC_CLASSES.items())
    assert HogPeopleDetector()(np.zeros((64, 64, 3), np.float32)) == []  # smaller than its 64x128 window


def test_blur_stats_recovers_a_known_motion_blur(tmp_path):
    pairs = make_pairs(tmp_path, n=1, size=(200, 160), blur=9)
    st = pair_kernel_stats(pairs[0], BlurMeasureSettings(kernel_size=21))
    # a 9-px horizontal box: std 2.58 px -> 2-sigma extent ~10 px; orientation 0 (or 180)
    assert 8 < st["magnitude_px"] < 12 and st["minor_px"] < 3
    assert min(st["orientation_deg"], 180 - st["orientation_deg"]) < 5


def test_train_evaluate_and_blur_stats_take_snakemakes_threads_and_record_their_device(tmp_path, monkeypatch):
    import pandas as pd

    from gsrealblur.deblur import blur_stats as blur_stats_module, evaluate as evaluate_module, train_rule as train_module
    from gsrealblur.deblur.blur_stats import blur_stats
    from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate
    from gsrealblur.deblur.train_rule import train_deblur

    for cls in (TrainDeblurSettings, EvaluateSettings, BlurStatsSettings):
        with pytest.raises(KeyError, match="num_threads"):  # threads reach a stage through its rule's threads:, not its settings
            cls.from_config({"num_threads": 2})
    threads = []
    for module in (train_module, evaluate_module, blur_stats_module):
        monkeypatch.setattr(module, "set_torch_threads", threads.append)
    pairs = make_pairs(tmp_path, n=1)
    s = TrainDeblurSettings(model=TINY, iterations=2, batch_size=2, crop_size=32, val_every=0, checkpoint_every=0, log_every=1, device="cpu")
    info = train_deblur(pairs, pairs, None, s, tmp_path / "nafnet.pt", tmp_path / "log.parquet", tmp_path / "plot.png", tmp_path / "ckpt.pt",
                        num_threads=3)
    assert info["device"] == "cpu" and info["processes"] == 1
    bench = EvaluateSettings(benchmarks=[{"name": "tiny", "blurry": str(tmp_path / "blurry"), "sharp": str(tmp_path / "sharp"), "protocol": "plain"}],
                             noref_scorer="piqe", save_outputs=False, device="cpu")
    evaluate(tmp_path / "nafnet.pt", bench, tmp_path / "metrics.parquet", tmp_path / "summary.parquet", tmp_path / "summary.md", num_threads=3)
    assert (pd.read_parquet(tmp_path / "summary.parquet").device == "cpu").all()
    assert "Device: cpu." in (tmp_path / "summary.md").read_text()
    table = blur_stats({"tiny": pairs}, BlurStatsSettings(device="cpu"), tmp_path / "stats.parquet", tmp_path / "stats.png",
                       tmp_path / "stats.md", num_threads=3)
    assert (table.device == "cpu").all() and "Kernels estimated on cpu." in (tmp_path / "stats.md").read_text()
    assert threads == [3, 3, 3]  # the one entry point, with the job's count


def test_a_failed_ecc_fit_is_marked_counted_and_logged(tmp_path, caplog):
    """The realblur protocol's ECC fit fails on an image without structure (a flat grey): the image is still
    scored, unaligned, and the metrics, the summary, its Markdown and the log say so; a real photo aligns."""
    import pandas as pd

    from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate
    from gsrealblur.deblur.train_rule import train_deblur

    flat = np.full((72, 96, 3), 0.5, np.float32)
    assert full_reference(flat * 0.9, flat, "realblur")["aligned"] is False
    photo = cv2.resize(skimage.data.astronaut(), (96, 72)).astype(np.float32) / 255
    assert full_reference(photo * 0.9, photo, "realblur")["aligned"] is True and full_reference(flat, flat, "plain")["aligned"] is True
    pairs = make_pairs(tmp_path, n=2)
    write_image(tmp_path / "blurry" / "002.png", flat)
    write_image(tmp_path / "sharp" / "002.png", flat)
    s = TrainDeblurSettings(model=TINY, iterations=1, batch_size=2, crop_size=32, val_every=0, checkpoint_every=0, log_every=1, device="cpu")
    train_deblur(pairs, [], None, s, tmp_path / "nafnet.pt", tmp_path / "log.parquet", tmp_path / "plot.png", tmp_path / "ckpt.pt")
    bench = EvaluateSettings(benchmarks=[{"name": "tiny", "blurry": str(tmp_path / "blurry"), "sharp": str(tmp_path / "sharp"), "protocol": "realblur"}],
                             noref_scorer="piqe", save_outputs=False, device="cpu")
    with caplog.at_level("WARNING", logger="gsrealblur.deblur.evaluate"):
        evaluate(tmp_path / "nafnet.pt", bench, tmp_path / "metrics.parquet", tmp_path / "summary.parquet", tmp_path / "summary.md")
    metrics = pd.read_parquet(tmp_path / "metrics.parquet")
    assert metrics.set_index(["image", "method"]).aligned.to_dict() == {(f"00{i}.png", m): i < 2 for i in range(3) for m in ("input", "nafnet")}
    summary = pd.read_parquet(tmp_path / "summary.parquet")
    assert summary.set_index("method").unaligned.to_dict() == {"input": 1, "nafnet": 1} and (summary.images == 3).all()
    for method, row in summary.set_index("method").iterrows():  # the summary's means are the metrics' (every column)
        scored = metrics[metrics.method == method]
        assert row.ssim == pytest.approx(scored.ssim.mean()) and np.isfinite(row.ssim) and row.psnr == pytest.approx(scored.psnr.mean())
    assert "1 of 3 images scored without the realblur alignment" in (tmp_path / "summary.md").read_text()
    assert "002.png (input): the realblur alignment's ECC fit failed; scored unaligned" in caplog.text


def test_an_empty_validation_split_skips_validation_with_a_logged_reason(tmp_path, caplog):
    pairs = make_pairs(tmp_path, n=2)
    s = TrainDeblurSettings(model=TINY, iterations=4, batch_size=2, crop_size=32, val_every=2, checkpoint_every=0, log_every=100, device="cpu")
    with caplog.at_level("WARNING", logger="gsrealblur.deblur.train"):
        trainer = DeblurTrainer(pairs, [], None, s)
        trainer.train()
    assert "no validation: the dataset's val split holds no kept pair (pack.val_scenes / pack.val_share)" in caplog.text
    assert [r["iteration"] for r in trainer.log_rows] == [4] and trainer.log_rows[0]["val_psnr"] is None  # the last iteration is still logged
    validated = DeblurTrainer(pairs, pairs[:1], None, s)
    validated.train()
    assert [r["iteration"] for r in validated.log_rows] == [2, 4] and all(r["val_psnr"] > 10 for r in validated.log_rows)


def manifest_dataset(folder, pairs, splits, reasons):
    """A packed-dataset folder: a manifest over ``pairs`` (their images copied in) with the given split and rejection reasons."""
    import shutil

    import pandas as pd

    rows = []
    for p, split, why in zip(pairs, splits, reasons):
        kept = why == ""
        rel = {k: f"{split}/{k}/s/{p.name}" for k in ("blurry", "sharp")}
        if kept:
            for k, src in (("blurry", p.blurry), ("sharp", p.sharp)):
                (folder / rel[k]).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, folder / rel[k])
        rows.append({"scene": "s", "frame": p.name, "index": len(rows), "kind": "pair", "split": split, "kept": kept, "reasons": why,
                     "blurry_path": rel["blurry"] if kept else None, "sharp_path": rel["sharp"] if kept else None})
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_parquet(folder / "manifest.parquet")
    return folder


def test_an_empty_test_split_is_marked_no_images_and_the_other_benchmarks_are_scored(tmp_path):
    import pandas as pd

    from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate
    from gsrealblur.deblur.train_rule import train_deblur

    pairs = make_pairs(tmp_path / "pairs", n=4)
    s = TrainDeblurSettings(model=TINY, iterations=1, batch_size=2, crop_size=32, val_every=0, checkpoint_every=0, log_every=1, device="cpu")
    train_deblur(pairs[:2], [], None, s, tmp_path / "nafnet.pt", tmp_path / "log.parquet", tmp_path / "plot.png", tmp_path / "ckpt.pt")
    rejected = manifest_dataset(tmp_path / "rejected", pairs, ["train", "val", "test", "test"], ["", "", "holes low_quality", "holes"])
    no_test = manifest_dataset(tmp_path / "no_test", pairs[:2], ["train", "train"], ["", ""])
    benches = [{"name": "ours", "dataset": str(rejected), "protocol": "plain"},
               {"name": "folders", "blurry": str(tmp_path / "pairs/blurry"), "sharp": str(tmp_path / "pairs/sharp"), "protocol": "plain"},
               {"name": "ours-val", "dataset": str(rejected), "split": "val", "protocol": "plain"},
               {"name": "unsplit", "dataset": str(no_test), "protocol": "plain"}]
    ev = EvaluateSettings(benchmarks=benches, noref_scorer="piqe", save_outputs=False, device="cpu")
    metrics = evaluate(tmp_path / "nafnet.pt", ev, tmp_path / "metrics.parquet", tmp_path / "summary.parquet", tmp_path / "summary.md")
    summary = pd.read_parquet(tmp_path / "summary.parquet")
    # only the empty benchmark: the rule still writes all its outputs (the outputs folder too, empty)
    only = EvaluateSettings(benchmarks=benches[:1], save_outputs=True, device="cpu")
    evaluate(tmp_path / "nafnet.pt", only, tmp_path / "m1.parquet", tmp_path / "s1.parquet", tmp_path / "s1.md", tmp_path / "outputs")
    assert (tmp_path / "outputs").is_dir() and pd.read_parquet(tmp_path / "s1.parquet").images.tolist() == [0, 0]
    assert pd.read_parquet(tmp_path / "m1.parquet").empty
    assert summary.benchmark.tolist() == ["ours", "ours", "folders", "folders", "ours-val", "ours-val", "unsplit", "unsplit"]  # the config's order
    ours = summary[summary.benchmark == "ours"]
    assert (ours.images == 0).all() and ours.psnr.isna().all()
    assert ours.note.iloc[0] == f"no images: all 2 pairs of the 'test' split of {rejected} were rejected (holes 2, low_quality 1)"
    assert summary[summary.benchmark == "unsplit"].note.iloc[0] == f"no images: the 'test' split of {no_test} has no pairs (pack.test_scenes / pack.test_share)"
    scored = summary[summary.benchmark.isin(["folders", "ours-val"])]
    assert (scored.note == "").all() and (scored.psnr > 10).all() and scored.images.tolist() == [4, 4, 1, 1]
    assert set(metrics.benchmark) == {"folders", "ours-val"}
    md = (tmp_path / "summary.md").read_text()
    assert "| nafnet | no images | no images | no images |" in md and "**ours**: no images: all 2 pairs" in md
