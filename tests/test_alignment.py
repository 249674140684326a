"""Alignment in pixels: the flow measure reads known sub-pixel shifts, counts only covered, textured pixels,
and its summary and card say what was measured."""

import numpy as np
import pandas as pd
import pytest
from scipy import ndimage

from conftest import bundled_photo
from gsrealblur.analysis.alignment import AlignmentSettings, alignment_markdown, alignment_summary, compare
from gsrealblur.curate.pack import SceneInputs, alignment_section
from gsrealblur.flow import textured


def shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``image`` with its content moved by exactly (dx, dy) px: a Fourier shift (band-limited, periodic at the
    borders). A bicubic warp is not an exact sub-pixel shift: DIS reads 0.31 px for a 0.25 px bicubic shift of
    this photo and 0.27 px for the Fourier one."""
    return np.stack([np.real(np.fft.ifft2(ndimage.fourier_shift(np.fft.fft2(image[..., c].astype(np.float64)), (dy, dx))))
                     for c in range(3)], -1).clip(0, 1).astype(np.float32)


@pytest.mark.parametrize("dx, dy", [(0.0, 0.0), (0.1, 0.0), (0.25, 0.0), (0.5, -0.3), (1.5, 1.0)])
def test_the_flow_median_reads_a_known_shift_to_four_hundredths_of_a_pixel(dx, dy):
    truth = bundled_photo("astronaut", (320, 240))
    covered = np.ones(truth.shape[:2], bool)
    m = compare(truth, shifted(truth, dx, dy), covered, AlignmentSettings())
    assert m["flow_median_px"] == pytest.approx(np.hypot(dx, dy), abs=0.04)
    assert m["flow_pixels"] > 0.2 * truth.shape[0] * truth.shape[1]
    if dx == dy == 0:
        assert m["psnr"] > 100  # the FFT round trip alone


def test_only_covered_textured_pixels_are_measured():
    truth = bundled_photo("astronaut", (320, 240))
    target = shifted(truth, 0.5, 0.0)
    covered = np.ones(truth.shape[:2], bool)
    covered[:, :160] = False  # the left half is a hole of the render: garbage there
    target[:, :160] = np.random.default_rng(0).random((240, 160, 3))
    s = AlignmentSettings()
    m = compare(truth, target, covered, s)
    assert m["flow_pixels"] == int((covered & textured(truth, s.min_gradient)).sum())
    assert m["flow_median_px"] == pytest.approx(0.5, abs=0.08) and m["psnr"] > 25  # a 0.5 px shift alone: ~28 dB
    flat = np.full_like(truth, 0.5)
    assert np.isnan(compare(flat, flat, covered, s)["flow_median_px"])  # no texture: not reported


def test_summary_markdown_and_card_section():
    rows = [{"scene": "s", "index": i, "name": f"{i}.png", "reference": ref, "pose": pose, "flow_median_px": v + i * 0.1, "flow_p90_px": 2 * v,
             "flow_pixels": 1000, "psnr": 30.0 + v, "ssim": 0.9} for i in range(3) for ref in ("mean", "mid") for pose, v in (("initial", 1.0), ("refined", 0.2))]
    summary = alignment_summary(pd.DataFrame(rows))
    assert summary["mean"]["refined"]["flow_median_px"] == pytest.approx(0.3) and summary["mid"]["initial"]["pairs"] == 3
    md = alignment_markdown("s", summary)
    assert "| mean exposure pose | refined pose | 3 | 0.300 |" in md
    from gsrealblur.analysis.alignment import refinement_outcome

    refined = pd.DataFrame({"index": [0, 1, 2, 3, 4], "status": ["refined", "refined", "flagged", "refined", "skipped"], "flags": ["", "", "nan", "", "not_registered"]})
    outcome = refinement_outcome(refined)
    assert outcome == {"refined": 3, "skipped": 1, "flagged": [{"index": 2, "flags": "nan"}]}
    assert "Initial and refined targets over the same 3 refined pairs. Left out: 1 frame(s) the refinement flagged (2: nan) and 1 skipped." in alignment_markdown("s", summary, outcome)
    sc = SceneInputs("s", *[pd.DataFrame()] * 5, gate={}, alignment=summary)
    lines = alignment_section([sc])
    assert any(line.startswith("| s | mean exposure pose | refined pose | 3 | 0.300 |") for line in lines)
    assert alignment_section([SceneInputs("t", *[pd.DataFrame()] * 5, gate={})]) == []
