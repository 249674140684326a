"""BPR's optimiser: Adam with an exponential learning-rate decay, the best parameters seen kept, NaN/Inf and
divergence stopping the frame with a flag, too little coverage skipping it. One loop (``minimise``) serves
BPR's pose update (``refine_frame``) and the trajectory model's path with ``trajectory_solver: adam``
(``bpr.trajectory.refine_path``; the default solver is ``bpr.levenberg``)."""

from __future__ import annotations

from typing import Callable

import torch

from .objective import FrameObjective
from .settings import BPRSettings


# The loop reads the device's stop flag (a non-finite loss or gradient, a divergence) every this many iterations:
# one host sync per STOP_CHECK_EVERY iterations instead of several per iteration. A stop takes effect at its own
# iteration all the same (nothing after it can become the best); only up to STOP_CHECK_EVERY - 1 evaluations
# after it are wasted.
STOP_CHECK_EVERY = 5


def minimise(evaluate: Callable[[torch.Tensor], dict], x0: torch.Tensor, units: torch.Tensor, iterations: int, s: BPRSettings,
             jitter: torch.Tensor | None = None) -> dict:
    """Minimise ``evaluate(x)["loss"]`` over ``x = x0 + jitter + u * units`` with Adam on ``u`` (learning rate 1,
    so a step moves each coordinate of ``x`` by about its ``units``, broadcast against ``x0``), decayed to
    ``lr_final_factor`` over ``iterations``; ``x0`` itself is the first candidate (``jitter`` only moves
    the optimiser's start off a point where a gradient is undefined). ``evaluate`` returns a dict with ``loss`` (a scalar tensor) and
    ``coverage`` (a number or a 0-d tensor); at ``x0`` a coverage under ``min_coverage`` flags ``low_coverage``
    and nothing is optimised. A non-finite loss or gradient stops the loop (flag ``nan``), as does a loss over
    ``divergence_factor`` x the first (flag ``diverged``, that iteration still counted).
    Returns ``x`` (the best seen, detached), ``first`` and ``final`` (``evaluate``'s outputs at ``x0`` and at
    ``x``, no gradient), ``flags`` (``low_coverage``, ``nan``, ``diverged``), ``iterations`` run (up to the stop)
    and ``trace`` (the loss per iteration). The best iterate and the stop are kept on the device (see
    :data:`STOP_CHECK_EVERY`)."""
    x0 = x0.detach()
    origin = x0 + jitter if jitter is not None else x0
    u = torch.zeros_like(x0, requires_grad=True)
    opt = torch.optim.Adam([u], lr=1.0, eps=1e-15)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, s.lr_final_factor ** (1.0 / max(1, iterations)))
    with torch.no_grad():
        first = evaluate(x0)
    if float(first["coverage"]) < s.min_coverage:
        return {"x": x0.clone(), "first": first, "final": first, "flags": ["low_coverage"], "iterations": 0, "trace": []}
    best_loss, best_x = first["loss"].detach().clone(), x0.clone()
    limit = s.divergence_factor * best_loss.double()  # a loss above it diverged (compared in float64)
    stopped = torch.zeros((), dtype=torch.bool, device=x0.device)
    losses, finite_at = [], []  # per iteration, on the device
    for it in range(1, iterations + 1):
        opt.zero_grad(set_to_none=True)
        x = origin + u * units
        loss = evaluate(x)["loss"]
        loss.backward()
        value = loss.detach()
        finite = torch.isfinite(value) & torch.isfinite(u.grad).all()
        improved = finite & ~stopped & (value < best_loss)
        best_loss, best_x = torch.where(improved, value, best_loss), torch.where(improved, x.detach(), best_x)
        losses.append(value)
        finite_at.append(finite)
        stopped = stopped | ~finite | (value.double() > limit)
        opt.step()
        sched.step()
        if it % STOP_CHECK_EVERY == 0 and it < iterations and bool(stopped):
            break
    first_loss, *trace = torch.stack([first["loss"].detach(), *losses]).tolist()  # one read: the first loss and the trace
    flags: list[str] = []
    run = len(trace)
    for k, ok in enumerate(torch.stack(finite_at).tolist() if finite_at else []):  # the first stop ends the run
        if not ok:  # that iteration's loss or gradient was not finite: not in the trace
            flags, run, trace = ["nan"], k + 1, trace[:k]
            break
        if trace[k] > s.divergence_factor * first_loss:  # the device's comparison, on the host
            flags, run, trace = ["diverged"], k + 1, trace[: k + 1]
            break
    with torch.no_grad():  # the best parameters once more (the stored value was before their step)
        final = evaluate(best_x)
    return {"x": best_x, "first": first, "final": final, "flags": flags, "iterations": run, "trace": trace}


def step_units(pixel_steps: Callable[[], torch.Tensor], s: BPRSettings, scene_scale: float, device: torch.device) -> torch.Tensor:
    """(6,) step size per pose parameter [omega | dT]: ``step_px`` image pixels (``pixel_steps()``, see
    ``bpr.objective.pixel_steps``) when set and finite, else ``lr_rotation`` and ``lr_translation`` x the
    scene scale."""
    fixed = torch.tensor([s.lr_rotation] * 3 + [s.lr_translation * scene_scale] * 3, device=device)
    if s.step_px is None:
        return fixed
    unit = pixel_steps().to(device) * s.step_px
    return unit if torch.isfinite(unit).all() else fixed


def refine_frame(objective: FrameObjective, s: BPRSettings, scene_scale: float) -> dict:
    """Optimise one frame's pose update (omega, dT); returns the best one and its diagnostics."""
    g = torch.Generator().manual_seed(s.seed)
    device = getattr(objective, "device", torch.device("cpu"))  # a wrapped objective (test hook) runs on the CPU
    jitter = (torch.randn(3, generator=g) * 1e-6).to(device)  # omega not exactly zero (see NOTES: NaNs); same draw on every device
    units = step_units(lambda: objective.pixel_steps(), s, scene_scale, device)
    out = minimise(lambda x: objective(x[:3], x[3:]), torch.zeros(6, device=device), units, s.iterations, s, torch.cat([jitter, torch.zeros(3, device=device)]))
    first, final, x = out["first"], out["final"], out["x"]
    return {"omega": x[:3], "dt": x[3:], "loss_initial": float(first["loss"]), "loss_final": float(final["loss"]), "coverage": float(first["coverage"]),
            "centroid_initial": float(first.get("centroid", float("nan"))), "centroid_final": float(final.get("centroid", float("nan"))),
            "flags": out["flags"], "iterations": out["iterations"], "trace": out["trace"], "kernel": final.get("kernel"), "colour": final.get("colour")}
