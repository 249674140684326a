"""The project's compiled CPU kernels: C++ torch operator libraries beside the modules that use them, built on first
use with ``torch.utils.cpp_extension`` (g++ and ninja) and cached under ``$GSREALBLUR_BUILD_DIR`` (default
``~/.cache/gsrealblur/torch_extensions``, one folder per kernel). ``gsrealblur build-native`` builds them all once
(``make install`` runs it).

Each kernel has a pure-torch twin that stays the reference and the fallback: when a kernel cannot be built (no
compiler) or ``GSREALBLUR_NATIVE=0``, :func:`available` is False, a warning says why once, and the caller takes its
torch path.

- ``gsrealblur_composite`` (``splat/csrc/composite.cpp``): the CPU rasterizer's compositing, forward and backward.
- ``gsrealblur_raycast`` (``capture/csrc/raycast.cpp``): the demo scene's ray caster, the same bits as its torch path.
"""

from __future__ import annotations

import logging
import os
import sys
from functools import lru_cache
from pathlib import Path

import torch

log = logging.getLogger(__name__)
PACKAGE = Path(__file__).resolve().parent
# name (also its TORCH_LIBRARY namespace: torch.ops.<name>) -> (source under the package, extra compiler flags)
KERNELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "gsrealblur_composite": ("splat/csrc/composite.cpp", ("-O3",)),
    # no fused multiply-add: the kernel must round like its torch twin, operation for operation
    "gsrealblur_raycast": ("capture/csrc/raycast.cpp", ("-O3", "-ffp-contract=off")),
}


def build_dir() -> Path:
    """Where the kernels are compiled: one folder per Python environment and torch build (a subfolder per kernel).

    torch's build rules name the environment's include paths, so two checkouts (two virtual environments)
    sharing one folder would rebuild the kernels for each other on every switch."""
    import hashlib

    base = os.environ.get("GSREALBLUR_BUILD_DIR") or Path.home() / ".cache" / "gsrealblur" / "torch_extensions"
    env = hashlib.sha256(f"{sys.prefix}|{Path(torch.__file__).parent}".encode()).hexdigest()[:8]
    path = Path(base) / f"py{sys.version_info.major}{sys.version_info.minor}_torch{torch.__version__.split('+')[0]}_{env}"
    path.mkdir(parents=True, exist_ok=True)
    return path


@lru_cache(maxsize=None)
def load(name: str):
    """Compile (first time) and load kernel ``name``; returns its ``torch.ops`` namespace. Raises the build error
    (see :func:`available`)."""
    from torch.utils import cpp_extension

    source, flags = KERNELS[name]
    try:  # the pip ninja wheel: make its binary visible to torch's build even when .venv/bin is not on PATH
        import ninja

        os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + os.environ.get("PATH", "")
    except ImportError:
        pass
    folder = build_dir() / name  # each kernel its own build.ninja
    folder.mkdir(exist_ok=True)
    # a torch operator library, not a Python module (no pybind11): loaded into torch.ops
    cpp_extension.load(name=name, sources=[str(PACKAGE / source)], extra_cflags=list(flags), build_directory=str(folder),
                       extra_include_paths=[str(PACKAGE / "csrc")], is_python_module=False, verbose=False)  # csrc/parallel.h
    return getattr(torch.ops, name)


@lru_cache(maxsize=None)
def available(name: str) -> bool:
    """Whether kernel ``name`` is built and loaded (building it now if needed); False with ``GSREALBLUR_NATIVE=0``
    or when the build fails (logged once, with the reason)."""
    if os.environ.get("GSREALBLUR_NATIVE", "1") == "0":
        return False
    try:
        load(name)
        return True
    except Exception as exc:  # noqa: BLE001 - any build failure means "use the torch path"
        log.warning("native CPU kernel %s unavailable (%s: %s); using its pure-torch twin", name, type(exc).__name__,
                    str(exc).strip().splitlines()[-1] if str(exc).strip() else "")
        return False


def main() -> int:
    """``gsrealblur build-native``: build every kernel now (``make install`` does this once), each in its own process
    at the same time (g++ compiles one source on one core). A kernel that does not build is a warning: its torch twin
    is used."""
    import subprocess

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    builds = {name: subprocess.Popen([sys.executable, "-c", f"from gsrealblur.kernels import load; load({name!r})"],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for name in KERNELS}
    for name, proc in builds.items():
        out, _ = proc.communicate()
        if proc.returncode != 0:
            reason = (out.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
            print(f"warning: could not build the native CPU kernel {name} ({reason}); its pure-torch twin will be used", file=sys.stderr)
            continue
        print(f"native CPU kernel {name} ready in {build_dir() / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
