"""The compiled CPU compositing kernel (``csrc/composite.cpp``), built on first use with
``torch.utils.cpp_extension`` (g++ and ninja) and cached under ``$GSREALBLUR_BUILD_DIR`` (default
``~/.cache/gsrealblur/torch_extensions``). ``make demo`` builds it once up front
(``python -m gsrealblur.splat.native``).

The pure-torch composites in :mod:`gsrealblur.splat.rasterize` stay the reference and the fallback: when
the kernel cannot be built (no compiler, ``GSREALBLUR_NATIVE=0``) :func:`native_available` is False,
a warning says why once, and ``composite="auto"`` uses the torch path.
"""

from __future__ import annotations

import logging
import os
import sys
from functools import lru_cache
from pathlib import Path

import torch

log = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name("csrc") / "composite.cpp"
EXTENSION_NAME = "gsrealblur_composite"  # also the operator namespace of csrc/composite.cpp's TORCH_LIBRARY (torch.ops.<it>)


def build_dir() -> Path:
    """Where the kernel is compiled: one folder per Python environment and torch build.

    torch's build rules name the environment's include paths, so two checkouts (two virtual environments)
    sharing one folder would rebuild the kernel for each other on every switch."""
    import hashlib

    base = os.environ.get("GSREALBLUR_BUILD_DIR") or Path.home() / ".cache" / "gsrealblur" / "torch_extensions"
    env = hashlib.sha256(f"{sys.prefix}|{Path(torch.__file__).parent}".encode()).hexdigest()[:8]
    path = Path(base) / f"py{sys.version_info.major}{sys.version_info.minor}_torch{torch.__version__.split('+')[0]}_{env}"
    path.mkdir(parents=True, exist_ok=True)
    return path


@lru_cache(maxsize=1)
def load_extension():
    """Compile (first time) and import the kernel. Raises the build error; see :func:`native_available`."""
    from torch.utils import cpp_extension

    try:  # the pip ninja wheel: make its binary visible to torch's build even when .venv/bin is not on PATH
        import ninja

        os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + os.environ.get("PATH", "")
    except ImportError:
        pass
    # a torch operator library, not a Python module (no pybind11: see the kernel's header): loaded into torch.ops
    cpp_extension.load(name=EXTENSION_NAME, sources=[str(SOURCE)], extra_cflags=["-O3"], build_directory=str(build_dir()),
                       is_python_module=False, verbose=False)
    return getattr(torch.ops, EXTENSION_NAME)


@lru_cache(maxsize=1)
def native_available() -> bool:
    if os.environ.get("GSREALBLUR_NATIVE", "1") == "0":
        return False
    try:
        load_extension()
        return True
    except Exception as exc:  # noqa: BLE001 - any build failure means "use the torch path"
        log.warning("native CPU compositing kernel unavailable (%s: %s); using the pure-torch rasterizer",
                    type(exc).__name__, str(exc).strip().splitlines()[-1] if str(exc).strip() else "")
        return False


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
    """``python -m gsrealblur.splat.native``: build the kernel now (``make demo`` does this once)."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        load_extension()
    except Exception as exc:  # noqa: BLE001
        print(f"warning: could not build the native CPU rasterizer kernel ({exc}); the pure-torch path will be used", file=sys.stderr)
        return 0
    print(f"native CPU rasterizer kernel ready in {build_dir()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
