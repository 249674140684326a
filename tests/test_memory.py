"""gsrealblur.memory: the rules' mem_mb grows with what the job holds (frames x uint8 size), not a constant."""

import pytest

from gsrealblur import memory

W4K, H4K = 3840, 2160


def test_train_3dgs_memory_grows_by_the_uint8_size_of_each_extra_frame():
    small, large = (memory.train_3dgs_mem_mb(n, W4K, H4K, 1_000_000, "cpu") for n in (100, 300))
    per_frame = (large - small) / 200
    assert per_frame == pytest.approx(memory.frame_mb(W4K, H4K) * memory.SAFETY, abs=1.0)  # mem_mb is rounded up to 100 MB
    assert memory.frame_mb(W4K, H4K) == pytest.approx(W4K * H4K * 3 / 2**20)


def test_on_cuda_the_host_holds_only_the_frames():
    cpu, cuda = (memory.train_3dgs_mem_mb(300, W4K, H4K, 6_000_000, d) for d in ("cpu", "cuda"))
    assert cuda < cpu
    assert cuda == pytest.approx((memory.BASE_MB + 300 * memory.frame_mb(W4K, H4K)) * memory.SAFETY, abs=100)
    assert memory.train_3dgs_mem_mb(300, W4K, H4K, 6_000_000, "auto") == cpu  # auto may land on a node without a GPU


def test_small_jobs_ask_for_the_floor_and_the_loader_cache_mode_matters():
    assert memory.train_3dgs_mem_mb(10, 96, 72, 1000, "cpu") == memory.MIN_MB
    in_memory, on_disk = (memory.train_deblur_mem_mb(2000, 1920, 1080, c) for c in ("memory", "disk"))
    assert in_memory > 10 * on_disk / 2 and on_disk < 4000


def test_ddp_ranks_each_hold_the_in_memory_cache_but_share_the_disk_cache():
    two, four = (memory.train_deblur_mem_mb(500, 1920, 1080, "memory", p) for p in (2, 4))
    held = 2 * memory.frame_mb(1920, 1080) * 500
    assert four - two == pytest.approx((2 * held + 2 * memory.BASE_MB) * memory.SAFETY, abs=200)
    disk_two, disk_four = (memory.train_deblur_mem_mb(500, 1920, 1080, "disk", p) for p in (2, 4))
    assert disk_four - disk_two == pytest.approx(2 * memory.BASE_MB * memory.SAFETY, abs=200)
