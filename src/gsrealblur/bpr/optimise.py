"""BPR's optimiser for one frame: Adam on (omega, dT) with an exponential learning-rate decay, the best pose
seen kept, NaN/Inf and divergence stopping the frame with a flag, too little coverage skipping it."""

from __future__ import annotations

import torch

from .objective import FrameObjective
from .settings import BPRSettings


def refine_frame(objective: FrameObjective, s: BPRSettings, scene_scale: float) -> dict:
    """Optimise one frame; returns the best pose and its diagnostics."""
    g = torch.Generator().manual_seed(s.seed)
    device = getattr(objective, "device", torch.device("cpu"))  # a wrapped objective (test hook) runs on the CPU
    omega = (torch.randn(3, generator=g) * 1e-6).to(device).requires_grad_()  # not exactly zero (see NOTES: NaNs); same draw on every device
    dt = torch.zeros(3, device=device, requires_grad=True)
    zero = torch.zeros(3, device=device)
    opt = torch.optim.Adam([{"params": [omega], "lr": s.lr_rotation}, {"params": [dt], "lr": s.lr_translation * scene_scale}], eps=1e-15)
    gamma = s.lr_final_factor ** (1.0 / max(1, s.iterations))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    flags: list[str] = []
    trace: list[float] = []
    with torch.no_grad():
        first = objective(zero, zero)
    init_loss = float(first["loss"])
    result = {"loss_initial": init_loss, "coverage": first["coverage"], "centroid_initial": float(first.get("centroid", float("nan")))}
    best = (init_loss, zero, zero, first)
    if first["coverage"] < s.min_coverage:
        flags.append("low_coverage")
        return {**result, "omega": best[1], "dt": best[2], "loss_final": init_loss, "centroid_final": result["centroid_initial"], "flags": flags, "iterations": 0, "trace": trace, "kernel": first.get("kernel")}
    it = 0
    for it in range(1, s.iterations + 1):
        opt.zero_grad(set_to_none=True)
        out = objective(omega, dt)
        loss = out["loss"]
        if not torch.isfinite(loss):
            flags.append("nan")
            break
        loss.backward()
        if not (torch.isfinite(omega.grad).all() and torch.isfinite(dt.grad).all()):
            flags.append("nan")
            break
        value = loss.item()
        trace.append(value)
        if value < best[0]:
            best = (value, omega.detach().clone(), dt.detach().clone(), out)
        if value > s.divergence_factor * init_loss:
            flags.append("diverged")
            break
        opt.step()
        sched.step()
    # evaluate the best pose once more (the stored one was before its step)
    with torch.no_grad():
        final = objective(best[1], best[2])
    return {**result, "omega": best[1], "dt": best[2], "loss_final": float(final["loss"]), "centroid_final": float(final.get("centroid", float("nan"))),
            "flags": flags, "iterations": it, "trace": trace, "kernel": final.get("kernel"), "colour": final.get("colour")}
