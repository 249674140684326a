"""Rule ``train_deblur``'s entry: NAFNet trained in this process (:func:`gsrealblur.deblur.train.run_training`)
or over ``processes`` DDP ranks (:func:`gsrealblur.deblur.distributed.launch`). It sits above both, so neither
imports the other's caller."""

from __future__ import annotations

from pathlib import Path

from ..tensors import set_torch_threads
from .data import PairRecord
from .distributed import launch
from .settings import TrainDeblurSettings
from .train import run_training


def train_deblur(train_pairs: list[PairRecord], val_pairs: list[PairRecord], bank_dir: str | Path | None, settings: TrainDeblurSettings,
                 model_path: str | Path, log_path: str | Path, plot_path: str | Path, checkpoint: str | Path, *,
                 num_threads: int = 1, cache_dir: str | Path | None = None) -> dict:
    """Rule ``train_deblur``: train (resuming from ``checkpoint``), write the model, the log table and the plot.

    ``num_threads``: torch's CPU threads (the job's; with ``processes`` > 1, ``num_threads // processes``
    per rank, at least 1). ``cache_dir``: the folder of ``cache: disk`` (default: ``pair_cache`` beside the
    checkpoint). Returns the info stored in the model file."""
    set_torch_threads(num_threads)
    cache_dir = Path(checkpoint).parent / "pair_cache" if cache_dir is None else Path(cache_dir)
    if settings.processes > 1:
        return launch(train_pairs, val_pairs, bank_dir, settings, model_path, log_path, plot_path, checkpoint, num_threads=num_threads, cache_dir=cache_dir)
    return run_training(train_pairs, val_pairs, bank_dir, settings, model_path, log_path, plot_path, checkpoint, cache_dir=cache_dir)
