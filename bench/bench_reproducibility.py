"""Benchmark: does a fresh process give the same bits? First-call torch.exp with and without the warm-up.

Each trial is a new Python process that sets torch to 2 threads and computes ``torch.exp`` of the same
3,297 values (a 3DGS scene's log-scales have that shape) as its first vector-math call, either with
``torch.set_num_threads`` (cold) or with :func:`gsrealblur.tensors.set_torch_threads` (warm). Writes
results/bench/reproducibility.json and .md: how many distinct results, and how many processes gave a
result other than the most common one.

    python bench/bench_reproducibility.py              # 200 processes per mode (about 5 minutes on 2 cores)
    python bench/bench_reproducibility.py --trials 40
    python bench/bench_reproducibility.py --quick       # 2 processes per mode (a check of the script)
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
from collections import Counter
from concurrent.futures import ThreadPoolExecutor

from output import write_results

TRIAL = """
import hashlib, sys, torch
if sys.argv[1] == "warm":
    from gsrealblur.tensors import set_torch_threads
    set_torch_threads(2)
else:
    torch.set_num_threads(2)
x = torch.randn(1099, 3, generator=torch.Generator().manual_seed(0)) * 2 - 4
print(hashlib.sha256(torch.exp(x).numpy().tobytes()).hexdigest()[:12])
"""


def trial(mode: str) -> str:
    return subprocess.run([sys.executable, "-c", TRIAL, mode], capture_output=True, text=True, check=True).stdout.strip()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--quick", action="store_true", help="2 processes per mode (a check of the script, not a measurement)")
    args = parser.parse_args(argv)
    if args.quick:
        args.trials = 2
    result = {"machine": platform.processor() or platform.machine(), "trials": args.trials, "quick": args.quick, "modes": {}}
    rows = []
    for mode in ("cold", "warm"):
        with ThreadPoolExecutor(2) as pool:
            counts = Counter(pool.map(trial, [mode] * args.trials))
        odd = args.trials - max(counts.values())
        result["modes"][mode] = {"distinct_results": len(counts), "processes_off_the_common_result": odd, "counts": dict(counts)}
        label = "torch.set_num_threads(2)" if mode == "cold" else "set_torch_threads(2) (vector math warmed up)"
        rows.append(f"| {label} | {args.trials} | {len(counts)} | {odd} |")
    write_results("reproducibility", result, ["first vector-math call after", "processes", "distinct results", "processes off the common result"], rows,
                  ["Each process: `torch.exp` of the same 3,297 float32 values as its first MKL vector-math call, 2 threads."])


if __name__ == "__main__":
    main()
