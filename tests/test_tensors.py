"""gsrealblur.tensors: MKL's vector math is initialised on one thread before a stage raises torch's threads."""

import torch

from gsrealblur import tensors


def test_set_torch_threads_warms_up_every_vector_math_op_before_raising_the_thread_count(monkeypatch):
    events: list[tuple[str, int]] = []
    for name in tensors._VECTOR_MATH:
        op = getattr(torch, name)
        monkeypatch.setattr(torch, name, lambda x, _op=op, _name=name: (events.append((_name, x.numel())), _op(x))[1])
    monkeypatch.setattr(torch, "set_num_threads", lambda n: events.append(("set_num_threads", n)))
    tensors.set_torch_threads(3)
    assert events[-1] == ("set_num_threads", 3) and [e for e in events if e[0] == "set_num_threads"] == [("set_num_threads", 3)]
    warmed = events[:-1]
    assert len(warmed) == 2 * len(tensors._VECTOR_MATH) and {name for name, _ in warmed} == set(tensors._VECTOR_MATH)  # float32 and float64
    # torch splits these ops over its threads above 2,048 elements: the warm-up stays on the calling thread
    assert all(n < 2048 for _, n in warmed)


def test_the_warm_up_covers_every_op_the_installed_torch_sends_to_mkl():
    """Read from the installed torch's own ATen/cpu/vml.h (an independent source): each op it implements
    with MKL's vector math (an uncommented ``IMPLEMENT_VML_MKL(op, ...)``) must be warmed up."""
    import re
    from pathlib import Path

    header = Path(torch.__file__).parent / "include" / "ATen" / "cpu" / "vml.h"
    text = "\n".join(line for line in header.read_text().splitlines() if not line.lstrip().startswith("//"))
    mkl_ops = set(re.findall(r"^IMPLEMENT_VML_MKL\((\w+),", text, flags=re.M))
    assert len(mkl_ops) >= 10, header  # the header's form changed: read it again
    assert mkl_ops - set(tensors._VECTOR_MATH) == set()


def test_the_warm_up_ops_are_real_torch_ops_with_finite_results():
    x = torch.linspace(0.1, 0.9, 64, dtype=torch.float64)
    for name in tensors._VECTOR_MATH:
        assert torch.isfinite(getattr(torch, name)(x)).all(), name


# ---------------------------------------------------------------------------------------------- devices
def test_auto_device_and_backend_on_this_machine():
    device = tensors.pick_device("auto", "x.device")
    assert device.type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert tensors.pick_device("cpu", "x.device") == torch.device("cpu")
    assert tensors.pick_backend("auto", torch.device("cpu"), "x.backend") == "torch"
    assert tensors.pick_backend("torch", torch.device("cpu"), "x.backend") == "torch"
    assert tensors.describe_device(torch.device("cpu")) == "cpu"


def test_device_and_backend_errors_name_the_key():
    import pytest

    with pytest.raises(tensors.DeviceError, match=r"train_3dgs.device must be one of auto, cpu, cuda, not 'gpu'"):
        tensors.pick_device("gpu", "train_3dgs.device")
    with pytest.raises(tensors.DeviceError, match=r"refine_bpr.backend is 'gsplat', which runs on CUDA only.*device is cpu"):
        tensors.pick_backend("gsplat", torch.device("cpu"), "refine_bpr.backend")
    with pytest.raises(tensors.DeviceError, match=r"render.backend must be one of auto, torch, gsplat"):
        tensors.pick_backend("opengl", torch.device("cpu"), "render.backend")
    if not torch.cuda.is_available():
        with pytest.raises(tensors.DeviceError, match=r"score.device is 'cuda' but torch sees no CUDA device.*set score.device: auto or cpu"):
            tensors.pick_device("cuda", "score.device")


def test_a_gsplat_backend_without_gsplat_names_the_extra(monkeypatch):
    import pytest

    monkeypatch.setattr(tensors, "gsplat_importable", lambda: False)
    with pytest.raises(tensors.DeviceError, match=r"train_3dgs.backend is 'gsplat' but gsplat does not import.*\[cuda\]"):
        tensors.pick_backend("gsplat", torch.device("cuda"), "train_3dgs.backend")
    assert tensors.pick_backend("auto", torch.device("cuda"), "train_3dgs.backend") == "torch"  # the fallback
    monkeypatch.setattr(tensors, "gsplat_importable", lambda: True)
    assert tensors.pick_backend("auto", torch.device("cuda"), "train_3dgs.backend") == "gsplat"


def test_gsplat_is_checked_once_per_process_and_can_be_switched_off(monkeypatch):
    """A failed gsplat import is not retried (gsplat would restart its CUDA build on every try), and
    GSREALBLUR_GSPLAT=0 disables it without trying (the device check sets it after a failed build)."""
    import builtins

    tries = []
    real_import = builtins.__import__

    def failing_import(name, *args, **kwargs):
        if name.startswith("gsplat"):
            tries.append(name)
            raise ImportError("build failed")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(tensors, "_gsplat_state", {})
    monkeypatch.delenv(tensors.GSPLAT_ENV, raising=False)
    monkeypatch.setattr(builtins, "__import__", failing_import)
    assert not tensors.gsplat_importable() and not tensors.gsplat_importable()
    assert len(tries) == 1 and "ImportError: build failed" in tensors.gsplat_unavailable_reason()
    monkeypatch.setattr(tensors, "_gsplat_state", {})
    monkeypatch.setenv(tensors.GSPLAT_ENV, "0")
    assert not tensors.gsplat_importable() and len(tries) == 1  # not even tried
    assert tensors.gsplat_unavailable_reason() == "disabled by GSREALBLUR_GSPLAT=0"
    from gsrealblur.splat.rasterize import gsplat_available

    assert not gsplat_available()
