"""Blur-kernel estimation: orientation (convolution, not correlation), centroid, differentiability."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from conftest import bundled_photo
from gsrealblur.bpr.kernel import centroid, estimate_kernel, geometric_centre, kernel_stats
from gsrealblur.geometry.lie import so3_exp_torch


def photo(h=160, w=200):
    return torch.from_numpy(bundled_photo())[:h, :w].double()


def convolve(img, kernel):
    """True convolution (conv2d correlates, so flip the kernel), replicate padding."""
    r = kernel.shape[0] // 2
    x = F.pad(img.permute(2, 0, 1)[:, None], (r, r, r, r), mode="replicate")
    return F.conv2d(x, kernel.flip(0, 1)[None, None].to(img.dtype))[:, 0].permute(1, 2, 0)


def line_kernel(size, start, end, n=40):
    k = torch.zeros(size, size, dtype=torch.float64)
    c = size // 2
    for t in np.linspace(0, 1, n):
        x, y = start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1])
        k[c + int(round(y)), c + int(round(x))] += 1
    return k / k.sum()


@pytest.mark.parametrize("start, end", [((0, 0), (7, 2)), ((-3, 4), (2, -5)), ((1, 1), (1, 1))])
def test_recovers_an_off_centre_kernel_and_its_centroid(start, end):
    img = photo()
    k_true = line_kernel(25, start, end)
    k_est = estimate_kernel(img, convolve(img, k_true), size=25)
    assert torch.all(k_est >= 0) and k_est.sum().item() == pytest.approx(1.0)
    c_true = centroid(k_true) - geometric_centre(k_true)
    c_est = centroid(k_est) - geometric_centre(k_est)
    assert (c_true - c_est).norm() < 0.3  # within a fraction of a pixel
    cos = (k_est * k_true).sum() / (k_est.norm() * k_true.norm())
    assert cos > 0.9
    flipped = (k_est * k_true.flip(0, 1)).sum() / (k_est.norm() * k_true.norm())
    if start != end:
        assert flipped < cos - 0.3  # a correlation/convolution mix-up would match the flipped kernel


def test_shift_gives_centroid_at_plus_shift():
    img = photo()
    shifted = torch.roll(img, shifts=(2, 3), dims=(0, 1))  # content moves +3 px in x, +2 px in y
    k = estimate_kernel(img[10:-10, 10:-10], shifted[10:-10, 10:-10], size=15)
    np.testing.assert_allclose((centroid(k) - geometric_centre(k)).numpy(), [3.0, 2.0], atol=0.1)


def test_kernel_stats_of_a_line():
    k = line_kernel(31, (-6, 0), (6, 0), n=200)
    st = kernel_stats(k)
    assert st["orientation_deg"] == pytest.approx(0.0, abs=1.0) or st["orientation_deg"] == pytest.approx(180.0, abs=1.0)
    assert st["magnitude_px"] == pytest.approx(4 * 12 / np.sqrt(12), rel=0.1)  # 4 sigma of a uniform 12 px segment
    assert st["centroid_offset_px"] == pytest.approx(0.0, abs=1e-9)


def test_centroid_is_differentiable_with_respect_to_the_sharp_image():
    img = photo(64, 80)
    blurry = convolve(img, line_kernel(11, (0, 0), (3, 1)))
    sharp = img.clone().requires_grad_()
    c = centroid(estimate_kernel(sharp, blurry, size=11))
    c.sum().backward()
    assert torch.isfinite(sharp.grad).all() and sharp.grad.abs().sum() > 0


def test_so3_exp_is_finite_and_differentiable_at_zero():
    w = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    r = so3_exp_torch(w)
    torch.testing.assert_close(r, torch.eye(3, dtype=torch.float64))
    r[0, 1].backward()
    torch.testing.assert_close(w.grad, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
    v = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: so3_exp_torch(x), (v,))
