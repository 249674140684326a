"""``train_deblur`` on several processes (``train_deblur.processes`` > 1): torchrun starts one rank each.

The parent (:func:`launch`, called by :func:`gsrealblur.deblur.train_rule.train_deblur`) writes the job's
arguments to a JSON file and runs::

    python -m torch.distributed.run --standalone --nproc_per_node=N -m gsrealblur.deblur.distributed ARGS.json

forwarding the ranks' output into its own log, and raises an error naming ``train_deblur.processes`` when
a rank fails. Each rank (:func:`main`) joins the process group (NCCL on CUDA, where rank r uses
``cuda:<LOCAL_RANK>``; gloo on the CPU), sets ``num_threads // N`` torch threads (at least 1) and runs
:func:`gsrealblur.deblur.train.run_training`: the same global batch on every rank, each training on its
slice, gradients averaged by DistributedDataParallel; rank 0 alone writes checkpoints and outputs.

torchrun starts every rank in a session of its own, so killing the job's process group (a scheduler's
SIGKILL) reaches torchrun only. On Linux, torchrun and each rank therefore ask the kernel to SIGKILL them
when their parent dies (``prctl(PR_SET_PDEATHSIG)``): no rank outlives its job and writes afterwards.
"""

from __future__ import annotations

import collections
import ctypes
import functools
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
from dataclasses import asdict
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist

from ..io import atomic_path
from ..tensors import DeviceError, describe_device, pick_device, set_torch_threads
from .data import PairCache, PairRecord
from .settings import TrainDeblurSettings, split_error
from .train import run_training

log = logging.getLogger(__name__)

# How long a rank waits at a collective (e.g. while rank 0 validates) before the run is declared hung.
COLLECTIVE_TIMEOUT = timedelta(minutes=60)
OUTPUT_TAIL_LINES = 20


def threads_per_rank(num_threads: int, processes: int) -> int:
    return max(1, num_threads // processes)


@functools.cache
def _libc() -> ctypes.CDLL | None:
    return ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def die_with_parent() -> None:
    """Have the kernel SIGKILL this process when its parent dies (Linux; elsewhere nothing). Also runs in
    the forked child before torchrun's exec, so it only calls what :func:`_libc` resolved beforehand."""
    libc = _libc()
    if libc is not None:
        libc.prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent died before the request: follow it now
            os.kill(os.getpid(), signal.SIGKILL)


def write_args(path: str | Path, train_pairs: list[PairRecord], val_pairs: list[PairRecord], bank_dir: str | Path | None,
               settings: TrainDeblurSettings, model_path: str | Path, log_path: str | Path, plot_path: str | Path, checkpoint: str | Path,
               *, num_threads: int, cache_dir: str | Path) -> Path:
    """The ranks' arguments as JSON (paths absolute: ranks may start elsewhere). Beside it rank 0 writes
    ``result.json``, and a failing rank ``error-rank<r>.txt`` (its exception in one line)."""
    absolute = lambda p: None if p is None else str(Path(p).resolve())  # noqa: E731
    # every field of a pair: its coverage mask too (without it the ranks would train on render holes), and its file hashes
    pairs = lambda ps: [{"name": p.name, "blurry": absolute(p.blurry), "sharp": absolute(p.sharp), "mask": absolute(p.mask),  # noqa: E731
                         "file_hashes": None if p.file_hashes is None else list(p.file_hashes)} for p in ps]
    args = {"train": pairs(train_pairs), "val": pairs(val_pairs), "bank_dir": absolute(bank_dir), "settings": asdict(settings),
            "model_path": absolute(model_path), "log_path": absolute(log_path), "plot_path": absolute(plot_path), "checkpoint": absolute(checkpoint),
            "threads_per_rank": threads_per_rank(num_threads, settings.processes), "cache_dir": absolute(cache_dir)}
    path = Path(path)
    path.write_text(json.dumps(args, indent=1))
    return path


def torchrun_command(args_path: str | Path, processes: int) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}",
            "-m", "gsrealblur.deblur.distributed", str(args_path)]


def start(args_path: str | Path, processes: int, threads: int, new_session: bool = False) -> subprocess.Popen:
    """Start torchrun on ``args_path``; its output (and the ranks') comes back on ``stdout``, line by line.

    The ranks import this same gsrealblur (its folder leads PYTHONPATH). ``new_session``: a process group
    of its own (tests kill it as a whole; the workflow leaves it in the job's, so killing the job kills it)."""
    package_root = str(Path(__file__).resolve().parents[2])
    _libc()  # resolved here: the forked child may not load libraries
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join(p for p in (package_root, os.environ.get("PYTHONPATH", "")) if p)}
    return subprocess.Popen(torchrun_command(args_path, processes), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                            env=env, start_new_session=new_session, preexec_fn=die_with_parent)


def launch(train_pairs: list[PairRecord], val_pairs: list[PairRecord], bank_dir: str | Path | None, settings: TrainDeblurSettings,
           model_path: str | Path, log_path: str | Path, plot_path: str | Path, checkpoint: str | Path, *, num_threads: int,
           cache_dir: str | Path) -> dict:
    """Run the training on ``settings.processes`` ranks and wait; the info of rank 0's model file."""
    n = settings.processes
    error = split_error(settings.batch_size, n)
    if error:
        raise ValueError(error)
    device = pick_device(settings.device, "train_deblur.device")  # fail here, once, with the key named
    if device.type == "cuda" and torch.cuda.device_count() < n:
        raise DeviceError(f"train_deblur.processes is {n} but torch sees {torch.cuda.device_count()} CUDA device(s); "
                          "lower train_deblur.processes or ask the scheduler for more GPUs")
    if settings.cache == "disk":
        PairCache(train_pairs, "disk", cache_dir)  # decode once, here; the ranks then map the files
    else:
        log.info("train_deblur.cache is memory: each of the %d processes holds the decoded train split; cache: disk shares one copy", n)
    threads = threads_per_rank(num_threads, n)
    with tempfile.TemporaryDirectory(prefix="gsrealblur-ddp-") as tmp:
        args = write_args(Path(tmp) / "args.json", train_pairs, val_pairs, bank_dir, settings, model_path, log_path, plot_path, checkpoint,
                          num_threads=num_threads, cache_dir=cache_dir)
        log.info("train_deblur on %d processes (DDP, %s, %s), %d torch thread(s) each", n, "nccl" if device.type == "cuda" else "gloo",
                 describe_device(device) if device.type == "cpu" else f"cuda:0..{n - 1}", threads)
        proc = start(args, n, threads)
        tail: collections.deque[str] = collections.deque(maxlen=OUTPUT_TAIL_LINES)
        try:
            for line in proc.stdout:
                line = line.rstrip()
                tail.append(line)
                log.info("%s", line)
            rc = proc.wait()
        finally:
            if proc.poll() is None:  # interrupted while waiting: take the ranks down too
                proc.terminate()
                proc.wait()
        if rc != 0:
            errors = [f"rank {f.stem.removeprefix('error-rank')}: {f.read_text()}" for f in sorted(Path(tmp).glob("error-rank*.txt"))]
            raise RuntimeError(f"train_deblur.processes = {n}: a training rank failed (torchrun exit status {rc})"
                               + "".join(f"\n  {e}" for e in errors) + "\nlast output:\n  " + "\n  ".join(tail))
        return json.loads((Path(tmp) / "result.json").read_text())


def main(argv: list[str] | None = None) -> None:
    """One rank (under torchrun: RANK, WORLD_SIZE, LOCAL_RANK and the rendezvous are in the environment)."""
    die_with_parent()
    args_path = Path((sys.argv[1:] if argv is None else argv)[0])
    args = json.loads(args_path.read_text())
    rank, world, local_rank = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    logging.basicConfig(level=logging.INFO if rank == 0 else logging.WARNING, stream=sys.stderr,
                        format=f"[rank {rank}] %(levelname)s %(name)s: %(message)s")
    settings = TrainDeblurSettings.from_config(args["settings"])
    set_torch_threads(args["threads_per_rank"])
    device = pick_device(settings.device, "train_deblur.device")
    if device.type == "cuda":
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
        dist.init_process_group("nccl", timeout=COLLECTIVE_TIMEOUT, device_id=device)
    else:
        dist.init_process_group("gloo", timeout=COLLECTIVE_TIMEOUT)
    pairs = lambda rows: [PairRecord(r["name"], Path(r["blurry"]), None if r["sharp"] is None else Path(r["sharp"]),  # noqa: E731
                                     None if r["mask"] is None else Path(r["mask"]), None if r["file_hashes"] is None else tuple(r["file_hashes"]))
                          for r in rows]
    try:
        info = run_training(pairs(args["train"]), pairs(args["val"]), args["bank_dir"], settings, args["model_path"], args["log_path"],
                            args["plot_path"], args["checkpoint"], device=device, cache_dir=args["cache_dir"], rank=rank, world=world)
        if rank == 0:
            with atomic_path(args_path.with_name("result.json")) as tmp:
                tmp.write_text(json.dumps(info))
    except Exception as exc:  # for the parent's message; the traceback goes to the log as usual
        args_path.with_name(f"error-rank{rank}.txt").write_text(f"{type(exc).__name__}: {exc}")
        raise
    finally:
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
