"""3D Gaussian Splatting: rasterizer backends (pure-torch CPU, gsplat CUDA), trainer, densification, PLY."""

from .rasterize import rasterize

__all__ = ["rasterize"]
