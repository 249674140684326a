"""Render the sharp counterpart of every refined blurry frame at full resolution, with its coverage map
and an inspection image (red = blurry frame, cyan = render: aligned content looks grey, misalignment
shows colour fringes). Renders run on the stage's ``device`` (auto = CUDA when available) with gsplat on
CUDA when it imports, else the project's rasterizer; ``renders.parquet`` records both per frame."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..geometry import quat_to_rotmat
from ..geometry.lie import viewmat
from ..io import RENDERS_SCHEMA, atomic_dir, read_image, write_image, write_table
from ..tensors import describe_device, pick_backend, pick_device, set_torch_threads
from .scene import Camera, FrozenScene

log = logging.getLogger(__name__)



def anaglyph(blurry: np.ndarray, render: np.ndarray) -> np.ndarray:
    """Red channel from the blurry frame's grey, green and blue from the render's grey."""
    g = lambda x: 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]  # noqa: E731
    return np.stack([g(blurry), g(render), g(render)], axis=-1)


def render_scene(scene: str, refined: pd.DataFrame, poses_initial: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, out_dir: str | Path,
                 table_path: str | Path, backend: str = "auto", num_threads: int = 1, device: str = "auto") -> pd.DataFrame:
    """Render every non-skipped frame of ``refined`` at its pose; ``backend`` / ``device`` are the config's
    ``render.backend`` / ``render.device``, ``num_threads`` torch's CPU threads (the job's granted threads)."""
    set_torch_threads(num_threads)
    torch_device = pick_device(device, "render.device")
    backend = pick_backend(backend, torch_device, "render.backend")
    where = describe_device(torch_device)
    log.info("scene %s: rendering on %s, rasterizer %s, %d torch threads", scene, where, backend, torch.get_num_threads())
    out_dir = Path(out_dir)
    cam = cameras.iloc[0]
    frozen = None
    paths = dict(zip(poses_initial["index"], poses_initial.undistorted_path))
    rows = []
    with atomic_dir(out_dir) as tmp:
        for sub in ("sharp", "alpha", "inspect"):
            (tmp / sub).mkdir()
        for _, fr in refined.sort_values("index").iterrows():
            if fr.status == "skipped":
                continue
            if frozen is None:
                frozen = FrozenScene(ply, Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)), backend, torch_device)
            rot = torch.from_numpy(quat_to_rotmat([fr.qw, fr.qx, fr.qy, fr.qz])).float()
            t = torch.tensor([fr.tx, fr.ty, fr.tz], dtype=torch.float32)
            with torch.no_grad():  # every Gaussian; BPR's culled scene (FrozenScene.visible_from) renders the same image
                render, alpha = frozen.render(viewmat(rot, t))
            render, alpha = render.cpu().numpy(), alpha.cpu().numpy()
            blurry = read_image(paths[fr["index"]])
            name = fr["name"]
            write_image(tmp / "sharp" / name, render)
            write_image(tmp / "alpha" / name, alpha)
            write_image(tmp / "inspect" / name, anaglyph(blurry, render))
            rows.append({"scene": scene, "index": int(fr["index"]), "name": name, "pose_status": fr.status, "flags": fr["flags"], "blurry_path": paths[fr["index"]],
                         "sharp_path": str(out_dir / "sharp" / name), "alpha_path": str(out_dir / "alpha" / name),
                         "inspect_path": str(out_dir / "inspect" / name), "coverage": float((alpha > 0.5).mean()), "device": where, "backend": backend})
    table = write_table(pd.DataFrame(rows, columns=RENDERS_SCHEMA.names), table_path, RENDERS_SCHEMA)
    log.info("scene %s: rendered %d sharp counterparts", scene, len(table))
    return table
