"""Image metrics at the bottom of the package: full-reference (PSNR, SSIM, the RealBlur protocol) and
no-reference scorers (PIQE, pyiqa's MUSIQ & co.). Used by curate (score), deblur (train, evaluate) and benches.

Images are float (H, W, 3) sRGB in [0, 1]. numpy / OpenCV / scikit-image / SciPy only: torch is imported
inside a pyiqa scorer, never at import time.

Full reference. Protocol ``realblur`` (also used by RSBlur and BSD): scale the output's intensity to the
ground truth (least squares, one factor), align it to the ground truth with ECC (homography, 100
iterations, Gaussian filter 5, on grey images), warp it and a validity mask into the ground-truth frame,
then PSNR over the valid area and the Gaussian-weighted SSIM (sigma 1.5) averaged over the valid area away
from the border. Protocol ``plain``: PSNR and Gaussian-weighted SSIM over the whole image, no alignment.

No reference, of the rendered sharp images: MUSIQ (pyiqa, local KonIQ weights; the paper's 0-100 scale,
higher is better) or the weights-free PIQE (0-100, lower is better). Every score carries the name of the
scorer that produced it. LPIPS (the ``lpips`` package, AlexNet) for the evaluation, from local weights.

Learned weights are only ever read from a local *state-dict* file with ``torch.load(weights_only=True)``
(:func:`load_state_dict_file`): the network is built by its library without pretrained weights (which
would be downloaded) and the file's tensors are loaded into it. A full pickle (an ultralytics ``.pt``, a
whole saved model) is refused with a message naming the file and the one-time conversion (docs/extras.md,
"Checkpoints (optional extras)").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage
from skimage.metrics import structural_similarity

SSIM_SIGMA = 1.5
SSIM_RADIUS = int(3.5 * SSIM_SIGMA + 0.5)  # skimage's Gaussian window (truncate 3.5): 11 x 11


def psnr(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None) -> float:
    err = (reference.astype(np.float64) - test.astype(np.float64)) ** 2
    if mask is None:
        mse = err.mean()
    else:
        m = np.broadcast_to(mask, err.shape)
        mse = err[m > 0].mean() if (m > 0).any() else float("nan")
    return float("inf") if mse == 0 else float(10 * math.log10(1.0 / mse))


def ssim(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Gaussian-weighted SSIM (sigma 1.5, population covariance); with ``mask``, the SSIM map is averaged
    over masked pixels at least one window radius from the border."""
    _, smap = structural_similarity(reference, test, channel_axis=2, gaussian_weights=True, sigma=SSIM_SIGMA,
                                    use_sample_covariance=False, data_range=1.0, full=True)
    if mask is None:
        return float(smap.mean())
    r = SSIM_RADIUS
    m = np.broadcast_to(mask, smap.shape)[r:-r, r:-r]
    if not (m > 0).any():
        return float("nan")  # nothing to average over (as psnr)
    s = (smap * np.broadcast_to(mask, smap.shape))[r:-r, r:-r]
    per_channel = s.sum(axis=(0, 1)) / np.maximum(m.sum(axis=(0, 1)), 1e-12)
    return float(per_channel.mean())


def align_realblur(output: np.ndarray, reference: np.ndarray, iterations: int = 100, gauss_filter: int = 5,
                   coverage: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Intensity-scale ``output`` to ``reference``, then ECC-homography-align it.

    Returns (aligned output, reference, validity mask (H, W, 1), homography, aligned). If ECC fails (OpenCV
    raises: no convergence, a degenerate image) the identity is used, the mask is the whole image and
    ``aligned`` is False: the caller records it (``evaluate``'s ``aligned`` column). ``coverage`` (bool (H, W)):
    the pixels of ``reference`` that hold a target; the scale and the ECC fit use only those."""
    z = output.astype(np.float32)
    x = reference.astype(np.float32)
    c = np.ones(x.shape[:2], np.float32) if coverage is None else coverage.astype(np.float32)
    zs = z * float(np.sum(x * z * c[..., None]) / max(np.sum(z * z * c[..., None]), 1e-12))
    warp = np.eye(3, dtype=np.float32)
    grey = lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)  # noqa: E731
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, 0)
    try:
        ecc_mask = None if coverage is None else coverage.astype(np.uint8)
        _, warp = cv2.findTransformECC(grey(x), grey(np.clip(zs, 0, 1)), warp, cv2.MOTION_HOMOGRAPHY, criteria, ecc_mask, gauss_filter)
        aligned = bool(np.isfinite(warp).all())
    except cv2.error:
        aligned = False
    if not aligned:
        warp = np.eye(3, dtype=np.float32)
    h, w = x.shape[:2]
    flags = cv2.WARP_INVERSE_MAP
    zr = cv2.warpPerspective(zs, warp, (w, h), flags=cv2.INTER_CUBIC + flags, borderMode=cv2.BORDER_REFLECT)
    valid = cv2.warpPerspective(np.ones((h, w), np.float32), warp, (w, h), flags=cv2.INTER_NEAREST + flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mask = valid[..., None]
    return np.clip(zr, 0, 1) * mask, x * mask, mask, warp, aligned


def full_reference(output: np.ndarray, reference: np.ndarray, protocol: str = "realblur", coverage: np.ndarray | None = None) -> dict[str, float]:
    """PSNR and SSIM of ``output`` against ``reference`` under ``protocol`` (realblur | plain), and whether the
    realblur alignment succeeded (``aligned``: False when its ECC fit failed and the image was scored
    unaligned; always True under plain).

    ``coverage``: bool (H, W), where ``reference`` holds a target (a render's covered pixels); both metrics are
    then averaged over those pixels only (SSIM over the pixels whose whole 11 x 11 window is covered), and the
    realblur intensity scale is fitted on them; the ECC fit takes them as its input-image mask (OpenCV masks the
    image being warped, the output here: with the near-identity warps of a pair, the same pixels up to the
    warp)."""
    if output.shape != reference.shape:
        raise ValueError(f"output {output.shape} and reference {reference.shape} differ in size")
    if coverage is not None and coverage.shape != reference.shape[:2]:
        raise ValueError(f"coverage {coverage.shape} and reference {reference.shape[:2]} differ in size")
    cover = ssim_cover = None
    if coverage is not None:
        cover = coverage.astype(np.float32)[..., None]
        window = np.ones((2 * SSIM_RADIUS + 1,) * 2, bool)
        ssim_cover = ndimage.binary_erosion(coverage, structure=window, border_value=1).astype(np.float32)[..., None]
    if protocol == "plain":
        return {"psnr": psnr(reference, output, cover), "ssim": ssim(reference, output, ssim_cover), "aligned": True}
    if protocol != "realblur":
        raise ValueError(f"protocol must be realblur or plain, not {protocol!r}")
    zr, xr, mask, _, aligned = align_realblur(output, reference, coverage=coverage)
    if cover is not None:
        return {"psnr": psnr(xr, zr, mask * cover), "ssim": ssim(xr, zr, mask * ssim_cover), "aligned": aligned}
    return {"psnr": psnr(xr, zr, mask), "ssim": ssim(xr, zr, mask), "aligned": aligned}


# No-reference scorers.

PIQE_BLOCK = 16
PIQE_ACTIVITY = 0.1  # MSCN block variance above which a block is spatially active
PIQE_EDGE_STD = 0.1  # an edge segment flatter than this marks a noticeable artifact
PIQE_SEGMENT = 6


def _mscn(grey255: np.ndarray) -> np.ndarray:
    """Mean-subtracted contrast-normalised coefficients with a 7x7 Gaussian window (sigma 7/6)."""
    blur = lambda x: ndimage.gaussian_filter(x, 7 / 6, truncate=3 / (7 / 6), mode="nearest")  # noqa: E731  7x7 support
    mu = blur(grey255)
    sigma = np.sqrt(np.abs(blur(grey255 * grey255) - mu * mu))
    return (grey255 - mu) / (sigma + 1.0)


def piqe(image: np.ndarray) -> float:
    """PIQE (Venkatanath et al., NCC 2015; the algorithm of MATLAB's ``piqe``): 0 (best) to 100 (worst).

    The luma (BT.601) is scaled to 0-255 by its maximum, turned into MSCN coefficients and cut into
    16x16 blocks (the image is cropped to whole blocks). Among spatially active blocks (MSCN variance >
    0.1), a block with a flat edge segment (6 px, std < 0.1) counts as a noticeable artifact with weight
    1 - variance, a block whose centre/surround deviation ratio betrays noise counts with weight
    variance; the score is 100 (sum + 1) / (active + 1).
    """
    img = np.asarray(image, dtype=np.float64)
    grey = img if img.ndim == 2 else 0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]
    h, w = (grey.shape[0] // PIQE_BLOCK) * PIQE_BLOCK, (grey.shape[1] // PIQE_BLOCK) * PIQE_BLOCK
    if h == 0 or w == 0:
        raise ValueError(f"PIQE needs an image of at least {PIQE_BLOCK}x{PIQE_BLOCK} pixels, got {grey.shape[1]}x{grey.shape[0]}")
    peak = grey.max()
    grey255 = np.round(255.0 * grey / peak) if peak > 0 else np.zeros_like(grey)
    mscn = _mscn(grey255)[:h, :w]
    blocks = mscn.reshape(h // PIQE_BLOCK, PIQE_BLOCK, w // PIQE_BLOCK, PIQE_BLOCK).transpose(0, 2, 1, 3).reshape(-1, PIQE_BLOCK, PIQE_BLOCK)
    var = blocks.reshape(len(blocks), -1).var(axis=1, ddof=1)
    active = var > PIQE_ACTIVITY
    if not active.any():
        return 100.0  # nothing to judge: (0 + 1) / (0 + 1), the worst score, as MATLAB returns
    b, v = blocks[active], var[active]
    # noticeable distortion: any 6-px segment of any of the 4 edges with std below the threshold
    edges = np.stack([b[:, 0, :], b[:, -1, :], b[:, :, 0], b[:, :, -1]], axis=1)  # (B, 4, 16)
    windows = np.lib.stride_tricks.sliding_window_view(edges, PIQE_SEGMENT, axis=-1)  # (B, 4, 11, 6)
    impaired = (windows.std(axis=-1, ddof=1) < PIQE_EDGE_STD).any(axis=(1, 2))
    # noise: the two centre columns against the rest of the block
    c1 = PIQE_BLOCK // 2 - 1
    centre = b[:, :, c1 : c1 + 2].reshape(len(b), -1)
    surround = np.concatenate([b[:, :, :c1], b[:, :, c1 + 2 :]], axis=2).reshape(len(b), -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.nan_to_num(centre.std(axis=1, ddof=1) / surround.std(axis=1, ddof=1))
        sigma = np.sqrt(v)
        beta = np.abs(sigma - ratio) / np.maximum(sigma, ratio)
    noisy = sigma > 2 * beta
    dist = (impaired * (1 - v)).sum() + (noisy * v).sum()
    return float(100.0 * (dist + 1.0) / (active.sum() + 1.0))


@dataclass
class Scorer:
    """A no-reference scorer: ``name``, whether higher is better, and ``score(image) -> float``."""

    name: str
    higher_is_better: bool

    def score(self, image: np.ndarray) -> float:  # pragma: no cover - overridden
        raise NotImplementedError


class PiqeScorer(Scorer):
    def __init__(self):
        super().__init__("piqe", higher_is_better=False)

    def score(self, image: np.ndarray) -> float:
        return piqe(image)


def import_pyiqa(purpose: str):
    """pyiqa, or an ImportError saying how to install it for ``purpose``."""
    try:
        import pyiqa
    except ImportError as exc:
        raise ImportError(f"{purpose} needs pyiqa: pip install -e '.[iqa]'") from exc
    return pyiqa


MUSIQ_CONVERT = ("on a machine with internet: python -c \"import pyiqa, torch; "
                 "torch.save(pyiqa.create_metric('musiq', device='cpu').net.state_dict(), 'models/musiq_koniq.pth')\"")
LPIPS_CONVERT = ("on a machine with internet: python -c \"import lpips, torch; "
                 "torch.save(lpips.LPIPS(net='alex', verbose=False).state_dict(), 'models/lpips_alex.pth')\"")
STATE_DICT_WRAPPERS = ("params", "state_dict")  # BasicSR/pyiqa and Lightning-style files keep the tensors under one key


def load_state_dict_file(path: str | Path, key: str, convert: str) -> dict:
    """The tensors of the local weights file ``path`` (config key ``key``), read with
    ``torch.load(weights_only=True)``: a state dict (name -> tensor), possibly under ``params`` or
    ``state_dict``; a DataParallel ``module.`` prefix is dropped.

    Anything that needs full unpickling is refused (unpickling runs whatever code the file names): the
    ValueError names the file and the key and says how to make the plain file once (``convert``)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{key}: weights file {path} not found (weights are never downloaded): make it once, {convert}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises UnpicklingError, RuntimeError, EOFError, ... for a file it refuses
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"{key}: {path} is not a plain state-dict file and is not unpickled: torch.load(weights_only=True) "
                         f"refuses it ({reason}). A full pickle (an ultralytics .pt, a whole saved model) runs code when loaded; "
                         f"convert it once where you trust it, {convert} (docs/extras.md)") from exc
    for wrapper in STATE_DICT_WRAPPERS:
        if isinstance(state, dict) and isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{key}: {path} holds no state dict (a mapping of parameter names to tensors); make it once, {convert}")
    return {k.removeprefix("module."): v for k, v in state.items()}


def load_weights_into(module, path: str | Path, key: str, convert: str, architecture: str) -> None:
    """Load the state-dict file ``path`` into ``module`` (every parameter and buffer, strictly), or a
    ValueError naming the file, the key, what does not fit ``architecture`` and how to make the right file."""
    state = load_state_dict_file(path, key, convert)
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        detail = " ".join(str(exc).split())
        raise ValueError(f"{key}: {path} does not fit {architecture} ({detail[:400]}{'...' if len(detail) > 400 else ''}); "
                         f"make the file from that model once, {convert}") from exc


class PyiqaScorer(Scorer):
    """A pyiqa no-reference metric (``musiq``: the KonIQ MUSIQ, 0-100, higher is better) with its weights
    from a local state-dict file only.

    The network is built with ``pretrained=False`` (pyiqa would otherwise download its checkpoint, and its
    own loader fully unpickles it); the file is loaded into it by
    :func:`load_weights_into`. ``key`` names the config key in messages."""

    def __init__(self, metric: str, weights: str | Path, device: str = "cpu", key: str = "score.weights"):
        weights = Path(weights)
        if not weights.is_file():
            how = MUSIQ_CONVERT if metric == "musiq" else "see docs/extras.md"
            raise FileNotFoundError(f"{key}: {metric} weights {weights} not found; make the local state-dict file once ({how}), or set the scorer to piqe")
        pyiqa = import_pyiqa(f"scoring with {metric} (or set the scorer to piqe)")
        import torch

        self._torch = torch
        self.model = pyiqa.create_metric(metric, device=device, as_loss=False, pretrained=False)
        load_weights_into(self.model.net, weights, key, MUSIQ_CONVERT if metric == "musiq" else f"from pyiqa's {metric} checkpoint",
                          f"pyiqa's {metric} network")
        self.model.net.eval()
        super().__init__(metric, higher_is_better=bool(not self.model.lower_better))

    def score(self, image: np.ndarray) -> float:
        x = self._torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).permute(2, 0, 1)[None]
        with self._torch.no_grad():
            return float(self.model(x).reshape(-1)[0])


class Lpips:
    """LPIPS (Zhang et al. 2018, v0.1, AlexNet trunk) through the ``lpips`` package, from one local
    state-dict file holding the trunk *and* the linear layers (config ``evaluate.lpips_weights``).

    The network is built with a random trunk and random linear layers (``pnet_rand=True``,
    ``pretrained=False``): nothing is downloaded (torchvision would fetch ImageNet AlexNet weights) and
    nothing is unpickled; then every tensor comes from the file. A file with only the linear layers (the
    one inside the lpips wheel, pyiqa's ``LPIPS_v0.1_alex``) is refused: it needs the ImageNet trunk too
    (:data:`LPIPS_CONVERT` makes the full file once). Images are float (H, W, 3) in [0, 1]."""

    KEY = "evaluate.lpips_weights"

    def __init__(self, weights: str | Path, device="cpu"):
        if not Path(weights).is_file():
            raise FileNotFoundError(f"LPIPS weights {weights} not found ({self.KEY}): make the file once, {LPIPS_CONVERT}")
        try:
            import lpips
        except ImportError as exc:
            raise ImportError(f"LPIPS ({self.KEY}) needs the lpips package: pip install -e '.[iqa]'") from exc
        import warnings

        import torch

        self._torch = torch
        with warnings.catch_warnings():  # lpips passes torchvision's deprecated pretrained=False; it means weights=None
            warnings.filterwarnings("ignore", category=UserWarning, module=r"torchvision\.")
            net = lpips.LPIPS(net="alex", version="0.1", pretrained=False, pnet_rand=True, verbose=False)
        load_weights_into(net, weights, self.KEY, LPIPS_CONVERT, "lpips' AlexNet LPIPS v0.1 (trunk and linear layers)")
        self.net = net.eval().to(device)
        self.device = device

    def __call__(self, a: np.ndarray, b: np.ndarray) -> float:
        """LPIPS distance of two images (0 for identical ones)."""
        torch = self._torch
        t = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1), dtype=np.float32))[None].to(self.device)  # noqa: E731
        with torch.no_grad():
            return float(self.net(t(a), t(b), normalize=True).reshape(-1)[0])


def make_scorer(kind: str, weights: str | None, key: str = "score.weights") -> Scorer:
    """``kind``: musiq (needs ``weights``, a local state-dict file), piqe, or auto (musiq when weights are
    configured, else piqe). ``key``: the config key of ``weights``, for messages."""
    if kind == "auto":
        kind = "musiq" if weights else "piqe"
    if kind == "piqe":
        return PiqeScorer()
    if not weights:
        section = key.split(".")[0]
        kind_key = "evaluate.noref_scorer" if section == "evaluate" else f"{section}.scorer"
        raise ValueError(f"{kind_key} is {kind!r} but {key} is not set: give the local checkpoint path or use piqe")
    return PyiqaScorer(kind, weights, key=key)
