"""The frozen 3DGS scene BPR and the render stage draw: trained Gaussians (no gradients) on a device, the
PINHOLE camera they were trained with, and the culling BPR renders through (``FrozenScene.visible_from``, exact at
the pose it is made for).
Poses are world-to-camera 4x4 view matrices (``geometry.lie.viewmat``); renders are sRGB (H, W, 3) in [0, 1]."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from ..splat.gaussians import activated
from ..splat.ply import load_ply
from ..splat.rasterize import rasterize, visible_mask


@dataclass
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def K(self, scale: float = 1.0, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.tensor([[self.fx * scale, 0, self.cx * scale], [0, self.fy * scale, self.cy * scale], [0, 0, 1.0]], dtype=torch.float32, device=device)

    def size(self, scale: float = 1.0) -> tuple[int, int]:
        return max(1, int(round(self.width * scale))), max(1, int(round(self.height * scale)))


class FrozenScene:
    """Trained Gaussians (no gradients) on ``device`` and the PINHOLE camera they were trained with.

    ``backend`` is the rasterizer actually used (``torch`` or ``gsplat``: see ``tensors.pick_backend``)."""

    def __init__(self, ply: str | Path, camera: Camera, backend: str = "torch", device: torch.device | str = "cpu"):
        raw = load_ply(ply)
        self.sh_degree = int(round((raw["shN"].shape[1] + 1) ** 0.5)) - 1
        self.device = torch.device(device)
        self.params = {k: v.to(self.device) for k, v in activated(raw).items()}
        self.camera = camera
        self.backend = backend

    def visible_from(self, viewmat: torch.Tensor, margin: float = 0.25) -> "FrozenScene":
        """A view of this scene restricted to the Gaussians whose splat reaches into the image of pose
        ``viewmat`` enlarged by ``margin`` x its size on each side (``splat.rasterize.visible_mask``: the
        renderer's own footprint, so a large Gaussian near the camera whose centre lies outside the view is
        kept). At ``viewmat`` it renders exactly what the whole scene renders (the render stage draws the
        whole scene); the margin keeps that true for the small moves of a refinement."""
        cam, p = self.camera, self.params
        keep = visible_mask(p["means"], p["quats"], p["scales"], p["opacities"], viewmat.to(self.device), cam.K(1.0, self.device),
                            cam.width, cam.height, margin)
        sub = object.__new__(FrozenScene)
        sub.sh_degree, sub.camera, sub.backend, sub.device = self.sh_degree, self.camera, self.backend, self.device
        sub.params = {k: val[keep] for k, val in p.items()}
        return sub

    def render(self, viewmat: torch.Tensor, scale: float = 1.0, size: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """sRGB render (H, W, 3) and coverage alpha (H, W) of the camera with intrinsics scaled by ``scale``.

        ``size`` (w, h) defaults to the scaled image size. Scaling K by s maps full-resolution pixel edges
        onto the scaled grid's edges, which is exactly the grid of an s = 1/n area downsampling."""
        colors, alphas = self.render_many(viewmat[None], scale, size)
        return colors[0], alphas[0]

    def render_many(self, viewmats: torch.Tensor, scale: float = 1.0, size: tuple[int, int] | None = None,
                    Ks: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`render` of C poses (C, 4, 4) in one rasterizer call: renders (C, H, W, 3), alphas (C, H, W).
        ``Ks`` (C, 3, 3): each camera's own intrinsics (e.g. a band of rows: cy moved), instead of ``scale``'s."""
        colors, alphas, _ = self._rasterize(viewmats, scale, size, "RGB", Ks)
        return colors, alphas

    def render_many_with_depth(self, viewmats: torch.Tensor, scale: float = 1.0, size: tuple[int, int] | None = None,
                               Ks: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`render_many` plus the expected depth (C, H, W) along each pixel's ray (camera z, scene units;
        meaningless where alpha is near 0)."""
        return self._rasterize(viewmats, scale, size, "RGB+ED", Ks)

    def _rasterize(self, viewmats: torch.Tensor, scale: float, size: tuple[int, int] | None, mode: str, Ks: torch.Tensor | None = None):
        w, h = size if size is not None else self.camera.size(scale)
        p = self.params
        K = Ks.to(self.device).contiguous() if Ks is not None else self.camera.K(scale, self.device)[None].expand(len(viewmats), 3, 3).contiguous()
        out, alphas, _ = rasterize(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"], viewmats.to(self.device), K, w, h,
                                   sh_degree=self.sh_degree, backend=self.backend, render_mode=mode)
        depth = out[..., 3] if mode == "RGB+ED" else None
        return out[..., :3].clamp(0, 1), alphas[..., 0], depth
