"""Scene-level checks on the registration of the blurry frames (torch-free: merge_shards runs it)."""

from __future__ import annotations

import pandas as pd


DEFAULT_MIN_REGISTERED_SHARE = 0.3  # estimate_pose.min_registered_share when the config leaves it out


class RegistrationError(RuntimeError):
    """Too few blurry frames of a scene registered; the message names the scene."""


def check_registered_share(scene: str, table: pd.DataFrame, min_registered_share: float) -> None:
    """Raise RegistrationError when fewer than ``min_registered_share`` of the scene's blurry frames
    (rows of a poses_initial table) registered; the message gives the most common reasons."""
    n_ok = int((table.status == "registered").sum())
    share = n_ok / max(1, len(table))
    if share < min_registered_share:
        reasons = table.loc[table.status != "registered", "reason"].value_counts().head(3)
        raise RegistrationError(
            f"scene '{scene}': only {n_ok}/{len(table)} blurry frames registered ({100 * share:.0f}% < "
            f"estimate_pose.min_registered_share = {100 * min_registered_share:.0f}%); most common reasons: "
            + "; ".join(f"{r} ({n})" for r, n in reasons.items())
            + ". Check that both videos show the same scene and that the handheld path stays inside the gimbal path"
        )
