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
    assert {name for name, _ in warmed} == set(tensors._VECTOR_MATH)
    assert len(warmed) == 2 * len(tensors._VECTOR_MATH)  # float32 and float64
    # torch splits these ops over its threads above 2,048 elements: the warm-up stays on the calling thread
    assert all(n < 2048 for _, n in warmed)


def test_the_warm_up_ops_are_real_torch_ops_with_finite_results():
    x = torch.linspace(0.1, 0.9, 64, dtype=torch.float64)
    for name in tensors._VECTOR_MATH:
        assert torch.isfinite(getattr(torch, name)(x)).all(), name
