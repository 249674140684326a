"""Score's ground-truth-free alignment indicator (``flow.lowfreq_flow`` -> ``flow_lowfreq_px``): it reads a
known shift of a real photo through motion blur in full-resolution pixels, ignores render holes, reports
nothing without texture, and the one alignment table prints both the rule's page and the card."""

import cv2
import numpy as np
import pytest
from scipy import ndimage

from conftest import LUND, repo_data
from gsrealblur.flow import alignment_table, area_downsample, lowfreq_flow


def street(size=(400, 300)) -> np.ndarray:
    """A real street photo (tests/data/lund), area-resized to ``size`` (w, h), float sRGB."""
    img = cv2.cvtColor(cv2.imread(str(repo_data(LUND) / "11.jpg")), cv2.COLOR_BGR2RGB)
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Content moved by exactly (dx, dy) px (a Fourier shift, as tests/test_alignment.py)."""
    return np.stack([np.real(np.fft.ifft2(ndimage.fourier_shift(np.fft.fft2(image[..., c].astype(np.float64)), (dy, dx))))
                     for c in range(3)], -1).clip(0, 1).astype(np.float32)


def motion_blurred(image: np.ndarray, length: int = 15, angle_deg: float = 30.0) -> np.ndarray:
    """A straight motion blur of ``length`` px centred on each pixel (its centroid: no shift), in linear light."""
    k = np.zeros((length, length), np.float32)
    k[length // 2] = 1.0
    k = cv2.warpAffine(k, cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), angle_deg, 1.0), (length, length))
    linear = np.where(image <= 0.04045, image / 12.92, ((image + 0.055) / 1.055) ** 2.4)
    out = cv2.filter2D(linear, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)
    return np.where(out <= 0.0031308, 12.92 * out, 1.055 * np.clip(out, 0, 1) ** (1 / 2.4) - 0.055).astype(np.float32)


@pytest.mark.parametrize("dx, dy", [(0.0, 0.0), (1.0, 0.0), (0.0, -1.0), (1.5, 2.0)])
def test_the_indicator_reads_a_known_shift_through_motion_blur(dx, dy):
    sharp = street()
    blurry = motion_blurred(shifted(sharp, dx, dy))  # a 15 px blur, then the frame's content sits (dx, dy) away
    covered = np.ones(sharp.shape[:2], bool)
    # what the x4 downsampling leaves of a 15 px blur reads 0.24 px when aligned (0.16 for 9 px, 0.36 for 25 px)
    assert lowfreq_flow(sharp, blurry, covered) == pytest.approx(np.hypot(dx, dy), abs=0.3)
    assert lowfreq_flow(sharp, shifted(sharp, dx, dy), covered) == pytest.approx(np.hypot(dx, dy), abs=0.2)  # no blur


def test_the_result_is_in_full_resolution_pixels_whatever_the_downsampling():
    sharp = street()
    blurry = motion_blurred(shifted(sharp, 2.0, 0.0))
    covered = np.ones(sharp.shape[:2], bool)
    for factor in (2, 4):
        assert lowfreq_flow(sharp, blurry, covered, factor=factor) == pytest.approx(2.0, abs=0.25)


def test_holes_of_the_render_are_not_measured():
    sharp = street()
    blurry = motion_blurred(shifted(sharp, 1.0, 0.0))
    render = sharp.copy()
    render[:, :200] = np.random.default_rng(0).random((300, 200, 3))  # the left half is a hole of the render: garbage there
    covered = np.ones(sharp.shape[:2], bool)
    covered[:, :200] = False
    assert lowfreq_flow(render, blurry, covered) == pytest.approx(1.0, abs=0.2)
    assert abs(lowfreq_flow(render, blurry, np.ones_like(covered)) - 1.0) > 0.5  # counted, the garbage spoils it
    # a block of the analysed grid is covered only when all its pixels are
    mask = np.ones((8, 8), bool)
    mask[0, 0] = False
    assert area_downsample(mask, 4).tolist() == [[False, True], [True, True]]


def test_no_texture_or_no_coverage_gives_nan():
    flat = np.full((240, 320, 3), 0.5, np.float32)
    assert np.isnan(lowfreq_flow(flat, flat, np.ones((240, 320), bool)))
    sharp = street()
    assert np.isnan(lowfreq_flow(sharp, sharp, np.zeros(sharp.shape[:2], bool)))
    with pytest.raises(ValueError, match="differ in size"):
        lowfreq_flow(sharp, sharp[:-1], np.ones(sharp.shape[:2], bool))


def test_one_alignment_table_with_and_without_a_scene_column():
    s = {"mean": {"refined": {"pairs": 3, "flow_median_px": 0.3, "flow_p90_px": 0.6, "psnr": 30.0, "ssim": 0.9}}}
    with_scene = alignment_table({"a": s, "b": {}})
    assert with_scene[0].startswith("| scene | ground truth at |") and with_scene[2] == "| a | mean exposure pose | refined pose | 3 | 0.300 | 0.600 | 30.00 | 0.9000 |"
    assert len(with_scene) == 3  # scene b has no summary: no row
    assert alignment_table({"a": s}, with_scene=False)[2] == "| mean exposure pose | refined pose | 3 | 0.300 | 0.600 | 30.00 | 0.9000 |"


def test_score_refuses_a_downsampling_below_one():
    from gsrealblur.curate.score import ScoreSettings

    assert ScoreSettings().flow_downsample == 4
    with pytest.raises(ValueError, match="score.flow_downsample"):
        ScoreSettings(flow_downsample=0)
