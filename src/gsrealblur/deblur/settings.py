"""The settings of rule ``train_deblur`` (config key ``train_deblur``) and its start-up checks.

Torch-free, so the workflow's start-up (``workflow/rules/common.smk``) and a dry run import no torch: the
network is :mod:`gsrealblur.deblur.nafnet`, the loop :mod:`gsrealblur.deblur.train`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class NAFNetConfig:
    """Config key ``train_deblur.model``: width and blocks per level (paper-like: 32, [1,1,1,28], 1, [1,1,1,1])."""

    width: int = 32
    enc_blocks: list[int] = field(default_factory=lambda: [1, 1, 1, 28])
    middle_blocks: int = 1
    dec_blocks: list[int] = field(default_factory=lambda: [1, 1, 1, 1])


@dataclass(frozen=True)
class CutMixSettings:
    mode: str = "dynamic"  # dynamic | plain | none
    prob: float = 0.5
    soft_border: int = 4


@dataclass(frozen=True)
class TrainDeblurSettings:
    """Config key ``train_deblur``."""

    model: NAFNetConfig = field(default_factory=lambda: NAFNetConfig(width=8, enc_blocks=[1, 1], middle_blocks=1, dec_blocks=[1, 1]))  # the demo's tiny NAFNet
    iterations: int = 1000
    batch_size: int = 4
    crop_size: int = 96
    lr: float = 1e-3
    lr_min: float = 1e-6
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0  # unconfirmed for the paper
    loss: str = "psnr"  # psnr | l1
    cutmix: CutMixSettings = field(default_factory=CutMixSettings)
    val_every: int = 500
    val_images: int = 4  # val-split images used for validation during training (the first, by scene and frame)
    checkpoint_every: int = 250
    log_every: int = 100
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    processes: int = 1  # DDP ranks (one GPU each on CUDA); batch_size must be a multiple
    cache: str = "memory"  # decoded training pairs: memory | disk (uint8 .npy, memory-mapped)

    @classmethod
    def from_config(cls, cfg: dict) -> "TrainDeblurSettings":
        from ..config import settings_from_config

        cfg = dict(cfg)
        model = settings_from_config(NAFNetConfig, cfg.pop("model", {}), "train_deblur.model")
        cutmix = settings_from_config(CutMixSettings, cfg.pop("cutmix", {}), "train_deblur.cutmix")
        if "betas" in cfg:
            cfg["betas"] = tuple(cfg["betas"])
        return settings_from_config(cls, cfg, "train_deblur", model=model, cutmix=cutmix)

    def digest(self) -> str:
        """What a checkpoint must match to be resumed. ``cache`` and ``processes`` are left out: where the pairs
        are stored changes nothing, and a global batch split over ranks is the same batch."""
        from ..config import settings_digest

        return settings_digest(replace(self, cache="memory", processes=1))


def split_error(batch_size: int, processes: int) -> str | None:
    """The message for a global batch that ``processes`` ranks cannot share equally, else None."""
    if processes > 1 and batch_size % processes:
        return (f"train_deblur.batch_size ({batch_size}) must be a multiple of train_deblur.processes ({processes}): "
                "each process trains on an equal slice of the global batch")
    return None


def check_settings(config: dict) -> list[str]:
    """Start-up checks of the workflow config's ``train_deblur`` section that its schema cannot express;
    one message per problem (empty: fine)."""
    section = config.get("train_deblur") or {}
    error = split_error(int(section.get("batch_size", TrainDeblurSettings.batch_size)), int(section.get("processes", 1)))
    return [error] if error else []
