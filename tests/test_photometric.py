"""The colour model between a render and a blurry frame (gsrealblur.photometric): recovery, robustness, identity."""

import numpy as np
import pytest
import torch

from conftest import bundled_photo
from gsrealblur.photometric import apply_colour, as_list, fit_colour, fit_lowpassed, from_list, gains, identity, lowpass


def _photo() -> torch.Tensor:
    return torch.from_numpy(bundled_photo("astronaut", (256, 192))) * 0.7 + 0.05  # headroom: a 1.3x gain clips little


def _shift(img: torch.Tensor, gain=(1.3 * 1.08, 1.3, 1.3 * 0.9), offset=(0.01, -0.02, 0.0)) -> torch.Tensor:
    return (img * torch.tensor(gain) + torch.tensor(offset)).clamp(0, 1)


def test_gain_offset_recovers_exposure_and_white_balance_under_outliers():
    src = _photo()
    tgt = _shift(src)
    tgt[40:80, 50:120] = torch.tensor([0.2, 0.8, 0.3])  # an occluder the render does not have (4% of pixels)
    coeffs = fit_colour(lowpass(src, 4), lowpass(tgt, 4), "gain_offset")
    np.testing.assert_allclose(gains(coeffs), [1.3 * 1.08, 1.3, 1.3 * 0.9], atol=0.02)
    np.testing.assert_allclose(coeffs[:, 3].numpy(), [0.01, -0.02, 0.0], atol=0.01)
    assert torch.count_nonzero(coeffs[:, :3] - torch.diag(torch.diag(coeffs[:, :3]))) == 0  # diagonal only


def test_plain_least_squares_would_be_pulled_by_the_outliers():
    """The robust weights matter: one IRLS iteration (ordinary least squares) misses the gains by more."""
    src = _photo()
    tgt = _shift(src)
    tgt[40:100, 50:160] = torch.tensor([0.2, 0.8, 0.3])
    robust = fit_colour(lowpass(src, 4), lowpass(tgt, 4), "gain_offset")
    plain = fit_colour(lowpass(src, 4), lowpass(tgt, 4), "gain_offset", iterations=1)
    truth = np.array([1.3 * 1.08, 1.3, 1.3 * 0.9])
    assert np.abs(gains(robust) - truth).max() < 0.03
    assert np.abs(gains(plain) - truth).max() > 3 * np.abs(gains(robust) - truth).max()


def test_affine_recovers_channel_cross_talk():
    src = _photo()
    A = torch.tensor([[1.1, 0.1, 0.0], [0.05, 0.95, 0.05], [0.0, -0.1, 1.2]])
    tgt = (src @ A.T + torch.tensor([0.0, 0.02, -0.01])).clamp(0, 1)
    coeffs = fit_colour(lowpass(src, 2), lowpass(tgt, 2), "affine")
    np.testing.assert_allclose(coeffs[:, :3].numpy(), A.numpy(), atol=0.02)
    mapped = apply_colour(src, coeffs)
    assert float((mapped - tgt).abs().mean()) < 0.005


def test_identity_for_none_for_matched_images_and_for_a_flat_image():
    src = _photo()
    assert torch.equal(fit_colour(src, src * 2, "none"), identity())
    same = fit_lowpassed(src, src, "gain_offset", 8)
    np.testing.assert_allclose(same.numpy(), identity().numpy(), atol=1e-3)
    flat = torch.full((64, 64, 3), 0.5)
    flat_fit = fit_colour(flat, flat * 1.2, "gain_offset")  # no colour variety: gain and offset are not identifiable
    assert torch.isfinite(flat_fit).all()
    np.testing.assert_allclose(apply_colour(flat, flat_fit).numpy(), (flat * 1.2).numpy(), atol=0.01)  # but the mapping fits


def test_masked_pixels_and_clipped_pixels_are_left_out():
    src = _photo()
    tgt = _shift(src)
    alpha = torch.ones(src.shape[:2])
    alpha[:, :100] = 0  # a hole in the render: garbage there
    garbage = src.clone()
    garbage[:, :100] = 0.9
    coeffs = fit_lowpassed(garbage, tgt, "gain_offset", 4, alpha)
    np.testing.assert_allclose(gains(coeffs), [1.3 * 1.08, 1.3, 1.3 * 0.9], atol=0.02)


def test_coefficients_round_trip_as_twelve_numbers():
    c = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    assert as_list(c) == [float(v) for v in range(12)]
    np.testing.assert_array_equal(from_list(as_list(c)), c.numpy())
    with pytest.raises(ValueError, match="12 numbers"):
        from_list([1.0, 2.0])
    with pytest.raises(ValueError, match="gain_offset"):
        fit_colour(_photo(), _photo(), "gamma")


@pytest.mark.parametrize("model", ["gain_offset", "affine"])
def test_the_fit_a_gpu_runs_weights_pixels_instead_of_selecting_them_and_never_waits_on_the_host(model):
    """Off the CPU the fit keeps every pixel with a zero weight for the unusable ones (select_pixels=False): the
    same coefficients as selecting them (the CPU's way) to 1e-9, with and without a mask, the identity when too
    few pixels are usable, and no op that makes the host wait for a GPU (an item read, a data-dependent size, a
    solver's error check), counted here on the CPU."""
    from gsrealblur.tensors import HostSyncCounter

    src = lowpass(_photo(), 4)
    tgt = _shift(src)
    tgt[10:20, 12:30] = torch.tensor([0.2, 0.8, 0.3])  # an occluder: the robust weights matter
    tgt[0:6] = 1.0  # clipped rows: left out
    mask = torch.ones(src.shape[:2])
    mask[:, :8] = 0.0
    for m in (None, mask):
        selected = fit_colour(src, tgt, model, m, select_pixels=True)
        with HostSyncCounter() as syncs:
            weighted = fit_colour(src, tgt, model, m, select_pixels=False)
        assert syncs.total == 0, syncs.counts
        np.testing.assert_allclose(weighted.numpy(), selected.numpy(), atol=1e-9)
        assert not torch.equal(selected, identity())
    with HostSyncCounter() as syncs:
        selected_default = fit_colour(src, tgt, model)
    assert syncs.counts["index[bool mask]"] == 2 and torch.equal(selected_default, fit_colour(src, tgt, model, select_pixels=True))  # the CPU default
    few = torch.zeros(src.shape[:2])
    few[30, 8:18] = 1.0  # 10 usable pixels < min_pixels
    assert torch.equal(fit_colour(src, tgt, model, few, select_pixels=False), identity())
    assert torch.equal(fit_colour(src, tgt, model, few, select_pixels=True), identity())
