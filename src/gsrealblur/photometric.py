"""A per-frame colour model between a render and a blurry frame: exposure and white-balance differences.

Most phone camera apps cannot lock shutter and white balance for video, so the handheld (blurry) pass and
the gimbal (sharp) pass from which the 3DGS model was trained differ in gain and colour. Motion blur
barely changes an image's low frequencies, so the two agree there up to a colour transform, which is
fitted in closed form on low-passed images and applied to the render before it is compared with the
blurry frame (BPR's appearance term and kernel estimate, ``score``'s low-frequency agreement, and
optionally the packed sharp target).

Models (``model``):
- ``none``: identity;
- ``gain_offset``: per channel ``B_c = a_c S_c + b_c`` (6 numbers: exposure and white balance);
- ``affine``: ``B = A S + b`` with a full 3x3 ``A`` (12 numbers: also cross-talk between channels).

Coefficients are a (3, 4) array ``[A | b]`` mapping a render pixel ``S`` (sRGB, [0, 1], a column) to
``A S + b``; ``gain_offset`` has a diagonal ``A``. Recorded row-major as 12 numbers (``as_list``).

The fit is iteratively reweighted least squares (Cauchy weights on the per-pixel residual norm, scale
from the median absolute residual), so pixels the transform cannot explain (occlusions, specular
highlights, a few pixels of misalignment at edges) lose their weight. Pixels clipped in either image
(any channel at or above ``clip_high``, or all at or below ``clip_low``) and pixels under ``mask`` == 0
are left out, and a small ridge pulls the coefficients towards the identity so that a flat image (no
colour variety) gives a gain near 1 rather than an arbitrary one. All images here are (H, W, 3) float
tensors in [0, 1] (sRGB as stored, not linearised).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .colour_models import COLOUR_MODELS, check_model, from_list  # noqa: F401 - the torch-free half, re-exported


def identity(device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The (3, 4) coefficients of the identity transform."""
    return torch.cat([torch.eye(3, dtype=dtype, device=device), torch.zeros(3, 1, dtype=dtype, device=device)], dim=1)


def lowpass(img: torch.Tensor, factor: int) -> torch.Tensor:
    """(H, W, C) averaged over ``factor`` x ``factor`` blocks (the trailing rows/columns dropped)."""
    if factor <= 1:
        return img
    h, w = (img.shape[0] // factor) * factor, (img.shape[1] // factor) * factor
    return F.avg_pool2d(img[:h, :w].permute(2, 0, 1)[None], factor)[0].permute(1, 2, 0)


def lowfreq_psnr(a: np.ndarray, b: np.ndarray, factor: int = 4, covered: np.ndarray | None = None) -> float:
    """PSNR (dB) of two float (H, W, C) images in [0, 1] after :func:`lowpass` (``factor`` x ``factor`` block
    means): their agreement at low frequency, where blur hardly matters. Score's ``lowfreq_psnr`` and the
    CutMix-Dynamic bank's patch check. ``covered`` (bool (H, W)): where ``a`` holds content (a render's
    coverage); only blocks covered entirely count (a render hole is not compared as black content); NaN
    when no block is."""
    from .metrics import psnr

    to = lambda x: torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))  # noqa: E731
    mask = None
    if covered is not None:
        mask = (lowpass(to(covered[..., None]), factor).numpy() >= 1.0).astype(np.float32)
    return psnr(lowpass(to(a), factor).numpy(), lowpass(to(b), factor).numpy(), mask)


def fit_colour(source: torch.Tensor, target: torch.Tensor, model: str = "gain_offset", mask: torch.Tensor | None = None, iterations: int = 6,
               ridge: float = 1e-5, clip_low: float = 0.004, clip_high: float = 0.996, min_pixels: int = 16,
               select_pixels: bool | None = None) -> torch.Tensor:
    """(3, 4) coefficients with ``target ~ A source + b`` on (H, W, 3) images of the same size (already
    low-passed by the caller); ``mask`` (H, W) > 0.5 marks usable pixels. No gradients flow through the fit.

    Returns the identity when ``model`` is ``none`` or fewer than ``min_pixels`` pixels are usable.

    No host sync on a GPU: there (``select_pixels`` False, the default off the CPU) the unusable pixels keep a
    zero weight (no data-dependent shapes), the median skips them as NaN, the solvers do not check for errors
    on the host and the identity is chosen with ``torch.where``; on the CPU (``select_pixels`` True) the usable
    pixels are selected instead: the same fit up to rounding, with the CPU's results of earlier versions."""
    check_model(model)
    device = source.device
    if model == "none":
        return identity(device, source.dtype)
    with torch.no_grad():
        x = source.detach().reshape(-1, 3).double()
        y = target.detach().reshape(-1, 3).double().to(device)
        usable = (x < clip_high).all(1) & (y < clip_high).all(1) & (x > clip_low).any(1) & (y > clip_low).any(1)
        if mask is not None:
            usable &= mask.detach().reshape(-1).to(device) > 0.5
        if select_pixels if select_pixels is not None else device.type == "cpu":
            x, y = x[usable], y[usable]
            if len(x) < min_pixels:
                return identity(device, source.dtype)
            in_fit = None
        else:
            in_fit = usable.to(x.dtype)
        ones = torch.ones(len(x), 1, dtype=x.dtype, device=device)
        weights = torch.ones(len(x), dtype=x.dtype, device=device) if in_fit is None else in_fit

        def solve(lhs: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
            return torch.linalg.solve_ex(lhs, rhs, check_errors=False).result

        coeffs = identity(device, torch.float64)
        for _ in range(max(1, iterations)):
            n = weights.sum()
            if model == "gain_offset":
                for c in range(3):
                    design = torch.cat([x[:, c:c + 1], ones], dim=1)  # (N, 2)
                    lhs = design.T @ (design * weights[:, None]) + ridge * n * torch.eye(2, dtype=x.dtype, device=device)
                    rhs = design.T @ (weights * y[:, c]) + ridge * n * torch.tensor([1.0, 0.0], dtype=x.dtype, device=device)
                    gain, offset = solve(lhs, rhs)
                    coeffs[c] = 0.0
                    coeffs[c, c], coeffs[c, 3] = gain, offset
            else:
                design = torch.cat([x, ones], dim=1)  # (N, 4)
                lhs = design.T @ (design * weights[:, None]) + ridge * n * torch.eye(4, dtype=x.dtype, device=device)
                rhs = design.T @ (y * weights[:, None]) + ridge * n * identity(device, torch.float64).T  # (4, 3)
                coeffs = solve(lhs, rhs).T
            residual = (apply_colour(x, coeffs, clamp=False) - y).norm(dim=1)
            median = residual.median() if in_fit is None else torch.where(usable, residual, float("nan")).nanmedian()
            scale = (1.4826 * median).clamp(min=1e-4) * 2.385  # Cauchy's 95%-efficiency constant
            weights = 1.0 / (1.0 + (residual / scale) ** 2)
            if in_fit is not None:
                weights = weights * in_fit
        if in_fit is not None:
            coeffs = torch.where(usable.sum() >= min_pixels, coeffs, identity(device, torch.float64))
        return coeffs.to(source.dtype)


def apply_colour(img: torch.Tensor, coeffs: torch.Tensor, clamp: bool = True) -> torch.Tensor:
    """``A img + b`` per pixel of an (..., 3) image; clamped to [0, 1] unless ``clamp`` is False
    (gradients flow to ``img``)."""
    coeffs = coeffs.to(device=img.device, dtype=img.dtype)
    out = img @ coeffs[:, :3].T + coeffs[:, 3]
    return out.clamp(0.0, 1.0) if clamp else out


def fit_lowpassed(render: torch.Tensor, blurry: torch.Tensor, model: str, factor: int, alpha: torch.Tensor | None = None,
                  min_side: int = 16) -> torch.Tensor:
    """Coefficients mapping ``render`` onto ``blurry`` (both (H, W, 3) at the same resolution), fitted on
    both averaged over ``factor`` x ``factor`` blocks (fewer when that would leave under ``min_side``
    pixels on a side); ``alpha`` (H, W): render coverage, pixels averaging under 0.5 are left out."""
    if model == "none":
        return identity(render.device, render.dtype)
    factor = max(1, min(int(factor), min(render.shape[0], render.shape[1]) // min_side))
    mask = lowpass(alpha[..., None], factor)[..., 0] if alpha is not None else None
    h = min(render.shape[0], blurry.shape[0])
    w = min(render.shape[1], blurry.shape[1])
    return fit_colour(lowpass(render[:h, :w], factor), lowpass(blurry[:h, :w].to(render.device), factor), model,
                      None if mask is None else mask[: h // factor, : w // factor])


def as_list(coeffs: torch.Tensor | np.ndarray) -> list[float]:
    """Row-major 12 numbers ``[a11 a12 a13 b1 a21 ... b3]`` (for tables)."""
    arr = coeffs.detach().cpu().numpy() if isinstance(coeffs, torch.Tensor) else np.asarray(coeffs)
    return [float(v) for v in arr.reshape(12)]


def gains(coeffs: torch.Tensor | np.ndarray) -> np.ndarray:
    """The diagonal of ``A`` (per-channel gain) as a numpy array."""
    arr = coeffs.detach().cpu().numpy() if isinstance(coeffs, torch.Tensor) else np.asarray(coeffs)
    return np.diag(arr[:, :3]).copy()


def srgb_to_linear_torch(x: torch.Tensor) -> torch.Tensor:
    """sRGB [0, 1] to linear RGB (IEC 61966-2-1), differentiable (``io.srgb_to_linear`` for arrays)."""
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.04045, x / 12.92, ((x.clamp(min=0.04045) + 0.055) / 1.055) ** 2.4)


def linear_to_srgb_torch(x: torch.Tensor) -> torch.Tensor:
    """Linear RGB to sRGB [0, 1], differentiable (finite gradients at 0; ``io.linear_to_srgb`` for arrays)."""
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.clamp(min=0.0031308) ** (1.0 / 2.4) - 0.055)
