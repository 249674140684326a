"""Image-space motion blur of real photos (capture.image_blur): kernels of the asked length centred on their
centroid, and the blur of a photo is the kernel's correlation in linear light (a lone bright pixel spreads into
the kernel, the photo's content does not move)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import bundled_photo
from gsrealblur.capture.image_blur import blur_photo, kernel_centroid, motion_kernel
from gsrealblur.io import srgb_to_linear


@pytest.mark.parametrize("length", [3.0, 12.0, 30.0])
def test_a_kernel_sums_to_one_is_as_long_as_asked_and_centred_on_its_centroid(length):
    rng = np.random.default_rng(4)
    for _ in range(5):
        kernel = motion_kernel(length, rng)
        assert kernel.shape[0] == kernel.shape[1] and kernel.shape[0] % 2 == 1 and (kernel >= 0).all()
        assert kernel.sum() == pytest.approx(1.0, abs=1e-5)
        assert np.abs(kernel_centroid(kernel)).max() < 1e-3
        # the support's extent: between the chord of an arc this long and its length (a smooth curve, not a knot)
        ys, xs = np.nonzero(kernel > 1e-4)
        extent = np.hypot(xs.max() - xs.min(), ys.max() - ys.min())
        assert 0.3 * length - 2 <= extent <= length + 3, (length, extent)


def test_a_lone_bright_pixel_spreads_into_the_kernel_and_a_photo_keeps_its_place():
    rng = np.random.default_rng(0)
    kernel = motion_kernel(9.0, rng)
    k = kernel.shape[0] // 2
    point = np.zeros((41, 41, 3), np.uint8)
    point[20, 20] = 255
    spread = srgb_to_linear(blur_photo(point, kernel, rng, shot_noise=0.0, read_noise=0.0).astype(np.float32) / 255.0)[..., 0]
    # filter2D correlates: the output around the pixel is the kernel turned by 180 degrees
    window = spread[20 - k:20 + k + 1, 20 - k:20 + k + 1]
    assert np.abs(window - kernel[::-1, ::-1]).max() < 0.01
    assert window.sum() == pytest.approx(1.0, abs=0.02)
    photo = (bundled_photo(size=(160, 120)) * 255).round().astype(np.uint8)
    blurred = blur_photo(photo, motion_kernel(12.0, rng), rng)
    assert blurred.shape == photo.shape and blurred.dtype == np.uint8
    # centred kernel: the blurred photo's content sits where the photo's does. The cross-correlation of the two is the
    # photo's autocorrelation (symmetric) spread by the kernel, so its centroid around the peak is the kernel's: ~0
    import cv2

    grey = lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float64)  # noqa: E731
    a, b = (g - g.mean() for g in (grey(photo), grey(blurred)))
    xcorr = np.fft.fftshift(np.real(np.fft.ifft2(np.fft.fft2(a).conj() * np.fft.fft2(b))))
    cy, cx = xcorr.shape[0] // 2, xcorr.shape[1] // 2
    window = np.clip(xcorr[cy - 12:cy + 13, cx - 12:cx + 13], 0, None)
    ys, xs = np.mgrid[-12:13, -12:13]
    shift = np.array([(window * xs).sum(), (window * ys).sum()]) / window.sum()
    assert np.abs(shift).max() < 0.3, shift
    clean = blur_photo(photo, motion_kernel(12.0, rng), rng, shot_noise=0.0, read_noise=0.0)
    assert cv2.Laplacian(grey(clean), cv2.CV_64F).var() < 0.3 * cv2.Laplacian(grey(photo), cv2.CV_64F).var()
