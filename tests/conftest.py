"""Shared fixtures: paths, a tiny demo capture, helpers to run Snakemake in a scratch copy."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

# Two pytest-xdist workers (`make test`) and the Snakemake jobs they start share 2 cores, each with its own OpenMP
# pool (torch, OpenCV): with OpenMP's default spin-waiting, idle threads burn the cores the others need (measured:
# the demo capture's renders 5x slower, a 3DGS job 0.85 instead of 17 steps/s). Waiting threads sleep instead.
# Set before torch is imported (by the test modules), inherited by every subprocess.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# Real photographs that travel with the clone (tests/data/README.md); no test reads outside the checkout.
DATA = ROOT / "tests" / "data"
LUND = "lund/images"  # 19 consecutive street photos (Lund 11-29), 800x600: SfM on real photos
SNAKEMAKE = str(Path(sys.executable).parent / "snakemake")

TINY_DEMO = {
    "seed": 3, "width": 96, "height": 72, "hfov_deg": 60.0, "sharp_frames": 10, "blurry_frames": 5,
    "blur_samples": 8, "blur_min_px": 2.0, "blur_max_px": 6.0, "sharp_supersample": 1,
    "shot_noise": 0.002, "read_noise": 0.002, "fps": 30.0, "crf": 12, "texture_px_per_m": 80.0,
}

# Small enough for seconds, large enough that SfM reconstructs it (used by the SfM and workflow tests).
SMALL_DEMO = {
    **TINY_DEMO, "seed": 1, "width": 192, "height": 144, "sharp_frames": 24, "blurry_frames": 8,
    "blur_samples": 24, "blur_min_px": 3.0, "blur_max_px": 10.0, "sharp_supersample": 2,
}

# Config sections whose num_threads feeds a rule's threads: (torch and COLMAP stages).
THREADED_SECTIONS = ("reconstruct", "estimate_pose", "train_3dgs", "refine_bpr", "render", "score", "train_deblur", "evaluate", "blur_stats")

# Settings that keep a whole workflow build of SMALL_DEMO to about a minute (the stages still run for real).
FAST_WORKFLOW = {
    "train_3dgs.max_steps": 30, "train_3dgs.eval_every": 30, "train_3dgs.checkpoint_every": 10, "train_3dgs.gate_psnr": 10.0,
    "train_3dgs.densify.refine_start": 10, "train_3dgs.densify.refine_stop": 25, "train_3dgs.densify.refine_every": 10,
    "refine_bpr.iterations": 3, "refine_bpr.trajectory_iterations": 2, "refine_bpr.trajectory_evaluations": 3, "pose_benchmark.views": 1, "pose_benchmark.blurs_per_view": 1, "pose_benchmark.samples": 8,
    # a 30-step 3DGS renders too poorly for the quality/indicator gates: switch them off so pairs reach the model
    "filter.piqe_max": None, "filter.max_hole_share": None, "filter.max_camera_distance": None, "filter.max_centroid_offset_px": None,
    "filter.patches.size": 64, "filter.patches.stride": 64,
    "train_deblur.iterations": 6, "train_deblur.batch_size": 2, "train_deblur.crop_size": 32, "train_deblur.val_every": 3,
    "train_deblur.checkpoint_every": 2, "train_deblur.log_every": 2, "train_deblur.val_images": 1,
    "demo_dynamic.blur_px": [5.0], "demo_dynamic.angles_deg": [0.0],  # the demo's dynamic set: one pair per photo
    # more threads than --cores 2: Snakemake grants 2 and the jobs must use what it granted (test_workflow)
    **{f"{section}.num_threads": 16 for section in THREADED_SECTIONS},
}


# --------------------------------------------------------------------------------------------------
# Skip policy. `make test` lists every skip with its reason (-rs). With GSREALBLUR_STRICT_SKIPS=1 (set by
# .ci/run) the run fails when a test skips for a reason that does not match this allow-list: only a missing
# GPU (CUDA) or the CUDA-only gsplat extra may skip in CI. Everything else the suite needs is installed
# there (chromium/chromedriver by .ci/run, the [test] extras by `make test`) or is part of the clone.
ALLOWED_SKIPS = (
    re.compile(r"\bCUDA\b|\bGPU\b"),  # no CUDA device: test_cuda.py, gsplat parity in test_rasterize.py
    re.compile(r"\bgsplat\b"),  # the [cuda] extra (gsplat) not installed
)
# `make test-extras` (-m extras, in .venv-extras) has gsplat and every other extra installed: there only a missing
# CUDA device may skip.
EXTRAS_ALLOWED_SKIPS = ALLOWED_SKIPS[:1]
STRICT_SKIPS_ENV = "GSREALBLUR_STRICT_SKIPS"
_skips: list[tuple[str, str]] = []


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    return reason.removeprefix("Skipped: ")


def _record_skip(report) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        _skips.append((report.nodeid, _skip_reason(report)))


def pytest_runtest_logreport(report):
    _record_skip(report)


def pytest_collectreport(report):  # a module-level skip / importorskip
    _record_skip(report)


def disallowed_skips(config=None) -> list[tuple[str, str]]:
    extras_run = config is not None and (config.getoption("markexpr", "") or "").strip() == "extras"
    allowed = EXTRAS_ALLOWED_SKIPS if extras_run else ALLOWED_SKIPS
    return [(node, reason) for node, reason in _skips if not any(p.search(reason) for p in allowed)]


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get(STRICT_SKIPS_ENV) == "1" and disallowed_skips(session.config) and session.exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    bad = disallowed_skips(config)
    if os.environ.get(STRICT_SKIPS_ENV) != "1" or not bad:
        return
    terminalreporter.section("skips outside the allow-list", sep="=", red=True, bold=True)
    for node, reason in bad:
        terminalreporter.line(f"{node}: {reason}", red=True)
    terminalreporter.line(f"{len(bad)} skip(s) not allowed with {STRICT_SKIPS_ENV}=1 (allowed: missing GPU/CUDA, and gsplat "
                          "outside -m extras; tests/conftest.py ALLOWED_SKIPS): the run fails", red=True, bold=True)


# Under pytest-xdist (`make test`: 2 workers, one file at a time) the files that take longest start first, so that
# no long file is left to run alone at the end; the first two also overlap the session's one fast build (made by
# the first file that needs it) with the default demo's SfM. Measured on 2 cores (closing note of issue 22).
HEAVY_FIRST = ("test_cluster.py", "test_workflow_resume.py", "test_sfm.py", "test_workflow_scenes.py", "test_workflow.py", "test_scene_overrides.py",
               "test_splits.py", "test_capture_check.py", "test_deblur_ddp.py", "test_deblur.py", "test_bench.py", "test_rule_inputs.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


@pytest.fixture(autouse=True)
def per_test_time_limit():
    """With GSREALBLUR_TEST_TIMEOUT=N (bench/device_check.sh sets 60), a test still running after N seconds fails
    with a clear error instead of taking the rest of a time-limited run with it (SIGALRM, main thread)."""
    import signal

    limit = int(os.environ.get("GSREALBLUR_TEST_TIMEOUT", "0") or 0)
    if limit <= 0:
        yield
        return

    def expired(signum, frame):
        raise TimeoutError(f"test ran past GSREALBLUR_TEST_TIMEOUT={limit} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(limit)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def bundled_photo(name: str = "chelsea", size: tuple[int, int] = (640, 480)) -> np.ndarray:
    """A photograph bundled with scikit-image (in the installed package, nothing outside the clone), resized
    to ``size`` (w, h), as float32 sRGB (H, W, 3) in [0, 1]."""
    import cv2
    from skimage import data

    return cv2.resize(getattr(data, name)(), size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def repo_data(name: str) -> Path:
    """``tests/data/<name>``. It is part of the clone, so a missing folder fails the test (never a skip)."""
    path = DATA / name
    if not path.exists():
        pytest.fail(f"test data {path} is missing: it belongs to the repository (tests/data/README.md)", pytrace=False)
    return path


@pytest.fixture(scope="session")
def tiny_demo(tmp_path_factory) -> Path:
    """A tiny demo capture (96x72, 10 sharp / 5 blurry frames), rendered once per test session."""
    from gsrealblur.capture.demo import DemoSettings, make_demo_capture

    out = tmp_path_factory.mktemp("tiny_demo")
    make_demo_capture(out, DemoSettings.from_config(TINY_DEMO), progress=False)
    return out


def make_workdir(tmp: Path, config_overrides: dict | None = None, scenes: list[tuple[str, str, str]] | None = None) -> Path:
    """A scratch copy of the workflow (Snakefile, workflow/, config/, envs/, and tests/data as a link: the demo's
    photos of people) with a tiny demo config."""
    work = tmp / "work"
    work.mkdir(parents=True)
    shutil.copy(ROOT / "Snakefile", work / "Snakefile")
    shutil.copytree(ROOT / "workflow", work / "workflow", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "config", work / "config")
    shutil.copytree(ROOT / "envs", work / "envs")  # each rule's conda: file (Snakemake records it with the job)
    (work / "tests").mkdir()
    (work / "tests" / "data").symlink_to(DATA)  # the demo's photos of people (demo_dynamic.photos)
    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    config["demo"] = dict(SMALL_DEMO)
    for key, value in {**FAST_WORKFLOW, **(config_overrides or {})}.items():
        set_key(config, key, value)
    (work / "config" / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    if scenes is not None:
        write_sheet(work, scenes)
    return work


def write_sheet(work: Path, scenes: list[tuple[str, str, str]]) -> None:
    lines = ["scene\tsharp\tblurry\tnotes"] + [f"{s}\t{a}\t{b}\t" for s, a, b in scenes]
    (work / "config" / "scenes.tsv").write_text("\n".join(lines) + "\n")


def set_key(config: dict, dotted: str, value) -> None:
    node = config
    *parents, last = dotted.split(".")
    for p in parents:
        node = node.setdefault(p, {})
    node[last] = value


def edit_config(work: Path, dotted: str, value) -> None:
    path = work / "config" / "config.yaml"
    config = yaml.safe_load(path.read_text())
    set_key(config, dotted, value)
    path.write_text(yaml.safe_dump(config, sort_keys=False))


def run_snakemake(work: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run([SNAKEMAKE, "--cores", "2", *args], cwd=work, capture_output=True, text=True, env=env)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


def kill_build_when(work: Path, condition, *args: str, timeout: float = 600.0) -> None:
    """Start `snakemake --cores 2 *args` and kill -9 it with all its jobs as soon as ``condition()`` holds."""
    import signal
    import time

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([SNAKEMAKE, "--cores", "2", *args], cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=env, start_new_session=True)
    deadline = time.monotonic() + timeout
    try:
        while not condition():
            if proc.poll() is not None:
                raise AssertionError(f"the build ended ({proc.returncode}) before the moment to kill it")
            if time.monotonic() > deadline:
                raise AssertionError("the moment to kill the build never came")
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


# A folder for the session-wide builds that outlives one test session: `.ci/run` sets one for `make test` and then
# `make test-extras`, so that the extras' workflow test starts from the fast build the main suite made (a second
# build in the extras' environment cost a minute). build_once rebuilds whatever the checkout's code no longer fits.
SHARED_BUILDS_ENV = "GSREALBLUR_TEST_SHARED"
# What a build's bytes depend on, besides the installed packages: the code, the workflow and its data.
BUILD_SOURCES = ("Snakefile", "src", "workflow", "config", "envs", "tests/conftest.py", "tests/data")


def shared_dir(tmp_path_factory, name: str) -> Path:
    """A folder shared by the whole test session: with pytest-xdist, by every worker (the parent of the workers'
    base folders), so that an expensive artefact is made once, under :func:`build_once`'s lock. With
    GSREALBLUR_TEST_SHARED=<folder>, that folder, shared with later test sessions too."""
    if os.environ.get(SHARED_BUILDS_ENV):
        return Path(os.environ[SHARED_BUILDS_ENV]).resolve() / name
    base = tmp_path_factory.getbasetemp()
    return (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / name


def sources_digest() -> str:
    """SHA-256 over the names and bytes of BUILD_SOURCES' files (bytecode caches and pip's egg-info left out)."""
    import hashlib

    digest = hashlib.sha256()
    for top in BUILD_SOURCES:
        path = ROOT / top
        files = sorted(p for p in path.rglob("*") if p.is_file() and not any(part == "__pycache__" or part.endswith(".egg-info") for part in p.parts)) if path.is_dir() else [path]
        for file in files:
            digest.update(f"{file.relative_to(ROOT)}\0".encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()


def build_once(folder: Path, build) -> Path:
    """``build(folder)`` unless an earlier call (this process, another xdist worker or, with GSREALBLUR_TEST_SHARED,
    an earlier test session) finished it from the same sources (:func:`sources_digest`, kept in the ``.done``
    marker); a build that failed, or was made from other sources, is made again from scratch by the next caller."""
    from filelock import FileLock

    done = folder.parent / f"{folder.name}.done"
    folder.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(folder.parent / f"{folder.name}.lock")):
        sources = sources_digest()
        if not done.exists() or done.read_text() != sources:
            done.unlink(missing_ok=True)
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(parents=True)
            build(folder)
            done.write_text(sources)
    return folder


@pytest.fixture(scope="session")
def fast_build(tmp_path_factory) -> Path:
    """The whole fast workflow (SMALL_DEMO under FAST_WORKFLOW, every target of ``rule all``), built once per test
    session (with pytest-xdist: once for all workers) and shared by every test that reads a finished build.
    Never change it: a test that edits its config, sheet or outputs works on ``copy_build(fast_build, tmp_path)``."""
    def build(folder: Path) -> None:
        run_snakemake(make_workdir(folder))

    return build_once(shared_dir(tmp_path_factory, "fast_build"), build) / "work"


def copy_build(built: Path, tmp_path: Path) -> Path:
    """A copy of a finished build (outputs, their times and Snakemake's records) to change without touching it."""
    work = tmp_path / "work"
    shutil.copytree(built, work, symlinks=True)
    assert planned_jobs(work) == {}
    return work


def planned_jobs(work: Path, *args: str) -> dict[str, int]:
    """Rule -> job count that `snakemake -n` would run (empty when nothing to do)."""
    proc = run_snakemake(work, "-n", *args)
    out = proc.stdout + proc.stderr
    if "Job stats:" not in out:
        return {}
    table = out.split("Job stats:", 1)[1].splitlines()
    jobs = {}
    for line in table[3:]:
        parts = line.split()
        if len(parts) != 2 or parts[0] == "total":
            break
        jobs[parts[0]] = int(parts[1])
    return jobs


def digest_dir(folder: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="session")
def demo_scene(tmp_path_factory):
    """The small demo through extract -> reconstruct -> estimate_pose, with model digests around registration."""
    from gsrealblur.capture.demo import DemoSettings, make_demo_capture
    from gsrealblur.capture.frames import ExtractSettings, extract_scene
    from gsrealblur.sfm.reconstruct import SfMSettings, reconstruct_scene
    from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses

    root = tmp_path_factory.mktemp("sfm_demo")
    gt = make_demo_capture(root / "capture", DemoSettings.from_config(SMALL_DEMO), progress=False)
    frames = extract_scene("demo", root / "capture/sharp.mp4", root / "capture/blurry.mp4", root / "frames", root / "frames.parquet", ExtractSettings(), progress=False)
    summary = reconstruct_scene("demo", frames, root / "sfm", root / "cameras.parquet", root / "sharp_poses.parquet", SfMSettings())
    before = digest_dir(root / "sfm" / "sparse"), digest_dir(root / "sfm" / "undistorted" / "sparse")
    poses = estimate_scene_poses("demo", frames, root / "sfm", root / "poses_initial.parquet", root / "blurry_undistorted", RegisterSettings())
    after = digest_dir(root / "sfm" / "sparse"), digest_dir(root / "sfm" / "undistorted" / "sparse")
    return {"root": root, "gt": gt, "frames": frames, "summary": summary, "poses": poses, "digests": (before, after)}


PLANE_W, PLANE_H, PLANE_F = 96, 72, 80.0  # the plane_scene fixture's camera


@pytest.fixture(scope="module")
def plane_scene(tmp_path_factory):
    """A textured plane of Gaussians at z = 3 (colours from a real photo) and its camera (BPR's tests)."""
    import torch

    from gsrealblur.bpr.scene import Camera
    from gsrealblur.splat.ply import save_ply
    from gsrealblur.splat.sh import rgb_to_sh0

    photo = bundled_photo()
    nx, ny = 48, 36
    xs, ys = np.meshgrid(np.linspace(-1.4, 1.4, nx), np.linspace(-1.05, 1.05, ny))
    cols = photo[(np.linspace(0, 479, ny)).astype(int)][:, (np.linspace(0, 639, nx)).astype(int)].reshape(-1, 3)
    n = nx * ny
    z = 3.0 + 0.3 * np.sin(xs * 2).reshape(-1)  # a gentle relief: parallax for translation
    params = {"means": torch.tensor(np.stack([xs.reshape(-1), ys.reshape(-1), z], -1), dtype=torch.float32),
              "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1), "scales": torch.full((n, 3), float(np.log(0.045))),
              "opacities": torch.full((n,), 3.0), "sh0": rgb_to_sh0(torch.tensor(cols, dtype=torch.float32))[:, None], "shN": torch.zeros(n, 0, 3)}
    path = tmp_path_factory.mktemp("plane") / "scene.ply"
    save_ply(path, params)
    return path, Camera(PLANE_W, PLANE_H, PLANE_F, PLANE_F, PLANE_W / 2, PLANE_H / 2)
