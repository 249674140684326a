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
    jitter = (torch.randn(3, generator=g) * 1e-6).to(device)  # omega not exactly zero (see NOTES: NaNs); same draw on every device
    zero = torch.zeros(3, device=device)
    if s.step_px is not None:  # per-direction steps of step_px image pixels (bpr.objective.pixel_steps)
        unit = objective.pixel_steps().to(device) * s.step_px
        if not torch.isfinite(unit).all():
            unit = torch.tensor([s.lr_rotation] * 3 + [s.lr_translation * scene_scale] * 3, device=device)
        u_omega, u_dt = torch.zeros(3, device=device, requires_grad=True), torch.zeros(3, device=device, requires_grad=True)
        opt = torch.optim.Adam([u_omega, u_dt], lr=1.0, eps=1e-15)
        params = lambda: (jitter + u_omega * unit[:3], u_dt * unit[3:])  # noqa: E731
    else:
        omega = jitter.clone().requires_grad_()
        dt = torch.zeros(3, device=device, requires_grad=True)
        opt = torch.optim.Adam([{"params": [omega], "lr": s.lr_rotation}, {"params": [dt], "lr": s.lr_translation * scene_scale}], eps=1e-15)
        params = lambda: (omega, dt)  # noqa: E731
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
        omega, dt = params()
        out = objective(omega, dt)
        loss = out["loss"]
        if not torch.isfinite(loss):
            flags.append("nan")
            break
        loss.backward()
        if not all(torch.isfinite(p.grad).all() for group in opt.param_groups for p in group["params"]):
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
