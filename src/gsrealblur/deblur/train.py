"""Rule ``train_deblur``: NAFNet on the packed dataset's train split, with CutMix(-Dynamic).

One settings object, one readable loop (after gsplat's simple_trainer): random aligned crops with flips
and rot90, batch ``batch_size``, AdamW (betas 0.9/0.999), cosine learning rate ``lr`` -> ``lr_min`` over
``iterations``, PSNR loss (NAFNet's: 10 log10 MSE per image) or L1. With probability ``cutmix.prob`` a
sample gets a pasted patch pair: from the dynamic-object bank (``dynamic``) or from another training
pair (``plain``). Validation PSNR/SSIM (plain protocol) on the validation split (``val``, never the
test split) every ``val_every`` iterations and at the end, skipped with a logged reason when that split
is empty; a checkpoint every ``checkpoint_every`` (a killed run resumes from it); seeded.

Only covered pixels are learnt from: crops avoid the holes of a render (:meth:`PairCache.random_crop`), and
a crop that cannot avoid them carries its coverage mask into the loss, which then averages over covered
pixels only (a pasted bank patch is covered; a soft border over a hole is not). The log table counts, per
logged interval, the samples drawn, the CutMix pastes among them, and the crops trained with a mask.

``processes`` > 1 trains with DistributedDataParallel, one process per GPU (or CPU share): every rank
draws the same global batch from the seeded RNG and trains on its ``batch_size / processes`` slice, the
gradients are averaged, so the run takes the steps one process takes on the whole batch (to float
rounding). Launching is :mod:`gsrealblur.deblur.distributed`'s job, choosing between the two
:mod:`gsrealblur.deblur.train_rule`'s; only rank 0 writes files.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.distributed as dist

from ..io import DEBLUR_TRAIN_LOG_SCHEMA, atomic_path, read_image, write_table
from ..metrics import full_reference
from ..tensors import describe_device, pick_device
from .cutmix import PatchBank, bank_digest, paste, plain_cutmix_box
from .data import PairCache, PairRecord, augment, pairs_digest, read_coverage
from .inference import deblur_image, save_model
from .nafnet import NAFNet, count_parameters
from .settings import TrainDeblurSettings, split_error

log = logging.getLogger(__name__)


def _masked_mean(err: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per image (N, C, H, W) mean of ``err`` over the pixels where ``mask`` (N, 1, H, W) is 1, and which images
    have any such pixel. Without a mask: the plain mean, every image."""
    if mask is None:
        return err.mean(dim=(1, 2, 3)), torch.ones(err.shape[0], dtype=torch.bool, device=err.device)
    weight = mask.sum(dim=(1, 2, 3)) * err.shape[1]
    return (err * mask).sum(dim=(1, 2, 3)) / weight.clamp_min(1.0), weight > 0


def _mean_of_valid(per_image: torch.Tensor, valid: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    """The mean over the valid images; with none (every image wholly in a hole) a zero that still carries the
    graph (no NaN reaches the weights, and DDP's gradient all-reduce still sees every parameter)."""
    return per_image[valid].mean() if bool(valid.any()) else 0.0 * pred.sum()


def psnr_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """NAFNet's PSNR loss: mean over images of 10 log10(MSE + 1e-8) (minimising it maximises PSNR); with a
    coverage ``mask`` (N, 1, H, W), each image's MSE is over its covered pixels (images with none are left out)."""
    mse, valid = _masked_mean((pred - target) ** 2, mask)
    return _mean_of_valid((10.0 / math.log(10.0)) * torch.log(mse + 1e-8), valid, pred)


def l1_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute error (over covered pixels with a ``mask``)."""
    if mask is None:
        return (pred - target).abs().mean()
    mae, valid = _masked_mean((pred - target).abs(), mask)
    return _mean_of_valid(mae, valid, pred)


# The checkpoint's layout: 2 added the log's sample counters and epoch (an older checkpoint is not resumed).
CHECKPOINT_FORMAT = 3  # 3: the checkpoint records the digests of its inputs (settings, pairs, bank), not of its settings only
INPUT_NAMES = {"settings": "settings", "train_pairs": "training pairs", "val_pairs": "validation pairs", "bank": "CutMix-Dynamic bank"}

# Counters of the samples since the last log row (columns of the training log).
WINDOW_COUNTS = ("samples", "pasted", "masked_crops")
LOG_INTEGERS = ("iteration", *WINDOW_COUNTS)


def cosine_lr(it: int, total: int, lr: float, lr_min: float) -> float:
    return lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * min(it, total) / max(total, 1)))


class DeblurTrainer:
    """NAFNet training on one process, or as rank ``rank`` of ``world`` (process group initialised).

    ``device``: where the model and batches live (None: from ``s.device``); ``cache_dir``: the folder of
    ``s.cache == "disk"``. All ranks start from the same seed, so they hold the same weights and draw the
    same global batches; DistributedDataParallel (``self.net``) keeps them equal step by step."""

    def __init__(self, train_pairs: list[PairRecord], val_pairs: list[PairRecord], bank_dir: str | Path | None, s: TrainDeblurSettings, *,
                 device: torch.device | None = None, cache_dir: str | Path | None = None, rank: int = 0, world: int = 1):
        error = split_error(s.batch_size, world)
        if error:
            raise ValueError(error)
        self.s, self.rank, self.world = s, rank, world
        torch.manual_seed(s.seed)
        self.rng = np.random.default_rng(s.seed)
        self.device = device if device is not None else pick_device(s.device, "train_deblur.device")
        self.data = PairCache(train_pairs, s.cache, cache_dir)
        self.val = val_pairs[: s.val_images]
        if not self.val and rank == 0:
            log.warning("no validation: %s; training runs without val PSNR/SSIM",
                        "the dataset's val split holds no kept pair (pack.val_scenes / pack.val_share)" if not val_pairs else "train_deblur.val_images is 0")
        self.bank = PatchBank(bank_dir) if (s.cutmix.mode == "dynamic" and bank_dir is not None) else None
        if s.cutmix.mode == "dynamic" and (self.bank is None or len(self.bank) == 0):
            log.warning("CutMix-Dynamic: the dynamic-object bank is empty; training without pasted patches")
        # what a checkpoint must have been trained on to be resumed: these settings, these pairs (names and file
        # contents, in order), this bank; a checkpoint of other inputs starts over (load_checkpoint)
        self.inputs = {"settings": s.digest(), "train_pairs": pairs_digest(train_pairs), "val_pairs": pairs_digest(self.val),
                       "bank": bank_digest(bank_dir) if s.cutmix.mode == "dynamic" else "none"}
        self.model = NAFNet(s.model).to(self.device)
        self.net: torch.nn.Module = self.model  # what training calls: the model, or its DDP wrapper
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel

            self.net = DistributedDataParallel(self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=s.lr, betas=s.betas, weight_decay=s.weight_decay)
        self.iteration, self.elapsed, self.pasted = 0, 0.0, 0
        self.window = dict.fromkeys(WINDOW_COUNTS, 0)  # since the last log row: samples, pastes, masked crops
        self.log_rows: list[dict] = []

    # ------------------------------------------------------------------ data
    def sample(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """This rank's slice of one global batch of ``batch_size`` samples and its coverage mask (N, 1, H, W;
        None when every crop is covered everywhere). Every rank draws all of them, so the shared RNG stays in
        step, and batches them at the global batch's common size. A crop's mask rides as a fourth channel of
        its target through flips and pastes; a pixel stays covered only where the blend is wholly covered."""
        s, xs, ys, ms = self.s, [], [], []
        for _ in range(s.batch_size):
            b, t, m = self.data.random_crop(s.crop_size, self.rng)
            if m is not None:
                t = torch.cat([t, m])
            b, t = augment(b, t, self.rng)
            if s.cutmix.mode != "none" and self.rng.random() < s.cutmix.prob:
                patch = None
                if s.cutmix.mode == "dynamic" and self.bank is not None and len(self.bank):
                    patch = (*self.bank.patches[int(self.rng.integers(len(self.bank)))], None)  # a bank patch is covered
                elif s.cutmix.mode == "plain":  # a box of another pair, cut from its uint8 storage
                    other = int(self.rng.integers(len(self.data)))
                    box = plain_cutmix_box(*self.data.shape(other), s.crop_size, self.rng)
                    patch = (*self.data.crop(other, *box), self.data.crop_mask(other, *box))
                if patch is not None:
                    pb, ps, pm = patch
                    if t.shape[0] == 4 or pm is not None:
                        t = t if t.shape[0] == 4 else torch.cat([t, torch.ones_like(t[:1])])
                        ps = torch.cat([ps, pm if pm is not None else torch.ones_like(ps[:1])])
                    b, t, _ = paste(b, t, pb, ps, self.rng, s.cutmix.soft_border)
                    self.pasted += 1
                    self.window["pasted"] += 1
            if t.shape[0] == 4:
                m, t = (t[3:] > 0.999).float(), t[:3]
                m = None if bool(m.all()) else m
            else:
                m = None
            self.window["samples"] += 1
            self.window["masked_crops"] += m is not None
            xs.append(b)
            ys.append(t)
            ms.append(m)
        h = min(x.shape[-2] for x in xs)  # crops of images smaller than crop_size: batch at the common size
        w = min(x.shape[-1] for x in xs)
        share = s.batch_size // self.world
        mine = slice(self.rank * share, (self.rank + 1) * share)
        mask = None
        if any(m is not None for m in ms[mine]):
            mask = torch.stack([(m if m is not None else torch.ones_like(y[:1]))[:, :h, :w] for m, y in zip(ms[mine], ys[mine])]).to(self.device)
        return (torch.stack([x[:, :h, :w] for x in xs[mine]]).to(self.device),
                torch.stack([y[:, :h, :w] for y in ys[mine]]).to(self.device), mask)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path: Path) -> None:
        state = {"format": CHECKPOINT_FORMAT, "inputs": json.dumps(self.inputs, sort_keys=True), "iteration": self.iteration, "elapsed": self.elapsed, "pasted": self.pasted, "window": dict(self.window),
                 "model": self.model.state_dict(), "optimizer": self.opt.state_dict(), "torch_rng": torch.get_rng_state(),
                 "numpy_rng": json.dumps(self.rng.bit_generator.state),
                 "log": {k: torch.tensor([float("nan") if r[k] is None else r[k] for r in self.log_rows], dtype=torch.float64) for k in DEBLUR_TRAIN_LOG_SCHEMA.names}}
        with atomic_path(path) as tmp:
            torch.save(state, tmp)

    def load_checkpoint(self, path: Path) -> bool:
        if not path.exists():
            return False
        try:
            state = torch.load(path, weights_only=True, map_location="cpu")  # the RNG state must stay a CPU tensor
        except Exception as exc:  # truncated or foreign: start over
            log.warning("ignoring unreadable checkpoint %s (%s)", path, exc)
            return False
        if state.get("format") != CHECKPOINT_FORMAT:
            log.info("checkpoint %s is of an older format (%s, now %d); starting over", path, state.get("format", "none"), CHECKPOINT_FORMAT)
            return False
        saved = json.loads(state.get("inputs", "{}"))
        changed = [k for k in self.inputs if saved.get(k) != self.inputs[k]]
        if changed:
            log.info("checkpoint %s was trained on other %s; starting over", path, " and ".join(INPUT_NAMES[k] for k in changed))
            return False
        self.model.load_state_dict(state["model"])
        self.opt.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        self.rng.bit_generator.state = json.loads(state["numpy_rng"])
        self.iteration, self.elapsed, self.pasted = int(state["iteration"]), float(state["elapsed"]), int(state["pasted"])
        self.window = {k: int(state["window"][k]) for k in WINDOW_COUNTS}
        cols = state["log"]
        self.log_rows = [{k: (None if math.isnan(float(cols[k][i])) and k.startswith("val") else (int(cols[k][i]) if k in LOG_INTEGERS else float(cols[k][i])))
                          for k in DEBLUR_TRAIN_LOG_SCHEMA.names} for i in range(len(cols["iteration"]))]
        log.info("resumed deblur training from iteration %d", self.iteration)
        return True

    # ------------------------------------------------------------------ loop
    @torch.no_grad()
    def validate(self) -> tuple[float, float]:
        if not self.val:
            return float("nan"), float("nan")
        self.model.eval()
        scores = [full_reference(deblur_image(self.model, read_image(p.blurry), self.device), read_image(p.sharp), "plain",
                                 coverage=read_coverage(p.mask) if p.mask is not None else None) for p in self.val]  # as evaluate: covered pixels
        self.model.train()
        return float(np.mean([x["psnr"] for x in scores])), float(np.mean([x["ssim"] for x in scores]))

    def validate_on_rank0(self) -> tuple[float, float]:
        """:meth:`validate` on rank 0 (the unwrapped model) while the other ranks wait at a barrier (they get NaN)."""
        val = self.validate() if self.rank == 0 else (float("nan"), float("nan"))
        if self.world > 1:
            dist.barrier()
        return val

    def mean_over_ranks(self, value: float) -> float:
        """The mean of ``value`` over the ranks (the loss of the global batch); itself on one process."""
        if self.world == 1:
            return value
        t = torch.tensor([value], dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return float(t) / self.world

    def train(self, checkpoint: Path | None = None, until: int | None = None) -> None:
        """Train to ``s.iterations`` (or stop after iteration ``until``: what a kill looks like, for tests)."""
        s = self.s
        self.net.train()
        loss_fn = psnr_loss if s.loss == "psnr" else l1_loss
        t0, running = time.perf_counter() - self.elapsed, []
        while self.iteration < min(s.iterations, until or s.iterations):
            lr = cosine_lr(self.iteration, s.iterations, s.lr, s.lr_min)
            for g in self.opt.param_groups:
                g["lr"] = lr
            x, y, mask = self.sample()
            loss = loss_fn(self.net(x), y, mask)  # a mean over the slice's images; DDP averages the ranks' gradients
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            self.iteration += 1
            running.append(loss.detach())  # read back at the log line: no host sync per iteration
            self.elapsed = time.perf_counter() - t0
            last = self.iteration == s.iterations
            due = (s.val_every > 0 and self.iteration % s.val_every == 0) or last
            val = self.validate_on_rank0() if due and self.val else (None, None)  # the same on every rank: val_pairs are shared
            if self.iteration % s.log_every == 0 or val[0] is not None or last:
                mean_loss = self.mean_over_ranks(float(np.mean(torch.stack(running).tolist())))
                epoch = self.iteration * s.batch_size / len(self.data)
                self.log_rows.append({"iteration": self.iteration, "epoch": epoch, "elapsed_s": self.elapsed, "loss": mean_loss, "lr": lr,
                                      "val_psnr": val[0], "val_ssim": val[1], **self.window})
                log.info("iteration %d/%d (epoch %.1f): loss %.4f, lr %.2e, %.2f it/s, %d of %d samples pasted, %d masked%s", self.iteration,
                         s.iterations, epoch, mean_loss, lr, self.iteration / max(self.elapsed, 1e-9), self.window["pasted"], self.window["samples"],
                         self.window["masked_crops"], f", val PSNR {val[0]:.2f} dB SSIM {val[1]:.4f}" if val[0] is not None else "")
                running = []
                self.window = dict.fromkeys(WINDOW_COUNTS, 0)
            if checkpoint is not None and self.rank == 0 and s.checkpoint_every > 0 and self.iteration % s.checkpoint_every == 0 and not last:
                self.save_checkpoint(checkpoint)


def _plot(log_table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(log_table.iteration, log_table.loss, color="tab:blue")
    ax.set_xlabel("iteration")
    ax.set_ylabel("training loss", color="tab:blue")
    val = log_table.dropna(subset=["val_psnr"])
    if len(val):
        ax2 = ax.twinx()
        ax2.plot(val.iteration, val.val_psnr, "o-", color="tab:red")
        ax2.set_ylabel("validation PSNR (dB)", color="tab:red")
    ax.set_title("NAFNet training")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_training(train_pairs: list[PairRecord], val_pairs: list[PairRecord], bank_dir: str | Path | None, settings: TrainDeblurSettings,
                 model_path: str | Path, log_path: str | Path, plot_path: str | Path, checkpoint: str | Path, *,
                 device: torch.device | None = None, cache_dir: str | Path | None = None, rank: int = 0, world: int = 1) -> dict:
    """The training of :func:`gsrealblur.deblur.train_rule.train_deblur` in this process: alone, or as rank ``rank`` of ``world``. Every
    rank resumes from the same checkpoint; rank 0 alone writes checkpoints and outputs."""
    trainer = DeblurTrainer(train_pairs, val_pairs, bank_dir, settings, device=device, cache_dir=cache_dir, rank=rank, world=world)
    where = describe_device(trainer.device)
    log.info("NAFNet width %d, %s/%d/%s blocks: %.2f M parameters, %d training pairs (%s cache, %.1f MB in host memory), %d validation images, "
             "device %s, %d process(es), %d torch threads, cutmix %s (bank: %s)",
             settings.model.width, settings.model.enc_blocks, settings.model.middle_blocks, settings.model.dec_blocks,
             count_parameters(trainer.model) / 1e6, len(train_pairs), settings.cache, trainer.data.host_bytes() / 1e6, len(trainer.val), where,
             world, torch.get_num_threads(), settings.cutmix.mode, len(trainer.bank) if trainer.bank is not None else "none")
    checkpoint = Path(checkpoint)
    trainer.load_checkpoint(checkpoint)
    if world > 1:
        dist.barrier()  # every rank has read the checkpoint before rank 0 may replace it
    trainer.train(checkpoint)
    devices = [where]
    if world > 1:
        devices = [None] * world
        dist.all_gather_object(devices, where)
    info = {"iterations": trainer.iteration, "training_s": trainer.elapsed, "iterations_per_s": trainer.iteration / max(trainer.elapsed, 1e-9),
            "parameters": count_parameters(trainer.model), "pasted_patches": trainer.pasted, "settings": json.loads(json.dumps(asdict(settings), default=list)),
            "device": where, "processes": world, "devices": devices}
    if rank == 0:
        table = write_table(pd.DataFrame(trainer.log_rows, columns=DEBLUR_TRAIN_LOG_SCHEMA.names), log_path, DEBLUR_TRAIN_LOG_SCHEMA)
        _plot(table, Path(plot_path))
        save_model(model_path, trainer.model, settings.model, info)
        checkpoint.unlink(missing_ok=True)
    return info
