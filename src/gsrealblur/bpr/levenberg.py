"""Levenberg-Marquardt for the trajectory model (``refine_bpr.trajectory_solver: lm``): the path's few control
points fitted by damped Gauss-Newton steps on the residual image instead of Adam steps on its gradient.

The loss is the trajectory model's L1 (``TrajectoryObjective.evaluate``); each step solves the Gauss-Newton
system of its iteratively reweighted least-squares form (weights ``1 / max(|r|, irls_floor)``, so the quadratic
model's minimum is the L1 fit's), damped by ``lambda * diag``, with the Jacobian from the renders already made
(``TrajectoryObjective.jacobian``: image-space linearisation, no backward pass). A step is kept only when it
lowers the L1 loss (then lambda shrinks), else lambda grows and the step is solved again; so the loss never
rises and the start is the worst outcome. A non-finite loss or Jacobian stops the fit with the flag ``nan``
(the best path so far kept), as Adam's loop does. The fit stops after ``evaluations`` loss evaluations (each one
set of ``trajectory_samples`` forward renders), when a kept step moves no sample's image by more than
``min_step_px`` (RMS over the covered grid), or after ``max_rejections`` rejected steps in a row.
"""

from __future__ import annotations

import torch

from .settings import BPRSettings

IRLS_FLOOR = 1.0  # residuals under this (0-255 scale) weigh as this: the L1 weight 1 / |r| bounded
LAMBDA_START, LAMBDA_UP, LAMBDA_DOWN, LAMBDA_MIN = 1e-2, 4.0, 3.0, 1e-6
MAX_REJECTIONS = 4


def step_motion_px(motions: torch.Tensor, delta: torch.Tensor, covered: torch.Tensor) -> float:
    """The largest RMS image motion (px, over ``covered`` pixels) of any sample for the parameter step ``delta``;
    ``motions`` (n, h, w, 2, P) from ``TrajectoryObjective.jacobian``."""
    flow = motions @ delta  # (n, h, w, 2)
    per_pixel = (flow * flow).sum(-1)
    weights = covered.to(per_pixel)
    rms = ((per_pixel * weights).sum((1, 2)) / weights.sum().clamp(min=1)).sqrt()
    return float(rms.max())


def levenberg_marquardt(objective, x0: torch.Tensor, evaluations: int, s: BPRSettings, min_step_px: float) -> dict:
    """Fit ``objective``'s parameters (its control points (K + 1, 6), or a vector with a bounded read-out that
    ``objective.project`` clamps) from ``x0``; returns what ``bpr.optimise.minimise`` returns
    (``x``, ``first``, ``final``, ``flags``, ``iterations`` = loss evaluations after the first, ``trace`` = the
    loss of every evaluation after the first), with ``steps`` (kept steps) and ``stop`` (why it stopped)."""
    project = getattr(objective, "project", lambda v: v)
    x = x0.detach().clone()
    current = objective.evaluate(x)
    first = current
    if float(current["coverage"]) < s.min_coverage:
        return {"x": x, "first": first, "final": first, "flags": ["low_coverage"], "iterations": 0, "trace": [], "steps": 0, "stop": "low_coverage"}
    if not torch.isfinite(current["loss"]):
        return {"x": x, "first": first, "final": first, "flags": ["nan"], "iterations": 0, "trace": [], "steps": 0, "stop": "nan"}
    lam, trace, steps, rejections, stop, flags = LAMBDA_START, [], 0, 0, "evaluations", []
    jac = motions = None
    for _ in range(evaluations):
        if jac is None:
            jac, motions = objective.jacobian(current)
            r = current["residual"].reshape(-1).double()
            j = jac.reshape(r.numel(), -1).double()
            weight = 1.0 / r.abs().clamp(min=IRLS_FLOOR)
            jtj = j.T @ (j * weight[:, None])
            jtr = j.T @ (r * weight)
            damp = torch.diag(jtj).clamp(min=1e-12 * float(torch.diag(jtj).max().clamp(min=1e-30)))
            covered = current["alpha_low"] > 0.5
        if not bool(torch.isfinite(jtj).all() & torch.isfinite(jtr).all()):
            flags, stop = ["nan"], "nan"
            break
        delta = torch.linalg.solve(jtj + lam * torch.diag(damp), -jtr).to(x)
        moved = project(x + delta.reshape(x.shape))  # a bounded parameter (the read-out) kept inside its range
        delta = (moved - x).reshape(-1)
        candidate = objective.evaluate(moved)
        value = float(candidate["loss"])
        if not torch.isfinite(torch.tensor(value)):  # a render gave NaN / Inf: flagged, the best path so far kept
            flags, stop = ["nan"], "nan"
            break
        trace.append(value)
        if value < float(current["loss"]):
            motion = step_motion_px(motions, delta, covered)
            x, current, jac = moved, candidate, None
            lam, steps, rejections = max(lam / LAMBDA_DOWN, LAMBDA_MIN), steps + 1, 0
            if motion < min_step_px:
                stop = "converged"
                break
        else:
            lam, rejections = lam * LAMBDA_UP, rejections + 1
            if rejections >= MAX_REJECTIONS:
                stop = "no_descent"
                break
    final = {k: current[k] for k in ("loss", "colour", "coverage")}
    return {"x": x, "first": first, "final": final, "flags": flags, "iterations": len(trace), "trace": trace, "steps": steps, "stop": stop}
