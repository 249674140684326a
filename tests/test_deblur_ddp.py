"""NAFNet training on several processes (DDP through torchrun, gloo on the CPU) and the uint8 pair cache.

The pairs are three bundled scikit-image photos, downscaled and blurred with a known 5-px horizontal box.
Every DDP run is a real ``torchrun`` launch (about 5-10 s of start-up each on two cores).
"""

import os
import signal
import threading
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import skimage.data
import torch

from gsrealblur.deblur.data import PairCache, PairRecord, cached_image
from gsrealblur.deblur.distributed import start, write_args
from gsrealblur.deblur.nafnet import NAFNetConfig
from gsrealblur.deblur.settings import CutMixSettings, TrainDeblurSettings, check_settings
from gsrealblur.deblur.train import DeblurTrainer
from gsrealblur.deblur.train_rule import train_deblur
from gsrealblur.io import read_image, uint8_to_float, write_image

TINY = NAFNetConfig(width=8, enc_blocks=[1, 1], middle_blocks=1, dec_blocks=[1, 1])
# A global batch of 4 (2 per process), plain CutMix so the shared RNG also drives pasting; validation at the end.
SETTINGS = TrainDeblurSettings(model=TINY, iterations=6, batch_size=4, crop_size=32, lr=2e-3, val_every=0, val_images=1, checkpoint_every=2,
                               log_every=2, cutmix=CutMixSettings(mode="plain", prob=0.5, soft_border=2), device="cpu")
# Two processes against one: gradients are averaged in another order, so weights agree to float rounding.
TOLERANCE = {"atol": 1e-5, "rtol": 1e-4}


def write_pairs(root: Path, n: int = 3, size: tuple[int, int] = (96, 72), blur: int = 5) -> list[PairRecord]:
    pairs = []
    for i, name in enumerate(["astronaut", "coffee", "chelsea", "rocket"][:n]):
        sharp = cv2.resize(getattr(skimage.data, name)(), size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        k = np.zeros((blur, blur), np.float32)
        k[blur // 2, :] = 1 / blur
        blurry = cv2.filter2D(sharp, -1, k, borderType=cv2.BORDER_REFLECT)
        for role, img in (("blurry", blurry), ("sharp", sharp)):
            write_image(root / role / f"{i:03d}.png", img)
        pairs.append(PairRecord(f"{i:03d}.png", root / "blurry" / f"{i:03d}.png", root / "sharp" / f"{i:03d}.png"))
    return pairs


@pytest.fixture(scope="module")
def pairs(tmp_path_factory) -> list[PairRecord]:
    """Three pairs; the first's render has a hole no 32 px crop can avoid (rows 20-51 of 72), marked in its
    coverage mask: training must leave those pixels out on every rank."""
    root = tmp_path_factory.mktemp("pairs")
    pairs = write_pairs(root)
    mask = np.full((72, 96), 255, np.uint8)
    mask[20:52] = 0
    cv2.imwrite(str(root / "mask0.png"), mask)
    sharp = read_image(pairs[0].sharp)
    sharp[20:52] = 0.0  # the hole's pixels: black
    write_image(pairs[0].sharp, sharp)
    return [replace(pairs[0], mask=root / "mask0.png"), *pairs[1:]]


@pytest.fixture(autouse=True)
def keep_torch_threads():
    """train_deblur sets this process's torch threads; give the next test the count it found."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def outputs(work: Path) -> tuple[Path, Path, Path, Path]:
    return work / "nafnet.pt", work / "train_log.parquet", work / "training.png", work / "checkpoint.pt"


def run(work: Path, pairs: list[PairRecord], s: TrainDeblurSettings) -> tuple[dict, dict, pd.DataFrame]:
    """train_deblur into ``work`` with two threads (one per process when there are two): weights, info, log."""
    work.mkdir(parents=True, exist_ok=True)
    info = train_deblur(pairs, pairs, None, s, *outputs(work), num_threads=2 if s.processes > 1 else 1, cache_dir=work / "pair_cache")
    state = torch.load(work / "nafnet.pt", weights_only=True)
    assert not (work / "checkpoint.pt").exists()  # finished: the checkpoint is gone
    return state["model"], info, pd.read_parquet(work / "train_log.parquet")


def assert_same_weights(a: dict, b: dict, **tolerance) -> None:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], **tolerance, msg=lambda m, k=k: f"{k}: {m}")


@pytest.fixture(scope="module")
def one_process(pairs, tmp_path_factory):
    return run(tmp_path_factory.mktemp("one"), pairs, SETTINGS)


def test_two_processes_train_the_one_process_model(pairs, one_process, tmp_path):
    weights1, info1, log1 = one_process
    weights2, info2, log2 = run(tmp_path, pairs, replace(SETTINGS, processes=2))
    assert_same_weights(weights1, weights2, **TOLERANCE)
    assert info2["processes"] == 2 and info2["devices"] == ["cpu", "cpu"] and info2["device"] == "cpu"
    assert info2["pasted_patches"] == info1["pasted_patches"] > 0  # every rank drew the whole global batch
    assert log2.iteration.tolist() == log1.iteration.tolist() == [2, 4, 6]
    assert log2.masked_crops.tolist() == log1.masked_crops.tolist() and log1.masked_crops.sum() > 0  # the holed pair's masks reached every rank
    np.testing.assert_allclose(log2.loss, log1.loss, rtol=1e-5)  # the global batch's loss, averaged over the ranks
    np.testing.assert_allclose(log2.val_psnr.iloc[-1], log1.val_psnr.iloc[-1], rtol=1e-5)  # validated on rank 0


def test_each_rank_samples_its_own_slice_of_the_global_batch(pairs):
    """The slices of ranks 0 and 1 put together are the one-process batch, sample for sample."""
    whole = DeblurTrainer(pairs, pairs, None, SETTINGS)
    ranks = [DeblurTrainer(pairs, pairs, None, SETTINGS) for _ in range(2)]
    for r, t in enumerate(ranks):  # a slice is a pure function of rank and world: no process group needed to check it
        t.rank, t.world = r, 2
    for _ in range(3):
        x, y, mask = whole.sample()
        parts = [t.sample() for t in ranks]
        assert all(p[0].shape[0] == 2 for p in parts)
        assert torch.equal(torch.cat([p[0] for p in parts]), x) and torch.equal(torch.cat([p[1] for p in parts]), y)
        ones = lambda m, n: torch.ones(n, 1, *x.shape[2:]) if m is None else m  # noqa: E731  a slice without a holed crop has no mask
        assert torch.equal(torch.cat([ones(p[2], 2) for p in parts]), ones(mask, 4))  # the coverage masks too, sample for sample
    assert any(t.window["masked_crops"] for t in ranks)  # the holed pair was drawn


def live_processes(marker: str) -> list[int]:
    """Processes whose command line contains ``marker`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and marker in (entry / "cmdline").read_bytes().decode(errors="replace"):
                found.append(int(entry.name))
        except OSError:
            pass
    return found


def test_a_killed_two_process_run_resumes_to_the_uninterrupted_weights(pairs, tmp_path, caplog):
    s = replace(SETTINGS, iterations=40, processes=2)
    uninterrupted, _, full_log = run(tmp_path / "full", pairs, s)
    work = tmp_path / "killed"
    work.mkdir()
    args = write_args(work / "args.json", pairs, pairs, None, s, *outputs(work), num_threads=2, cache_dir=work / "pair_cache")
    proc = start(args, 2, threads=1, new_session=True)
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # drain the pipe
    checkpoint, deadline = work / "checkpoint.pt", time.monotonic() + 120
    while not checkpoint.exists():
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its first checkpoint"
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)  # torchrun and its group; the ranks (sessions of their own) follow their parent
    proc.wait()
    deadline = time.monotonic() + 30
    while live_processes(str(args)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not live_processes(str(args)), "a rank outlived torchrun"
    assert not (work / "nafnet.pt").exists()
    killed_at = int(torch.load(checkpoint, weights_only=True)["iteration"])
    assert 2 <= killed_at < s.iterations
    caplog.set_level("INFO")
    resumed, _, resumed_log = run(work, pairs, s)
    assert f"resumed deblur training from iteration {killed_at}" in caplog.text
    assert resumed_log.iteration.tolist() == full_log.iteration.tolist()
    assert_same_weights(uninterrupted, resumed, atol=0, rtol=0)  # same processes, same order of operations: bit for bit


def test_a_batch_the_processes_cannot_share_is_refused(pairs, tmp_path):
    messages = check_settings({"train_deblur": {"batch_size": 6, "processes": 4}})
    assert len(messages) == 1 and "train_deblur.batch_size" in messages[0] and "train_deblur.processes" in messages[0]
    assert check_settings({"train_deblur": {"batch_size": 8, "processes": 4}}) == [] and check_settings({"train_deblur": {}}) == []
    with pytest.raises(ValueError, match=r"train_deblur\.batch_size \(3\) must be a multiple of train_deblur\.processes \(2\)"):
        train_deblur(pairs, pairs, None, replace(SETTINGS, batch_size=3, processes=2), *outputs(tmp_path))
    with pytest.raises(ValueError, match="train_deblur.processes"):
        DeblurTrainer(pairs, pairs, None, replace(SETTINGS, batch_size=3), world=2)


def test_a_failing_rank_fails_the_job_with_the_key_and_its_output(pairs, tmp_path):
    gone = [PairRecord("missing.png", tmp_path / "missing.png", tmp_path / "missing.png")]
    with pytest.raises(RuntimeError, match=r"train_deblur\.processes = 2: a training rank failed") as err:
        train_deblur(gone, gone, None, replace(SETTINGS, processes=2), *outputs(tmp_path), num_threads=2)
    assert "missing.png" in str(err.value)  # the rank's own error is in the message's tail
    assert not (tmp_path / "nafnet.pt").exists()


def test_the_disk_cache_trains_the_memory_cache_weights_bit_for_bit(pairs, one_process, tmp_path):
    weights, _, log = run(tmp_path, pairs, replace(SETTINGS, cache="disk"))
    assert_same_weights(one_process[0], weights, atol=0, rtol=0)
    assert log.loss.tolist() == one_process[2].loss.tolist()
    assert len(list((tmp_path / "pair_cache").glob("*.npy"))) == 2 * len(pairs)


def test_the_disk_cache_rebuilds_a_stale_or_broken_file(tmp_path):
    src = tmp_path / "a.png"
    write_image(src, np.full((20, 30, 3), 0.5, np.float32))
    first = cached_image(src, tmp_path / "cache")
    assert isinstance(first, np.memmap) and first.dtype == np.uint8 and first.shape == (20, 30, 3) and int(first[0, 0, 0]) == 128
    write_image(src, np.full((24, 30, 3), 0.25, np.float32))  # the dataset was rebuilt: other size, other pixels
    again = np.array(cached_image(src, tmp_path / "cache"))  # a copy: the map would see the truncation below
    assert again.shape == (24, 30, 3) and int(again[0, 0, 0]) == 64
    npy = next((tmp_path / "cache").glob("*.npy"))
    npy.write_bytes(npy.read_bytes()[:100])  # truncated in place (a full disk, a foreign writer)
    assert np.array_equal(cached_image(src, tmp_path / "cache"), again)


def test_the_cache_holds_uint8_pixels_and_crops_them_to_the_float_images(pairs, tmp_path):
    decoded = sum(2 * cv2.imread(str(p.blurry)).nbytes for p in pairs)  # H x W x 3 bytes per image, two per pair
    masks = sum(cv2.imread(str(p.mask), cv2.IMREAD_GRAYSCALE).nbytes for p in pairs if p.mask is not None)  # H x W per coverage mask, held apart
    tracemalloc.start()
    try:
        cache = PairCache(pairs)
        held, _ = tracemalloc.get_traced_memory()  # numpy registers its buffers with tracemalloc
    finally:
        tracemalloc.stop()
    assert cache.host_bytes() - masks == cache.stored_bytes() == decoded and masks > 0
    assert held <= 1.1 * (decoded + masks), (held, decoded)  # not 4 bytes per channel
    disk = PairCache(pairs, "disk", tmp_path / "cache")
    assert disk.host_bytes() == masks and disk.stored_bytes() == decoded
    # a crop converted after cropping is the float image's crop, bit for bit (read_image: astype(float32) / 255)
    levels = np.arange(256, dtype=np.uint8)
    assert torch.equal(uint8_to_float(torch.from_numpy(levels)), torch.from_numpy(levels.astype(np.float32) / 255.0))
    for c in (cache, disk):
        b, s = c.crop(1, 5, 7, 20, 30)
        assert b.dtype == torch.float32 and b.shape == (3, 20, 30)
        assert torch.equal(b, torch.from_numpy(read_image(pairs[1].blurry)[5:25, 7:37].transpose(2, 0, 1).copy()))
        assert torch.equal(s, torch.from_numpy(read_image(pairs[1].sharp)[5:25, 7:37].transpose(2, 0, 1).copy()))
