"""gsrealblur.memory: the rules' mem_mb covers what the jobs were measured to hold, grows with what a job holds
(frames x uint8 size), and does not ask for several times what it needs."""

import pytest

from gsrealblur import memory

W4K, H4K = 3840, 2160
MIB_4K_FRAME = W4K * H4K * 3 / 2**20  # one uint8 RGB 4K frame: 23.7 MiB

# Peak RSS measured by bench/bench_memory.py on the project's 2-core CPU machine (docs/gpu.md: 20,000 Gaussians,
# 3 CPU training steps; the NAFNet loader drawing 32 crops): (frames, width, height, peak MiB).
MEASURED_3DGS = [(20, 960, 540, 899), (40, 960, 540, 911), (80, 960, 540, 950),
                 (20, 1920, 1080, 1945), (40, 1920, 1080, 1942), (80, 1920, 1080, 2115)]
MEASURED_LOADER = {"memory": [(20, 425), (40, 480), (80, 602)], "disk": [(20, 364), (40, 363), (80, 364)]}  # pairs of 960x540


@pytest.mark.parametrize("frames, width, height, peak", MEASURED_3DGS)
def test_train_3dgs_declares_more_than_the_measured_peak_and_less_than_three_times_it(frames, width, height, peak):
    declared = memory.train_3dgs_mem_mb(frames, width, height, 20_000, "cpu")
    assert peak < declared < 3 * peak


@pytest.mark.parametrize("cache", ["memory", "disk"])
def test_train_deblur_declares_more_than_the_loaders_measured_peak(cache):
    for pairs, peak in MEASURED_LOADER[cache]:
        assert memory.train_deblur_mem_mb(pairs, 960, 540, cache) > peak  # (these small jobs ask for the 2 GB floor)


def test_train_3dgs_memory_grows_by_at_least_the_uint8_size_of_each_extra_frame():
    small, large = (memory.train_3dgs_mem_mb(n, W4K, H4K, 1_000_000, "cpu") for n in (100, 300))
    per_frame = (large - small) / 200
    assert MIB_4K_FRAME <= per_frame <= 1.5 * MIB_4K_FRAME  # held as uint8 (1.00x measured), with the allocator's slack


def test_on_cuda_the_host_holds_the_frames_but_not_the_gaussians():
    cpu, cuda = (memory.train_3dgs_mem_mb(300, W4K, H4K, 6_000_000, d) for d in ("cpu", "cuda"))
    assert 300 * MIB_4K_FRAME < cuda < cpu
    assert cpu - cuda > 6_000_000 * 3072 / 2**20  # the Gaussians' measured 3.1 kB each stay off the host
    assert memory.train_3dgs_mem_mb(300, W4K, H4K, 6_000_000, "auto") == cpu  # auto may land on a node without a GPU


def test_small_jobs_ask_for_the_floor_and_the_loader_cache_mode_matters():
    assert memory.train_3dgs_mem_mb(10, 96, 72, 1000, "cpu") == memory.MIN_MB
    in_memory, on_disk = (memory.train_deblur_mem_mb(2000, 1920, 1080, c) for c in ("memory", "disk"))
    assert in_memory > 2000 * 2 * 1920 * 1080 * 3 / 2**20 > 10 * on_disk / 2 and on_disk < 4000


def test_ddp_ranks_each_hold_the_in_memory_cache_but_share_the_disk_cache():
    held = 500 * 2 * 1920 * 1080 * 3 / 2**20  # 500 pairs as uint8
    two, four = (memory.train_deblur_mem_mb(500, 1920, 1080, "memory", p) for p in (2, 4))
    assert four - two >= 2 * held  # two more ranks, each with its own copy
    disk_two, disk_four = (memory.train_deblur_mem_mb(500, 1920, 1080, "disk", p) for p in (2, 4))
    assert disk_four - disk_two < held  # the memory-mapped cache is shared: two more processes, not two more copies
