"""BPR's one optimiser loop (bpr.optimise.minimise) and its step sizes, on analytic losses (no rendering)."""

import math

import pytest
import torch

from gsrealblur.bpr.optimise import minimise, step_units
from gsrealblur.bpr.settings import BPRSettings


def quadratic(target: torch.Tensor, scale: torch.Tensor, coverage: float = 1.0, calls: list | None = None):
    """Loss sum(((x - target) / scale)^2): every coordinate as hard as the next once steps follow ``scale``."""
    def evaluate(x):
        if calls is not None:
            calls.append(x.detach().clone())
        return {"loss": (((x - target) / scale) ** 2).sum(), "coverage": coverage}
    return evaluate


def test_minimise_moves_each_column_by_its_units_and_reaches_the_minimum():
    """Control points (3, 6) with per-column units (6,), broadcast: a rotation-like column 1e-3 and a
    translation-like one 1e-1 are both solved in the same 60 Adam steps."""
    s = BPRSettings(lr_final_factor=0.01)
    scale = torch.tensor([1e-3] * 3 + [1e-1] * 3)
    target = torch.stack([scale * k for k in (2.0, -3.0, 1.5)])
    out = minimise(quadratic(target, scale), torch.zeros(3, 6), scale, 60, s)
    assert out["flags"] == [] and out["iterations"] == 60 and len(out["trace"]) == 60
    err = ((out["x"] - target) / scale).abs()
    assert float(err.max()) < 0.1, err
    assert float(out["final"]["loss"]) < 1e-2 * float(out["first"]["loss"])


def test_nothing_better_than_the_start_returns_exactly_the_start_without_its_jitter():
    s = BPRSettings()
    x0 = torch.tensor([0.1, -0.2, 0.3])
    out = minimise(quadratic(x0, torch.ones(3)), x0, torch.ones(3), 5, s, jitter=torch.full((3,), 1e-3))
    assert torch.equal(out["x"], x0) and float(out["final"]["loss"]) == 0.0


def test_low_coverage_is_flagged_and_nothing_is_optimised():
    calls: list = []
    x0 = torch.zeros(6)
    out = minimise(quadratic(torch.ones(6), torch.ones(6), coverage=0.1, calls=calls), x0, torch.ones(6), 20, BPRSettings(min_coverage=0.5))
    assert out["flags"] == ["low_coverage"] and out["iterations"] == 0 and len(calls) == 1 and torch.equal(out["x"], x0)


def test_nan_and_divergence_stop_the_loop_and_keep_the_best_point():
    target, ones = torch.ones(3), torch.ones(3)
    count = [0]

    def turns_nan(x):
        count[0] += 1
        loss = ((x - target) ** 2).sum()
        return {"loss": loss * math.nan if count[0] > 4 else loss, "coverage": 1.0}

    out = minimise(turns_nan, torch.zeros(3), 0.1 * ones, 30, BPRSettings())
    assert out["flags"] == ["nan"] and out["iterations"] == 4  # calls: first, three steps, then NaN
    assert float(((out["x"] - target) ** 2).sum()) < 3.0 and torch.isfinite(out["x"]).all()

    def grows(x):  # loss rises away from the start whichever way a step goes
        return {"loss": 1.0 + 100.0 * (x ** 2).sum(), "coverage": 1.0}

    out = minimise(grows, torch.zeros(3), ones, 30, BPRSettings(divergence_factor=10.0), jitter=torch.full((3,), 1.0))
    assert out["flags"] == ["diverged"] and out["iterations"] == 1 and torch.equal(out["x"], torch.zeros(3))


def test_step_units_are_pixel_steps_when_asked_and_finite_else_the_learning_rates():
    cpu = torch.device("cpu")
    lrs = torch.tensor([2e-3] * 3 + [4e-3 * 5.0] * 3)

    def never():
        raise AssertionError("pixel_steps() must not run without step_px")

    assert torch.allclose(step_units(never, BPRSettings(lr_rotation=2e-3, lr_translation=4e-3), 5.0, cpu), lrs)
    pixel = torch.tensor([1e-3, 1e-3, 2e-3, 1e-2, 1e-2, 5e-2])
    s = BPRSettings(lr_rotation=2e-3, lr_translation=4e-3, step_px=0.5)
    assert torch.allclose(step_units(lambda: pixel, s, 5.0, cpu), 0.5 * pixel)
    assert torch.allclose(step_units(lambda: torch.tensor([1e-3] * 5 + [math.nan]), s, 5.0, cpu), lrs)


@pytest.mark.parametrize("shape", [(6,), (2, 6)])
def test_minimise_leaves_its_start_untouched(shape):
    x0 = torch.zeros(shape)
    minimise(quadratic(torch.ones(shape), torch.ones(6)), x0, torch.ones(6), 3, BPRSettings())
    assert torch.equal(x0, torch.zeros(shape))


def test_the_loop_reads_the_device_once_per_stop_check_and_a_late_stop_still_counts_from_its_iteration():
    """On a GPU each value read back stalls the queue: the best iterate and the stop flags stay on the device,
    read every STOP_CHECK_EVERY iterations (counted here on the CPU); a divergence inside a window still ends
    the run at its own iteration, with the best point from before it."""
    from gsrealblur.bpr.optimise import STOP_CHECK_EVERY
    from gsrealblur.tensors import HostSyncCounter

    k = STOP_CHECK_EVERY
    scale = torch.ones(3)
    with HostSyncCounter() as syncs:
        out = minimise(quadratic(torch.ones(3), scale), torch.zeros(3), 0.1 * scale, 3 * k, BPRSettings())
    assert syncs.total == 2 and out["iterations"] == 3 * k and out["flags"] == []  # checks after k and 2k, none after the last
    count = [0]

    def jumps(x):  # fine until the 8th evaluation (iteration 7), then far above the first loss
        count[0] += 1
        loss = ((x - torch.ones(3)) ** 2).sum()
        return {"loss": loss + 1e3 if count[0] == 8 else loss, "coverage": 1.0}

    out = minimise(jumps, torch.zeros(3), 0.1 * scale, 3 * k, BPRSettings())
    assert out["flags"] == ["diverged"] and out["iterations"] == 7 and len(out["trace"]) == 7
    assert count[0] == 2 * k + 1 + 1  # the window of the stop ran to its end (2k iterations), plus first and final
    assert out["trace"][-1] > 1e3 and min(out["trace"][:-1]) == pytest.approx(float(out["final"]["loss"]))
