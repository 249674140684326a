"""Reproducible CPU torch: the intra-op thread count, set after MKL's vector math is initialised.

One build must give the same numbers in every process: frame shards, resumed jobs and reruns are merged
with or compared against what other processes computed. On CPU, torch's float unary ops that call MKL's
vector math (``exp``, ``log``, ``sqrt``, ... in ATen/cpu/vml.h) split arrays of more than 2,048 elements
over its threads, and the *first* such call of a process raced through MKL's lazy choice of
implementation: ``torch.exp`` of the same 3,297 values gave other last bits in 7 of 200 fresh processes
after ``torch.set_num_threads(2)``, only in its first call, never with one thread or after a warm-up
(0 of 240). A 3DGS scene's activated scales then differed in the last bit, its render by one 8-bit
level in a few pixels, and BPR's Adam steps and best-iterate choice made that a pose 4e-3 off between
two builds of the same scene.

:func:`warm_up_vector_math` calls each of those functions once on a few elements (torch runs them on
one thread); :func:`set_torch_threads`, the one place stages set their thread count, does it before
raising the thread count, so every stage starts its torch work with MKL already initialised.
"""

from __future__ import annotations

import contextlib
import logging
import os

import torch

log = logging.getLogger(__name__)

# torch's float unary ops that may call MKL's vector math (ATen/cpu/vml.h); warmed up in float32 and float64
_VECTOR_MATH = ("exp", "expm1", "log", "log1p", "log2", "log10", "sqrt", "rsqrt", "sin", "cos", "tan", "tanh",
                "asin", "acos", "atan", "erf", "erfc", "erfinv", "lgamma", "trunc", "sigmoid", "reciprocal")


def warm_up_vector_math() -> None:
    """Call each vector-math op once on 64 elements, which torch computes on the calling thread."""
    for dtype in (torch.float32, torch.float64):
        x = torch.linspace(0.1, 0.9, 64, dtype=dtype)
        for name in _VECTOR_MATH:
            getattr(torch, name)(x)


def set_torch_threads(n: int) -> None:
    """``torch.set_num_threads(n)`` once MKL's vector math is initialised (see the module notes)."""
    warm_up_vector_math()
    torch.set_num_threads(n)
    log.info("torch threads: %d", n)  # the job's granted threads (tests read this line from job logs)


class DeviceError(RuntimeError):
    """A stage's ``device`` or ``backend`` setting cannot be honoured on this machine; names the key."""


def pick_device(name: str, key: str) -> torch.device:
    """The torch device of a stage from its ``device`` setting (config key ``key``, e.g. ``train_3dgs.device``).

    ``auto``: CUDA when ``torch.cuda.is_available()``, else the CPU; ``cuda``: CUDA, or a :class:`DeviceError`
    naming the key when this machine (or this torch build) has none; ``cpu``: the CPU. ``cuda:1`` etc. are
    accepted as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DeviceError(f"{key} is {name!r} but torch sees no CUDA device here (torch {torch.__version__}, "
                              f"CUDA build: {torch.version.cuda or 'no'}); set {key}: auto or cpu, or run on a GPU node")
        return torch.device(name)
    if name == "cpu":
        return torch.device("cpu")
    raise DeviceError(f"{key} must be one of auto, cpu, cuda, not {name!r}")


GSPLAT_ENV = "GSREALBLUR_GSPLAT"  # "0": gsplat is not used in this process (e.g. after its build failed)
_gsplat_state: dict[str, object] = {}


def gsplat_importable() -> bool:
    """True when the ``gsplat`` package (the ``cuda`` extra) imports with its CUDA extension. gsplat builds
    the extension with nvcc when it is first imported (minutes, then cached) and imports without it when
    no CUDA toolkit is found: that counts as not available, so ``auto`` falls back to the torch rasterizer.

    Checked once per process (a failed import is not retried: gsplat would start its build again on every
    attempt), and never tried when ``$GSREALBLUR_GSPLAT`` is ``0``; :func:`gsplat_unavailable_reason` says
    why it is not available. The one availability check of the package: every backend choice goes here."""
    if "ok" not in _gsplat_state:
        if os.environ.get(GSPLAT_ENV) == "0":
            _gsplat_state.update(ok=False, reason=f"disabled by {GSPLAT_ENV}=0")
        else:
            try:
                from gsplat.cuda import _backend
            except Exception as exc:  # not installed, or its build failed
                _gsplat_state.update(ok=False, reason=f"does not import ({type(exc).__name__}: {exc})")
            else:
                ok = getattr(_backend, "_C", None) is not None
                _gsplat_state.update(ok=ok, reason="" if ok else "imports without its CUDA extension (no CUDA toolkit, or the build failed)")
    return bool(_gsplat_state["ok"])


def gsplat_unavailable_reason() -> str:
    """Why :func:`gsplat_importable` is False ("" when it is True)."""
    gsplat_importable()
    return str(_gsplat_state.get("reason", "" if gsplat_importable() else "not available"))


def pick_backend(name: str, device: torch.device, key: str) -> str:
    """The rasterizer backend of a stage (config key ``key``) for tensors on ``device``.

    ``auto``: gsplat on CUDA when it imports, else the project's torch rasterizer (on the CPU always);
    ``torch``: the project's rasterizer on any device; ``gsplat``: gsplat, which needs CUDA tensors and the
    package: a :class:`DeviceError` naming the key otherwise."""
    if name == "auto":
        return "gsplat" if device.type == "cuda" and gsplat_importable() else "torch"
    if name == "torch":
        return "torch"
    if name == "gsplat":
        if device.type != "cuda":
            raise DeviceError(f"{key} is 'gsplat', which runs on CUDA only, but the stage's device is {device}; "
                              "set the backend to auto or torch, or the device to cuda")
        if not gsplat_importable():
            raise DeviceError(f"{key} is 'gsplat' but gsplat does not import here ({gsplat_unavailable_reason()}); "
                              "pip install -e '.[cuda]' or set it to auto")
        return "gsplat"
    raise DeviceError(f"{key} must be one of auto, torch, gsplat, not {name!r}")


def describe_device(device: torch.device) -> str:
    """``cpu`` or ``cuda:0 (NVIDIA H100 80GB HBM3)``: what a stage logs and records."""
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        return f"cuda:{index} ({torch.cuda.get_device_name(index)})"
    return str(device)


# ATen ops after which the host waits for a CUDA device: a value read back (``.item()``, ``float(t)``, ``bool(t)``,
# ``if t:``), a size that depends on the data (``nonzero``, boolean-mask indexing and selection) and the error
# check of ``torch.linalg`` solvers. ``Tensor.tolist()`` and explicit ``.cpu()`` copies do not pass through here.
HOST_SYNC_OPS = frozenset({"_local_scalar_dense", "nonzero", "masked_select", "_linalg_check_errors", "unique_consecutive",
                           "_unique2", "repeat_interleave"})


def _inside_torch_optim() -> bool:
    import traceback

    return any(f"torch{os.sep}optim{os.sep}" in frame.filename for frame in traceback.extract_stack())


class HostSyncCounter:
    """Counts the ATen calls, on any device, that make the host wait for a CUDA device (:data:`HOST_SYNC_OPS`,
    and indexing with a boolean mask), by name in ``counts``: on the CPU it shows which syncs a loop would
    make on a GPU. A context manager (a torch dispatch mode); ``paused()`` leaves out a call inside it (a
    rasterizer whose GPU counterpart is another library). Not counted: the read of an optimiser's step counter
    inside ``torch.optim`` (a CPU tensor beside parameters on a GPU), ``Tensor.tolist()`` and ``.cpu()``
    (they bypass the dispatcher). For tests and benchmarks."""

    def __init__(self):
        from collections import Counter

        from torch.utils._python_dispatch import TorchDispatchMode

        counter = self

        class _Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                if not counter._paused:
                    counter._count(func.overloadpacket.__name__, args)
                return func(*args, **(kwargs or {}))

        self.counts: Counter = Counter()
        self._paused = 0
        self._mode = _Mode()

    def _count(self, name: str, args: tuple) -> None:
        if name in HOST_SYNC_OPS:
            if name != "_local_scalar_dense" or not _inside_torch_optim():
                self.counts[name] += 1
        elif name in ("index", "index_put", "index_put_") and len(args) > 1 and any(
                isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in args[1] if i is not None):
            self.counts[f"{name}[bool mask]"] += 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    @contextlib.contextmanager
    def paused(self):
        self._paused += 1
        try:
            yield
        finally:
            self._paused -= 1

    def __enter__(self) -> HostSyncCounter:
        self._mode.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._mode.__exit__(*exc)
