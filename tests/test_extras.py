"""The optional extras against the libraries themselves: pyiqa's MUSIQ (``score.weights``), lpips' LPIPS
(``evaluate.lpips_weights``), ultralytics' YOLOv8 (``dynamic_bank.weights`` + ``dynamic_bank.architecture``)
and gsplat's pure-torch reference helpers.

Marker ``extras``: ``make test-extras`` runs these in ``.venv-extras`` with the versions pinned in
requirements-extras.txt (torch 2.14.1 + torchvision 0.29.1, pyiqa 0.1.16, lpips 0.1.4, ultralytics 8.4.190,
gsplat 1.5.3); the main suite deselects them (pyproject ``addopts``). A missing library fails the test, it
never skips. Nothing is downloaded: every network is randomly initialised here, saved to a local
state-dict file and loaded through the project's config key; in this process the network is cut off (any
socket connection or DNS lookup is recorded and fails the test) and torch.hub's downloaders fail (the
Snakemake jobs of the workflow test run with TORCH_HOME in tmp).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import SNAKEMAKE, bundled_photo, copy_build, edit_config, planned_jobs, run_snakemake

pytestmark = pytest.mark.extras

PHOTOS = ("astronaut", "coffee", "chelsea", "rocket")  # bundled with scikit-image


def need(module: str, load: bool = True):
    """Import an extra (``load=False``: only check that it is installed), or fail (never skip) saying where
    these tests run."""
    try:
        if not load:
            if importlib.util.find_spec(module) is None:
                raise ImportError(f"No module named {module!r}")
            return None
        return importlib.import_module(module)
    except ImportError as exc:
        pytest.fail(f"{module} is not installed ({exc}): the extras tests run in .venv-extras (make test-extras)", pytrace=False)


@pytest.fixture
def offline(monkeypatch, tmp_path):
    """No network and no download for the test: socket connections and DNS lookups fail and are recorded
    (the test asserts there were none), torch.hub's download functions fail, torch's and ultralytics'
    folders are in tmp. Ultralytics is *not* told it is offline here: the project's detector must do that."""
    import torch.hub

    attempts: list[str] = []

    def refuse(what):
        def blocked(*args, **kwargs):
            attempts.append(f"{what}{args[:2]}")
            raise OSError(f"network access attempted in an offline test: {what}")
        return blocked

    monkeypatch.setattr(socket.socket, "connect", refuse("socket.connect"))
    monkeypatch.setattr(socket, "getaddrinfo", refuse("getaddrinfo"))
    monkeypatch.setattr(socket, "create_connection", refuse("create_connection"))
    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse("torch.hub.download_url_to_file"))
    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", refuse("torch.hub.load_state_dict_from_url"))
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "ultralytics_config"))
    return attempts


def photo_pairs(folder: Path, size=(320, 240)) -> Path:
    """``folder/{blurry,sharp}/<photo>.png``: scikit-image's photos, the blurry side a 7-px box blur of the sharp one."""
    import cv2

    from gsrealblur.io import write_image

    for name in PHOTOS:
        sharp = bundled_photo(name, size)
        write_image(folder / "sharp" / f"{name}.png", sharp)
        write_image(folder / "blurry" / f"{name}.png", cv2.blur(sharp, (7, 7)))
    return folder


# --------------------------------------------------------------------------------------------------
# MUSIQ (pyiqa): score.weights


def random_musiq(seed: int = 0):
    """pyiqa's KonIQ MUSIQ network, randomly initialised (``pretrained=False``: no download). Its head is
    rescaled so that scores land inside MUSIQ's 0-100 range (random: about -1) and differ between images."""
    torch = need("torch")
    pyiqa = need("pyiqa")
    torch.manual_seed(seed)
    metric = pyiqa.create_metric("musiq", device="cpu", as_loss=False, pretrained=False)
    with torch.no_grad():
        metric.net.head.weight.mul_(40.0)
        metric.net.head.bias.fill_(60.0)
    return metric.eval()


def musiq_of(metric, image: np.ndarray) -> float:
    import torch

    with torch.no_grad():
        return float(metric(torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).permute(2, 0, 1)[None]).reshape(-1)[0])


def test_musiq_loads_a_local_state_dict_through_score_weights_and_refuses_a_pickle(tmp_path, offline):
    import torch

    from gsrealblur.metrics import make_scorer

    metric = random_musiq(seed=0)
    weights = tmp_path / "musiq_koniq.pth"
    torch.save(metric.net.state_dict(), weights)
    scorer = make_scorer("auto", str(weights))
    assert scorer.name == "musiq" and scorer.higher_is_better
    photos = [bundled_photo(name, (192, 144)) for name in PHOTOS]
    scores = [scorer.score(p) for p in photos]
    # the file's weights, not pyiqa's random initialisation: the scorer gives the saved network's scores
    np.testing.assert_allclose(scores, [musiq_of(metric, p) for p in photos], rtol=1e-5, atol=1e-4)
    other = random_musiq(seed=1)
    assert abs(musiq_of(other, photos[0]) - scores[0]) > 1e-3, "two random networks agree: the check above proves nothing"
    assert all(np.isfinite(scores)) and all(0 <= s <= 100 for s in scores) and np.ptp(scores) > 0, scores

    pickled = tmp_path / "musiq_whole_model.pth"
    torch.save(metric.net, pickled)  # a whole pickled module: loading it would run code
    with pytest.raises(ValueError, match=r"score\.weights: .*musiq_whole_model\.pth is not a plain state-dict file.*convert it once"):
        make_scorer("musiq", str(pickled))
    partial = tmp_path / "musiq_partial.pth"
    torch.save({k: v for k, v in metric.net.state_dict().items() if not k.startswith("head.")}, partial)
    with pytest.raises(ValueError, match=r"musiq_partial\.pth does not fit pyiqa's musiq network.*head\.weight"):
        make_scorer("musiq", str(partial))
    assert offline == [], offline


@pytest.mark.slow
def test_musiq_drives_the_score_and_filter_rules(tmp_path, monkeypatch, fast_build):
    """The fast build's demo scene scored again through Snakemake with ``score.weights`` set: the scores are
    MUSIQ's, and ``filter.musiq_min`` (set to their median) rejects exactly the pairs below it as low_quality.
    (Under ``.ci/run`` the fast build is the one the main suite made: conftest's GSREALBLUR_TEST_SHARED.)"""
    import torch

    assert Path(SNAKEMAKE).parent == Path(sys.executable).parent, (SNAKEMAKE, sys.executable)  # the extras env's Snakemake
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    work = copy_build(fast_build, tmp_path)
    before = pd.read_parquet(work / "results/scenes/demo/scores.parquet")
    assert (before.quality_scorer != "musiq").all(), before.quality_scorer.unique()
    edit_config(work, "score.weights", "models/musiq_koniq.pth")
    (work / "models").mkdir()
    torch.save(random_musiq(seed=0).net.state_dict(), work / "models" / "musiq_koniq.pth")
    assert set(planned_jobs(work, "results/scenes/demo/scores.parquet")) <= {"score", "merge_shards"}  # the scores only, none upstream
    run_snakemake(work, "results/scenes/demo/scores.parquet")
    scores = pd.read_parquet(work / "results/scenes/demo/scores.parquet")
    assert len(scores) >= 4 and (scores.quality_scorer == "musiq").all(), scores[["index", "quality", "quality_scorer"]]
    assert np.isfinite(scores.quality).all() and scores.quality.between(0, 100).all(), scores.quality.tolist()
    median = float(scores.quality.median())
    assert (scores.quality < median).any() and (scores.quality >= median).any(), scores.quality.tolist()

    edit_config(work, "filter.musiq_min", median)
    run_snakemake(work, "results/scenes/demo/pairs.parquet")
    pairs = pd.read_parquet(work / "results/scenes/demo/pairs.parquet").set_index("index")
    for row in scores.itertuples():
        reasons = str(pairs.loc[row.index, "reasons"] or "").split()
        assert ("low_quality" in reasons) == (row.quality < median), (row.index, row.quality, median, reasons)
    assert pairs.loc[scores.loc[scores.quality >= median, "index"], "kept"].all()


# --------------------------------------------------------------------------------------------------
# YOLOv8 (ultralytics): dynamic_bank.weights + dynamic_bank.architecture


# Run in a child process, so that in this one ultralytics is first imported by YoloDetector, as in the rule (it
# decides at import whether it is online: the detector must have switched that off before).
YOLO_BUILD = """
import sys, torch
from ultralytics import YOLO
torch.manual_seed(0)
model = YOLO("yolov8n.yaml", task="detect")  # ultralytics' bundled yaml, randomly initialised: no download
with torch.no_grad():  # random class biases: each stride's top class differs, dynamic (cat) or not (mouse, remote)
    for branch in model.model.model[-1].cv3:
        torch.nn.init.normal_(branch[-1].bias, mean=-2.0, std=1.5)
torch.save(model.model.state_dict(), sys.argv[1] + "/yolov8n.state_dict.pt")
torch.save({"model": model.model, "train_args": {}, "version": "8.4.190"}, sys.argv[1] + "/yolov8n.pt")  # as ultralytics saves
"""


@pytest.fixture(scope="module")
def yolo_files(tmp_path_factory) -> Path:
    """``yolov8n.state_dict.pt`` (a random YOLOv8-n's state dict) and ``yolov8n.pt`` (the same model pickled whole,
    the form of ultralytics' own checkpoints)."""
    need("ultralytics", load=False)  # not imported here: see YOLO_BUILD
    out = tmp_path_factory.mktemp("yolo")
    env = dict(os.environ, YOLO_OFFLINE="1", YOLO_CONFIG_DIR=str(out / "ultralytics_config"), TORCH_HOME=str(out / "torch_home"))
    proc = subprocess.run([sys.executable, "-c", YOLO_BUILD, str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_yolov8_from_a_state_dict_finds_only_the_dynamic_classes_inside_the_image(tmp_path, offline, yolo_files):
    from gsrealblur.deblur.bank_rule import run_dynamic_bank
    from gsrealblur.deblur.detect import DYNAMIC_CLASSES, YoloDetector
    from gsrealblur.io import read_image

    weights = yolo_files / "yolov8n.state_dict.pt"
    detector = YoloDetector(weights, min_score=0.05, architecture="yolov8n.yaml")
    assert detector.name == "yolov8:yolov8n.state_dict.pt"
    folder = photo_pairs(tmp_path / "photos")
    classes, unrestricted = set(), set()
    for name in PHOTOS:
        image = read_image(folder / "blurry" / f"{name}.png")
        height, width = image.shape[:2]
        found = detector(image)
        assert found, f"{name}: a random YOLOv8 at min_score 0.05 finds nothing (the weights did not load?)"
        for det in found:
            x, y, w, h = det.box
            assert 0 <= x and 0 <= y and w >= 0 and h >= 0 and x + w <= width and y + h <= height, (name, det)
            assert det.score >= 0.05
        classes |= {det.class_id for det in found}
        bgr = np.ascontiguousarray((image[..., ::-1] * 255).astype(np.uint8))
        unrestricted |= {int(c) for c in detector.model.predict(bgr, conf=0.05, verbose=False)[0].boxes.cls.tolist()}
    assert classes and classes <= set(DYNAMIC_CLASSES), sorted(classes - set(DYNAMIC_CLASSES))
    assert unrestricted - set(DYNAMIC_CLASSES), unrestricted  # the same network, not asked for the nine, finds others

    # the rule's own path: a paired folder in dynamic_bank.extra, the state dict and the architecture from the config
    settings = {"weights": str(weights), "architecture": "yolov8n.yaml", "min_score": 0.05, "min_size": 8,
                "extra": [{"name": "photos", "blurry": str(folder / "blurry"), "sharp": str(folder / "sharp")}]}
    bank = run_dynamic_bank(None, settings, tmp_path / "bank")
    assert len(bank) and (bank.detector == "yolov8:yolov8n.state_dict.pt").all() and bank.class_id.isin(list(DYNAMIC_CLASSES)).all()
    assert ((bank.x >= 0) & (bank.y >= 0) & (bank.x + bank.width <= 320) & (bank.y + bank.height <= 240)).all()
    summary = json.loads((tmp_path / "bank" / "summary.json").read_text())
    assert summary["detector_classes"] == [DYNAMIC_CLASSES[c] for c in sorted(DYNAMIC_CLASSES)]
    assert offline == [], offline  # no online check, no font or weights download


def test_yolov8_refuses_an_ultralytics_pickle_and_weights_of_another_architecture(offline, yolo_files):
    from gsrealblur.deblur.detect import YoloDetector

    with pytest.raises(ValueError, match=r"dynamic_bank\.weights: .*yolov8n\.pt is not a plain state-dict file.*"
                                         r"ultralytics .pt.*YOLO\('yolov8n\.pt'\)\.model\.float\(\)\.state_dict\(\)"):
        YoloDetector(yolo_files / "yolov8n.pt", architecture="yolov8n.yaml")
    weights = yolo_files / "yolov8n.state_dict.pt"
    with pytest.raises(ValueError, match=r"yolov8n\.state_dict\.pt does not fit the yolov8s\.yaml network"):
        YoloDetector(weights, architecture="yolov8s.yaml")
    with pytest.raises(FileNotFoundError, match=r"dynamic_bank\.architecture 'no_such_model\.yaml'"):
        YoloDetector(weights, architecture="no_such_model.yaml")
    with pytest.raises(ValueError, match="never a URL"):
        YoloDetector(weights, architecture="https://example.org/yolov8n.yaml")
    assert offline == [], offline


# --------------------------------------------------------------------------------------------------
# LPIPS (lpips): evaluate.lpips_weights


def random_lpips(seed: int = 0):
    """lpips' AlexNet LPIPS with a random trunk and random non-negative linear layers (as trained ones are)."""
    torch = need("torch")
    lpips = need("lpips")
    torch.manual_seed(seed)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        net = lpips.LPIPS(net="alex", pretrained=False, pnet_rand=True, verbose=False)
    with torch.no_grad():
        for lin in net.lins:
            lin.model[-1].weight.abs_()
    return net.eval()


def test_lpips_from_a_local_file_without_any_download_fills_the_evaluation(tmp_path, offline):
    import torch

    from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate
    from gsrealblur.io import write_image
    from gsrealblur.metrics import Lpips

    net = random_lpips(seed=0)
    weights = tmp_path / "lpips_alex.pth"
    torch.save(net.state_dict(), weights)
    lp = Lpips(weights, "cpu")
    a, b = bundled_photo("astronaut", (128, 96)), bundled_photo("coffee", (128, 96))
    assert lp(a, a) == pytest.approx(0.0, abs=1e-7)
    d = lp(a, b)
    with torch.no_grad():
        t = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]  # noqa: E731
        expected = float(net(t(a), t(b), normalize=True))
    assert d > 0 and d == pytest.approx(expected, rel=1e-5)  # the file's trunk and linear layers, not a fresh random net
    with torch.no_grad():
        assert abs(float(random_lpips(seed=1)(t(a), t(b), normalize=True)) - d) > 1e-4

    # the file inside the lpips wheel holds the linear layers only: without the ImageNet trunk it is refused
    lin_only = Path(need("lpips").__file__).parent / "weights" / "v0.1" / "alex.pth"
    with pytest.raises(ValueError, match=r"evaluate\.lpips_weights: .*alex\.pth does not fit .*trunk and linear layers.*net\.slice1\.0\.weight"):
        Lpips(lin_only, "cpu")

    sharp = bundled_photo("chelsea", (128, 96))
    write_image(tmp_path / "sharp" / "a.png", sharp)
    write_image(tmp_path / "blurry" / "a.png", np.clip(sharp * 0.8, 0, 1))
    bench = [{"name": "known", "blurry": str(tmp_path / "blurry"), "sharp": str(tmp_path / "sharp"), "protocol": "plain"}]
    settings = EvaluateSettings(benchmarks=bench, device="cpu", save_outputs=False, lpips_weights=str(weights))
    from test_stage_outputs import _identity_checkpoint

    table = evaluate(_identity_checkpoint(tmp_path / "m.pt"), settings, tmp_path / "metrics.parquet", tmp_path / "summary.parquet",
                     tmp_path / "summary.md").set_index("method")
    from gsrealblur.io import read_image

    expected = lp(read_image(tmp_path / "blurry" / "a.png"), read_image(tmp_path / "sharp" / "a.png"))
    assert table.loc["input", "lpips"] == pytest.approx(expected, rel=1e-5) and expected > 0
    assert table.loc["nafnet", "lpips"] == pytest.approx(expected, rel=1e-4)  # the identity model changes nothing
    summary = pd.read_parquet(tmp_path / "summary.parquet").set_index("method")
    assert summary.loc["nafnet", "lpips"] == pytest.approx(expected, rel=1e-4)
    row = next(line for line in (tmp_path / "summary.md").read_text().splitlines() if line.startswith("| nafnet"))
    assert row.split("|")[-2].strip() == f"{expected:.3f}", row  # the LPIPS column holds the number, not '-'
    assert offline == [], offline


# --------------------------------------------------------------------------------------------------
# gsplat: imports on the CPU without compiling, and its pure-torch reference helpers agree with ours

CPU_IMPORT_CHECK = """
import sys, torch
attempts = []
class RecordBackend:  # gsplat.cuda._backend is the module that compiles gsplat's CUDA kernels (nvcc) when imported
    def find_spec(self, name, path=None, target=None):
        if name == "gsplat.cuda._backend":
            attempts.append(name)
            raise ImportError("gsplat's CUDA backend must not be imported on the CPU")
        return None
sys.meta_path.insert(0, RecordBackend())
import gsplat
from gsplat.cuda import _torch_impl
from gsrealblur.splat.native import build_dir, native_available
from gsrealblur.splat.rasterize import rasterize
from gsrealblur.tensors import pick_backend
assert pick_backend("auto", torch.device("cpu"), "train_3dgs.backend") == "torch"
n = 8
means = torch.randn(n, 3) * 0.3 + torch.tensor([0.0, 0.0, 3.0])
quats, scales = torch.randn(n, 4), torch.full((n, 3), 0.2)
K = torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]])
img, alpha, _ = rasterize(means, quats, scales, torch.full((n,), 0.8), torch.rand(n, 3), torch.eye(4)[None], K, 32, 24, backend="auto")
assert img.shape == (1, 24, 32, 3) and float(alpha.max()) > 0.5
print("gsplat", gsplat.__version__, "backend imports:", len(attempts), "native:", native_available(), build_dir().name)
"""


def test_gsplat_imports_on_the_cpu_without_compiling_and_auto_renders_with_the_torch_rasterizer():
    """In a fresh process with gsplat installed (and, on this machine, a CUDA toolkit that gsplat would compile
    with): importing gsplat and rendering CPU tensors with ``backend="auto"`` never imports gsplat's CUDA
    backend; the project's native kernel is built for this environment's torch, in a folder of its own (the
    main .venv's build is for torch 2.13.0)."""
    torch = need("torch")
    need("gsplat", load=False)
    proc = subprocess.run([sys.executable, "-c", CPU_IMPORT_CHECK], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "backend imports: 0 " in proc.stdout, proc.stdout
    assert f"native: True py{sys.version_info.major}{sys.version_info.minor}_torch{torch.__version__.split('+')[0]}_" in proc.stdout, proc.stdout


def test_gsplat_reference_helpers_agree_with_ours():
    """On random float64 inputs: quaternion -> rotation and (quaternion, scale) -> covariance
    (``_quat_to_rotmat``, ``_quat_scale_to_covar_preci``), EWA projection (``_fully_fused_projection``:
    means2d, depths, conics, and ``_world_to_cam`` + ``_persp_proj``: the unfiltered 2D covariance), real
    SH of degrees 0-3 (``_spherical_harmonics``) and the DC colour convention (``exporter.sh2rgb``) agree
    with ``gsrealblur.splat`` to rtol 1e-10, atol 1e-12 (measured: rotations and covariances identical, means2d
    within 1.2e-13 px, conics 8e-14 relative, SH 1.6e-15); a PLY that
    ``gsplat.export_splats`` writes reads back through our ``load_ply`` bit for bit."""
    torch = need("torch")
    need("gsplat")
    from gsplat import export_splats
    from gsplat.cuda import _torch_impl as ref
    from gsplat.exporter import sh2rgb

    from gsrealblur.splat.ply import load_ply
    from gsrealblur.splat.rasterize import project_gaussians, quat_scale_to_covar, quat_to_rotmat
    from gsrealblur.splat.sh import eval_sh, rgb_to_sh0

    close = lambda a, b: torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)  # noqa: E731
    g = torch.Generator().manual_seed(0)
    n, dt = 500, torch.float64
    quats = torch.randn(n, 4, generator=g, dtype=dt)
    scales = torch.rand(n, 3, generator=g, dtype=dt) * 0.5 + 0.01
    close(quat_to_rotmat(quats), ref._quat_to_rotmat(quats))
    covars = quat_scale_to_covar(quats, scales)
    close(covars, ref._quat_scale_to_covar_preci(quats, scales, compute_preci=False)[0])

    # two cameras looking at a cloud in front of them, some Gaussians behind the first or outside the view
    means = torch.randn(n, 3, generator=g, dtype=dt) * torch.tensor([2.0, 1.5, 1.0], dtype=dt) + torch.tensor([0.0, 0.0, 3.0], dtype=dt)
    means[:20, 2] = -1.0  # behind the cameras
    from gsrealblur.geometry.lie import viewmat

    views = [viewmat(torch.eye(3, dtype=dt), torch.zeros(3, dtype=dt)),
             viewmat(ref._quat_to_rotmat(torch.tensor([0.98, 0.05, -0.15, 0.1], dtype=dt)), torch.tensor([0.2, -0.1, 0.3], dtype=dt))]
    viewmats = torch.stack([v.to(dt) for v in views])
    Ks = torch.tensor([[[120.0, 0, 80.5], [0, 118.0, 59.5], [0, 0, 1]], [[100.0, 0, 64.0], [0, 100.0, 48.0], [0, 0, 1]]], dtype=dt)
    width, height, eps2d, near, far = 160, 120, 0.3, 0.01, 1e10
    means2d, cov2d, det_raw, depths, valid = project_gaussians(means, covars, viewmats, Ks, width, height, eps2d, near, far)
    radii, means2d_ref, depths_ref, conics_ref, _ = ref._fully_fused_projection(means, covars, viewmats, Ks, width, height, eps2d, near, far)
    means_c, covars_c = ref._world_to_cam(means, covars, viewmats)
    _, cov2d_ref = ref._persp_proj(means_c, covars_c, Ks, width, height)
    assert valid.sum() > 0.8 * valid.numel() and (~valid).any()
    assert torch.equal(valid, (depths_ref > near) & (depths_ref < far))
    close(depths, depths_ref)
    close(means2d[valid], means2d_ref[valid])
    eye = torch.eye(2, dtype=dt)
    close((cov2d - eps2d * eye)[valid], cov2d_ref[valid])
    close(det_raw[valid], (cov2d_ref[..., 0, 0] * cov2d_ref[..., 1, 1] - cov2d_ref[..., 0, 1] * cov2d_ref[..., 1, 0])[valid])
    det = cov2d[..., 0, 0] * cov2d[..., 1, 1] - cov2d[..., 0, 1] ** 2
    conics = torch.stack([cov2d[..., 1, 1] / det, -cov2d[..., 0, 1] / det, cov2d[..., 0, 0] / det], dim=-1)
    close(conics[valid], conics_ref[valid])
    assert (radii[valid].sum(-1) > 0).any()

    dirs = torch.randn(n, 3, generator=g, dtype=dt) * 2.0  # not unit: both normalise
    coeffs = torch.randn(n, 16, 3, generator=g, dtype=dt)
    for degree in range(4):
        k = (degree + 1) ** 2
        close(eval_sh(degree, coeffs[:, :k], dirs), ref._spherical_harmonics(degree, dirs, coeffs[:, :k]))
        close(eval_sh(degree, coeffs, dirs), ref._spherical_harmonics(degree, dirs, coeffs))  # higher bases ignored
    rgb = torch.rand(n, 3, generator=g, dtype=dt)
    close(sh2rgb(rgb_to_sh0(rgb)), rgb)

    # a scene gsplat exports (raw parameters: log scales, opacity logits, SH degree 3) reads back unchanged
    f32 = torch.float32
    params = {"means": means.to(f32), "scales": torch.log(scales).to(f32), "quats": quats.to(f32),
              "opacities": torch.randn(n, generator=g).to(f32), "sh0": coeffs[:, :1].to(f32).contiguous(), "shN": coeffs[:, 1:].to(f32).contiguous()}
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.ply"
        export_splats(**params, format="ply", save_to=str(path))
        loaded = load_ply(path)
    for key, value in params.items():
        assert torch.equal(loaded[key], value), key


def test_the_extras_keep_the_projects_opencv():
    """ultralytics requires opencv-python, whose cv2/ replaces opencv-python-headless's: it must stay at the project's
    OpenCV 4 (requirements-extras.txt), or the demo's person detector (cv2.HOGDescriptor, gone in OpenCV 5) breaks
    every build in this environment."""
    import cv2

    need("ultralytics", load=False)
    assert int(cv2.__version__.split(".")[0]) == 4 and hasattr(cv2, "HOGDescriptor"), cv2.__version__
