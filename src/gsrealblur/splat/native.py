"""The compiled CPU compositing kernel (``csrc/composite.cpp``), built and loaded by :mod:`gsrealblur.kernels`
(on first use, or once up front by ``gsrealblur build-native``).

The pure-torch composites in :mod:`gsrealblur.splat.rasterize` stay the reference and the fallback: when
the kernel cannot be built (no compiler, ``GSREALBLUR_NATIVE=0``) :func:`native_available` is False,
a warning says why once, and ``composite="auto"`` uses the torch path.
"""

from __future__ import annotations

import torch

from .. import kernels
from ..kernels import build_dir  # noqa: F401 - where the kernels are built (tests/test_extras.py names it)

EXTENSION_NAME = "gsrealblur_composite"  # csrc/composite.cpp's TORCH_LIBRARY namespace (torch.ops.<it>), a kernels.KERNELS key


def load_extension():
    """Compile (first time) and load the kernel. Raises the build error; see :func:`native_available`."""
    return kernels.load(EXTENSION_NAME)


def native_available() -> bool:
    return kernels.available(EXTENSION_NAME)


class NativeComposite(torch.autograd.Function):
    """Composite depth-sorted tile lists into images. Inputs are the flattened per-(camera, Gaussian)
    arrays: means2d (M, 2) in pixels, conics (M, 3) = (A, B, C) of the inverse 2D covariance, opacities
    (M,) (zero for culled entries), colors (M, D); ``ids`` the Gaussian index of every (tile, entry) sorted
    by tile then depth, ``starts``/``counts`` each tile's slice of ``ids``. Returns colours (C, H, W, D)
    and accumulated alpha (C, H, W). Differentiable in means2d, conics, opacities and colors."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, ids, starts, counts, cams, height, width, tile):
        ext = load_extension()
        tensors = [t.contiguous() for t in (means2d, conics, opacities, colors)]
        color, alpha, final_T, last = ext.forward(*tensors, ids, starts, counts, cams, height, width, tile)
        ctx.save_for_backward(*tensors, ids, starts, counts, final_T, last)
        ctx.dims = (cams, height, width, tile)
        return color, alpha

    @staticmethod
    def backward(ctx, grad_color, grad_alpha):
        ext = load_extension()
        *tensors, ids, starts, counts, final_T, last = ctx.saved_tensors
        g_m2d, g_conic, g_opac, g_col = ext.backward(*tensors, ids, starts, counts, *ctx.dims, final_T, last,
                                                     grad_color.contiguous(), grad_alpha.contiguous())
        return g_m2d, g_conic, g_opac, g_col, None, None, None, None, None, None, None


def main() -> int:
    """``python -m gsrealblur.splat.native``: build the project's kernels now (:func:`gsrealblur.kernels.main`)."""
    return kernels.main()


if __name__ == "__main__":
    raise SystemExit(main())
