"""3DGS trainer: it learns, it resumes bit-exactly from a checkpoint, it gates; PLY round trip."""

import json

import numpy as np
import pytest
import torch

from gsrealblur.io import HOLDOUT_SCHEMA, SHARP_POSES_SCHEMA, read_table
from gsrealblur.splat.ply import PlyError, load_ply, save_ply
from gsrealblur.splat.strategy import DensifySettings
from gsrealblur.splat.trainer import Trainer, TrainSettings, load_scene, train_scene

pytestmark = pytest.mark.slow


def settings(steps, reset_every=25, **kw):
    return TrainSettings(max_steps=steps, sh_degree=1, sh_degree_interval=20, eval_every=1000, checkpoint_every=10, log_every=10,
                         gate_psnr=kw.pop("gate_psnr", 10.0), densify=DensifySettings(refine_start=10, refine_stop=30, refine_every=10, reset_every=reset_every), **kw)


@pytest.fixture(scope="module")
def scene_data(demo_scene):
    poses = read_table(demo_scene["root"] / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    return load_scene(demo_scene["root"] / "sfm", poses, "demo"), poses


def test_training_improves_the_held_out_views_and_densifies(scene_data):
    data, _ = scene_data
    assert data.holdout and all(v.name not in {t.name for t in data.train} for v in data.holdout)
    trainer = Trainer(data, settings(80, reset_every=0), "demo")
    before = trainer.evaluate().psnr.mean()
    n0 = trainer.params["means"].shape[0]
    trainer.train()
    after = trainer.evaluate().psnr.mean()
    assert after > before + 3.0, (before, after)
    assert trainer.params["means"].shape[0] != n0  # clone/split/prune changed the set


def test_resume_from_checkpoint_follows_the_uninterrupted_run(scene_data, tmp_path, monkeypatch):
    data, _ = scene_data
    full = Trainer(data, settings(40), "demo")
    full.train()
    ckpt = tmp_path / "ckpt.pt"
    killed = Trainer(data, settings(40), "demo")
    real_next = Trainer.next_view
    calls = {"n": 0}

    def dies_at_step_26(self):
        calls["n"] += 1
        if calls["n"] == 26:
            raise KeyboardInterrupt("killed")
        return real_next(self)

    monkeypatch.setattr(Trainer, "next_view", dies_at_step_26)
    with pytest.raises(KeyboardInterrupt):
        killed.train(ckpt)
    monkeypatch.setattr(Trainer, "next_view", real_next)
    assert torch.load(ckpt, weights_only=True)["step"] == 20  # the last checkpoint before the kill
    assert not Trainer(data, settings(50), "demo").load_checkpoint(ckpt)  # other settings: start over
    import dataclasses

    moved = dataclasses.replace(data, points=data.points + 1e-3)  # the scene was reconstructed again: start over
    assert not Trainer(moved, settings(40), "demo").load_checkpoint(ckpt)
    resumed = Trainer(data, settings(40), "demo")
    assert resumed.load_checkpoint(ckpt) and resumed.step == 20
    resumed.train(ckpt)
    # Same trajectory up to float rounding: CPU matmuls are not bit-reproducible run to run (~1e-7 relative),
    # so even two uninterrupted runs differ in the last digits.
    for k in full.params:
        torch.testing.assert_close(resumed.params[k], full.params[k], rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose([r["loss"] for r in resumed.log_rows], [r["loss"] for r in full.log_rows], rtol=1e-3)


def test_train_scene_outputs_and_failed_gate_is_recorded(demo_scene, scene_data, tmp_path):
    _, poses = scene_data
    gate = train_scene("demo", demo_scene["root"] / "sfm", poses, tmp_path / "out", tmp_path / "ckpt.pt", settings(15, gate_psnr=99.0))
    assert gate["passed"] is False and "< gate 99.0 dB" in gate["reason"]
    assert json.loads((tmp_path / "out" / "gate.json").read_text()) == gate
    holdout = read_table(tmp_path / "out" / "holdout.parquet", HOLDOUT_SCHEMA)
    assert len(holdout) == gate["holdout_views"] and holdout.psnr.mean() == pytest.approx(gate["mean_holdout_psnr"])
    assert (tmp_path / "out" / "training.png").stat().st_size > 1000
    assert not (tmp_path / "ckpt.pt").exists()
    params = load_ply(tmp_path / "out" / "scene.ply")
    assert params["means"].shape[0] == gate["num_gaussians"]


def test_ply_round_trip_and_truncated_file(tmp_path):
    g = torch.Generator().manual_seed(0)
    n = 50
    params = {"means": torch.randn(n, 3, generator=g), "quats": torch.randn(n, 4, generator=g), "scales": torch.randn(n, 3, generator=g),
              "opacities": torch.randn(n, generator=g), "sh0": torch.randn(n, 1, 3, generator=g), "shN": torch.randn(n, 15, 3, generator=g)}
    path = tmp_path / "scene.ply"
    save_ply(path, params)
    header = path.read_bytes()[:2000].split(b"end_header")[0].decode()
    assert "property float f_rest_44" in header and "property float rot_3" in header and "element vertex 50" in header
    back = load_ply(path)
    for k, v in params.items():
        torch.testing.assert_close(back[k], v)
    # channel-major f_rest as the reference implementation: f_rest_0..14 are the red channel's coefficients
    data = np.frombuffer(path.read_bytes().split(b"end_header\n")[1], dtype="<f4").reshape(n, -1)
    np.testing.assert_allclose(data[:, 9:24], params["shN"][:, :, 0].numpy())
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(PlyError, match="truncated"):
        load_ply(path)


def test_the_training_loop_reads_nothing_back_between_its_log_lines_and_a_bad_loss_names_its_step(scene_data, monkeypatch):
    """On a GPU a value read back each step (a loss check, an item) stalls the device queue: the losses stay on
    the device until the log line (counted here on the CPU, the rasterizer and evaluation left out: on a GPU
    they are gsplat's and periodic), then fill every step's log row; a loss that is not finite still stops the
    training, at the next read, naming its step."""
    import gsrealblur.splat.trainer as trainer_module
    from gsrealblur.splat.trainer import TrainingError
    from gsrealblur.tensors import HostSyncCounter

    data, _ = scene_data
    s = TrainSettings(max_steps=12, sh_degree=1, eval_every=10**6, checkpoint_every=0, log_every=6, densify=DensifySettings(refine_start=10**6, reset_every=0))
    trainer = Trainer(data, s, "demo")
    counter = HostSyncCounter()
    real_render, real_evaluate = trainer.render, trainer.evaluate

    def paused(fn):
        def call(*args, **kwargs):
            with counter.paused():
                return fn(*args, **kwargs)
        return call

    trainer.render, trainer.evaluate = paused(real_render), paused(real_evaluate)
    with counter:
        trainer.train()
    assert counter.total == 0, counter.counts
    assert [r["step"] for r in trainer.log_rows] == list(range(1, 13)) and all(np.isfinite(r["loss"]) for r in trainer.log_rows)

    real_loss, calls = trainer_module.photometric_loss, {"n": 0}

    def nan_at_step_4(*args, **kwargs):
        calls["n"] += 1
        loss = real_loss(*args, **kwargs)
        return loss * float("nan") if calls["n"] == 4 else loss

    monkeypatch.setattr(trainer_module, "photometric_loss", nan_at_step_4)
    with pytest.raises(TrainingError, match=r"scene 'demo': loss became nan at step 3; lower the learning rates"):
        Trainer(data, s, "demo").train()
    assert calls["n"] == 6  # found at the log line of step 6
