"""Train and score only where the target exists: a render's holes (its coverage mask) never reach NAFNet's
loss or the evaluation metrics, and the dataset carries the mask."""

import numpy as np
import pandas as pd
import pytest
import torch

from conftest import bundled_photo
from gsrealblur.deblur.data import PairCache, PairRecord, manifest_pairs
from gsrealblur.deblur.nafnet import NAFNetConfig
from gsrealblur.deblur.settings import CutMixSettings, TrainDeblurSettings
from gsrealblur.deblur.train import DeblurTrainer, psnr_loss
from gsrealblur.io import write_image
from gsrealblur.metrics import full_reference

TINY = NAFNetConfig(width=4, enc_blocks=[1], middle_blocks=1, dec_blocks=[1])
SIZE = (128, 96)  # W, H


def holed_pairs(folder, fill: float, hole: tuple[int, int, int, int]) -> list[PairRecord]:
    """Two photo pairs; the first's sharp image has a hole (x, y, w, h) filled with ``fill`` and marked 0 in
    its coverage mask. The second is covered everywhere (a mask of 255 only)."""
    pairs = []
    for i, name in enumerate(["coffee", "chelsea"]):
        sharp = bundled_photo(name, SIZE)
        blurry = np.clip(sharp * 0.9 + 0.03, 0, 1)
        mask = np.full(sharp.shape[:2], 255, np.uint8)
        if i == 0:
            x, y, w, h = hole
            sharp = sharp.copy()
            sharp[y : y + h, x : x + w] = fill
            mask[y : y + h, x : x + w] = 0
        for role, img in (("blurry", blurry), ("sharp", sharp), ("mask", mask)):
            write_image(folder / role / f"{i}.png", img)
        pairs.append(PairRecord(f"{i}.png", folder / "blurry" / f"{i}.png", folder / "sharp" / f"{i}.png", folder / "mask" / f"{i}.png"))
    return pairs


def trained(pairs, crop: int, mode: str = "plain", iterations: int = 12) -> DeblurTrainer:
    """A tiny NAFNet trained on ``pairs`` (``mode``: train_deblur.cutmix.mode, prob 0.5)."""
    s = TrainDeblurSettings(model=TINY, iterations=iterations, batch_size=4, crop_size=crop, lr=2e-3, val_every=0, checkpoint_every=0,
                            log_every=4, cutmix=CutMixSettings(mode=mode, prob=0.5, soft_border=2))
    trainer = DeblurTrainer(pairs, [], None, s)
    trainer.train()
    return trainer


@pytest.mark.parametrize("hole, crop, masked", [((100, 70, 28, 26), 48, False),  # a corner hole: every crop can avoid it
                                                 ((40, 0, 40, 96), 64, True)])  # a band no 64 px crop avoids: masked loss
def test_no_crop_or_loss_term_touches_a_render_hole(tmp_path, hole, crop, masked):
    """The same training twice, the hole's pixels black in one run and white in the other: equal weights to the
    last bit mean no pixel of the hole ever entered the loss (through a crop, a flip or a plain-CutMix paste)."""
    runs = [trained(holed_pairs(tmp_path / str(fill), fill, hole), crop) for fill in (0.0, 1.0)]
    for a, b in zip(runs[0].model.state_dict().values(), runs[1].model.state_dict().values()):
        assert torch.equal(a, b)
    assert sum(r["pasted"] for r in runs[0].log_rows) > 0 and sum(r["samples"] for r in runs[0].log_rows) == 12 * 4
    # the crops alone (no pastes, which may bring a box of the holed pair): the corner hole is always avoided, the band never
    crops_only = trained(holed_pairs(tmp_path / "none", 0.5, hole), crop, mode="none")
    assert (sum(r["masked_crops"] for r in crops_only.log_rows) > 0) == masked


def test_a_crop_that_avoids_the_hole_is_drawn_whenever_one_exists(tmp_path):
    hole = (100, 70, 28, 26)
    cache = PairCache(holed_pairs(tmp_path, 0.0, hole), "memory")
    assert cache.masks[1] is None and cache.masks[0] is not None and (~cache.masks[0]).sum() == 28 * 26
    rng = np.random.default_rng(0)
    for _ in range(200):
        _, _, mask = cache.random_crop(48, rng)
        assert mask is None
    # without the retries a 48 px crop of pair 0 would meet the hole often: 1 - (72*48 ... ) ~ 17% of its positions
    hits = sum(cache.crop_mask(0, y, x, 48, 48) is not None for y in range(0, 49) for x in range(0, 81))
    assert hits > 0.1 * 49 * 81


def test_the_masked_loss_is_the_loss_of_the_covered_pixels_only():
    pred, target = torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8)
    mask = torch.ones(2, 1, 8, 8)
    assert torch.equal(psnr_loss(pred, target, mask), psnr_loss(pred, target))
    mask[0, :, :4] = 0
    expected = 10 / np.log(10) * torch.log(torch.stack([((pred[0, :, 4:] - target[0, :, 4:]) ** 2).mean(), ((pred[1] - target[1]) ** 2).mean()]) + 1e-8).mean()
    torch.testing.assert_close(psnr_loss(pred, target, mask), expected)
    mask[1] = 0  # an image with no covered pixel is left out, not a NaN
    torch.testing.assert_close(psnr_loss(pred, target, mask), 10 / np.log(10) * torch.log(((pred[0, :, 4:] - target[0, :, 4:]) ** 2).mean() + 1e-8))
    pred.requires_grad_(True)
    nothing = psnr_loss(pred, target, torch.zeros(2, 1, 8, 8))  # every image wholly in a hole: 0, with a zero gradient
    nothing.backward()
    assert float(nothing.detach()) == 0.0 and torch.equal(pred.grad, torch.zeros_like(pred))


def test_evaluate_scores_only_the_covered_pixels_of_a_dataset_pair(tmp_path):
    """A dataset pair whose render has a hole of garbage: with the packed mask the identity model's output (the
    blurry frame, equal to the target outside the hole) scores PSNR inf / SSIM 1 and coverage 1 - hole share;
    the same pair without its mask does not."""
    from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate
    from test_stage_outputs import _identity_checkpoint

    photo = bundled_photo("astronaut", SIZE)
    sharp = photo.copy()
    sharp[20:50, 30:70] = np.random.default_rng(0).random((30, 40, 3))
    mask = np.full(photo.shape[:2], 255, np.uint8)
    mask[20:50, 30:70] = 0
    d = tmp_path / "dataset"
    for role, img in (("blurry", photo), ("sharp", sharp), ("mask", mask)):
        write_image(d / "test" / role / "s" / "000.png", img)
    rows = [{"scene": "s", "frame": "000.png", "index": 0, "kind": "pair", "kept": True, "split": "test", "reasons": "",
             "blurry_path": "test/blurry/s/000.png", "sharp_path": "test/sharp/s/000.png", "mask_path": "test/mask/s/000.png"}]
    pd.DataFrame(rows).to_parquet(d / "manifest.parquet")
    assert manifest_pairs(d, "test")[0].mask == d / "test/mask/s/000.png"
    model = _identity_checkpoint(tmp_path / "m.pt")
    results = {}
    for protocol in ("plain", "realblur"):
        table = evaluate(model, EvaluateSettings(benchmarks=[{"name": "own", "dataset": str(d), "protocol": protocol}], device="cpu", save_outputs=False),
                         tmp_path / "m.parquet", tmp_path / "s.parquet", tmp_path / "s.md").set_index("method")
        results[protocol] = table
        assert table.loc["input", "coverage"] == pytest.approx(1 - 30 * 40 / (SIZE[0] * SIZE[1]))
    assert results["plain"].loc["input", "psnr"] == float("inf") and results["plain"].loc["input", "ssim"] > 0.999
    assert results["realblur"].loc["input", "psnr"] > 45
    unmasked = full_reference(photo, sharp, "plain")
    assert unmasked["psnr"] < 25  # the hole's garbage would have counted
    covered = mask > 0
    assert full_reference(photo, sharp, "plain", coverage=covered)["psnr"] == float("inf")


def test_pack_writes_the_coverage_mask_of_every_kept_pair_and_patch(tmp_path):
    """The curate tests' toy scene, its holed pair (the left quarter of the render uncovered) accepted in review:
    the packed mask is 0 exactly there and 255 elsewhere, and the trainer reads it back from the manifest."""
    import cv2

    from gsrealblur.curate.pack import PackSettings, SceneInputs, pack_dataset
    from test_curate import GATE, run_filter

    reviews = pd.DataFrame([{"name": "000002.png", "decision": "accept", "note": "holes are in the sky", "time": ""}])
    pairs, patches, (refined, renders, scores) = run_filter(tmp_path, reviews=reviews)
    out = tmp_path / "dataset"
    manifest = pack_dataset([SceneInputs("s1", pairs.reset_index(), patches, scores, refined, renders, GATE)], PackSettings(test_share=0.34), out,
                            hole_alpha=0.5)
    kept = manifest[(manifest.kind == "pair") & manifest.kept].set_index("frame")
    assert kept.mask_path.notna().all() and "000002.png" in kept.index
    holed = cv2.imread(str(out / kept.loc["000002.png", "mask_path"]), cv2.IMREAD_UNCHANGED)
    assert holed.shape == (240, 320) and (holed[:, :80] == 0).all() and (holed[:, 80:] == 255).all()
    full = cv2.imread(str(out / kept.loc["000004.png", "mask_path"]), cv2.IMREAD_UNCHANGED)
    assert (full == 255).all()
    for q in manifest[manifest.kind == "patch"].itertuples():
        crop = cv2.imread(str(out / q.mask_path), cv2.IMREAD_UNCHANGED)
        src = cv2.imread(str(out / kept.loc[q.frame, "mask_path"]), cv2.IMREAD_UNCHANGED)
        x, y, w, h = (int(v) for v in (q.patch_x, q.patch_y, q.patch_width, q.patch_height))
        np.testing.assert_array_equal(crop, src[y : y + h, x : x + w])
    assert manifest[manifest.kind == "pair"].loc[~manifest.kept, "mask_path"].isna().all()
    train = manifest_pairs(out, "train")
    cache = PairCache(train, "memory")
    holed_index = [p.name for p in train].index("s1/000002.png")
    assert cache.masks[holed_index] is not None and (~cache.masks[holed_index]).sum() == 240 * 80
    assert sum(m is not None for m in cache.masks) == 1


def test_lowfreq_psnr_compares_only_what_the_render_covers():
    """score's lowfreq_psnr: a render equal to the blurry frame except in a black hole agrees perfectly over
    its covered blocks; over every pixel, the hole reads as a large disagreement."""
    from gsrealblur.photometric import lowfreq_psnr

    photo = bundled_photo("astronaut", (96, 72))
    render = photo.copy()
    render[10:40, 20:50] = 0.0  # a hole the 3DGS model left
    covered = np.ones(photo.shape[:2], bool)
    covered[10:40, 20:50] = False
    assert lowfreq_psnr(render, photo) < 20
    assert lowfreq_psnr(render, photo, covered=covered) == float("inf")  # the blocks touching the hole are left out
    assert np.isnan(lowfreq_psnr(render, photo, covered=np.zeros_like(covered)))
