"""Rule ``pack``'s settings and its train/val/test splits; torch- and OpenCV-free, so the workflow's start-up
check (:func:`check_split_settings`) is cheap.

Splits (:func:`scene_splits`, :func:`frame_splits`): a sheet of two or more scenes is split by whole
scenes, so no scene is in two splits: ``test_scenes`` / ``val_scenes`` name them; where a list is empty,
``test_share`` / ``val_share`` of the scenes are chosen by a seeded ranking (:func:`scene_rank`: the
SHA-256 of ``"<seed>:<scene>"``, so adding a scene to the sheet moves no other scene unless the counts
change). ``n_test = max(1, round_half_up(n * test_share))``; ``n_val = round_half_up(n * val_share)`` of
the scenes not in test (0 is allowed: NAFNet then skips validation). A one-scene sheet is split by
frames: the last ``test_share`` of its blurry frames (by index, kept or not, so review decisions never
move a frame between splits) are test, the ``val_share`` block before them val, the rest train; the
val block keeps train and test from touching. :func:`check_split_settings` refuses, before any job, a
configuration that can only give an empty test split or an empty train split.
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class PackSettings:
    """Config key ``pack`` (splits: see the module docstring)."""

    test_scenes: list[str] = field(default_factory=list)  # two or more scenes: the test scenes (else test_share of them)
    test_share: float = 0.25  # share of the scenes (several) or of the last frames (one scene) in the test split
    val_scenes: list[str] = field(default_factory=list)  # two or more scenes: the validation scenes (else val_share of them)
    val_share: float = 0.125  # share of the scenes, or the block of frames before the test block, NAFNet validates on
    seed: int = 0  # the seeded choice of test/val scenes by share
    match_colour: bool = False  # apply each pair's colour model (score's colour_coefficients) to the packed sharp image and its patches
    write_patches: bool = True
    contact_sheet_pairs: int = 6

    @classmethod
    def from_config(cls, cfg: dict) -> "PackSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "pack")


def share_count(n: int, share: float, at_least_one: bool) -> int:
    """``round_half_up(n * share)`` (Python's ``round`` would send 0.5 to 0 and 2.5 to 2), at least 1 when
    ``at_least_one`` and ``share > 0``; never more than ``n``."""
    if share <= 0 or n <= 0:
        return 0
    k = int(math.floor(n * share + 0.5))
    return min(n, max(k, 1) if at_least_one else k)


def scene_rank(scene: str, seed: int) -> str:
    """The sort key of the seeded choice of scenes by share: SHA-256 of ``"<seed>:<scene>"``."""
    return hashlib.sha256(f"{seed}:{scene}".encode()).hexdigest()


def split_problems(scenes: list[str], s: PackSettings) -> list[str]:
    """What makes these settings unable to give a non-empty test split and a non-empty train split for
    the sheet's ``scenes``; one message per problem, naming the keys (empty: fine)."""
    problems = []
    sheet = set(scenes)
    for key, names in (("test_scenes", s.test_scenes), ("val_scenes", s.val_scenes)):
        unknown = sorted(set(names) - sheet)
        if unknown:
            problems.append(f"pack.{key} names scenes not in the scene sheet: {', '.join(unknown)} (sheet: {', '.join(scenes)})")
    both = sorted(set(s.test_scenes) & set(s.val_scenes))
    if both:
        problems.append(f"pack.test_scenes and pack.val_scenes both name {', '.join(both)}: a scene belongs to one split")
    if problems or not scenes:
        return problems
    if len(scenes) == 1:
        named = [k for k, names in (("pack.test_scenes", s.test_scenes), ("pack.val_scenes", s.val_scenes)) if names]
        if named:
            problems.append(f"{' and '.join(named)} name(s) the sheet's only scene '{scenes[0]}', leaving nothing to train on: a one-scene sheet "
                            "is split by frames (pack.test_share, pack.val_share); empty the list or add scenes to the sheet")
        if s.test_share <= 0:
            problems.append(f"pack.test_share is {s.test_share} and the sheet has one scene: the test split would be empty; "
                            "set pack.test_share (e.g. 0.2: the last fifth of the frames)")
        elif s.test_share + s.val_share >= 1:
            problems.append(f"pack.test_share ({s.test_share}) + pack.val_share ({s.val_share}) >= 1: no frames would be left to train on")
        return problems
    n_test = len(s.test_scenes) if s.test_scenes else share_count(len(scenes), s.test_share, at_least_one=True)
    if n_test == 0:
        problems.append(f"pack.test_scenes is empty and pack.test_share is {s.test_share}: the test split would be empty; "
                        f"name test scenes in pack.test_scenes (of: {', '.join(scenes)}) or set pack.test_share (e.g. 0.2)")
        return problems
    n_val = len(s.val_scenes) if s.val_scenes else share_count(len(scenes) - n_test, s.val_share, at_least_one=False)
    if n_test + n_val >= len(scenes):
        problems.append(f"the test split ({n_test}: {'pack.test_scenes' if s.test_scenes else 'pack.test_share'}) and the validation split "
                        f"({n_val}: {'pack.val_scenes' if s.val_scenes else 'pack.val_share'}) take all {len(scenes)} scenes, "
                        "leaving none to train on; name fewer scenes or lower the shares")
    return problems


def check_split_settings(config: dict, scenes: list[str]) -> list[str]:
    """Start-up check of the workflow config's ``pack`` splits against the sheet's scenes (messages name the keys)."""
    return split_problems(list(scenes), PackSettings.from_config(dict(config.get("pack") or {})))


def scene_splits(scenes: list[str], s: PackSettings) -> dict[str, str] | None:
    """Scene -> split for a sheet of two or more scenes; None for a one-scene sheet (split by frames)."""
    if len(scenes) < 2:
        return None
    problems = split_problems(scenes, s)
    if problems:
        raise ValueError("; ".join(problems))
    ranked = sorted(scenes, key=lambda name: scene_rank(name, s.seed))
    test = list(s.test_scenes) or ranked[: share_count(len(scenes), s.test_share, at_least_one=True)]
    rest = [name for name in ranked if name not in test]
    val = list(s.val_scenes) or rest[: share_count(len(rest), s.val_share, at_least_one=False)]
    return {name: "test" if name in test else "val" if name in val else "train" for name in scenes}


def frame_splits(indices: pd.Series, s: PackSettings) -> pd.Series:
    """One scene split by frames: the last ``test_share`` of ``indices`` (at least one) test, the
    ``val_share`` block before them val, the rest train."""
    n = len(indices)
    n_test = share_count(n, s.test_share, at_least_one=True)
    n_val = min(share_count(n, s.val_share, at_least_one=False), n - n_test)
    if n and n_test + n_val >= n:
        log.warning("one scene of %d blurry frames: pack.test_share %.3g and pack.val_share %.3g leave no frame for training", n, s.test_share, s.val_share)
    order = indices.rank(method="first").to_numpy()
    split = np.where(order > n - n_test, "test", np.where(order > n - n_test - n_val, "val", "train"))
    return pd.Series(split, index=indices.index, dtype=object)
