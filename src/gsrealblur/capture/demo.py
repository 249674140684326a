"""The embedded demo capture: a seeded, exactly rendered static room with real-photo textures.

A room of textured planes plus boxes at several depths (parallax and occlusion), textured with the
photographs that scikit-image bundles, is ray cast through an exact pinhole camera. Two videos are
written, as a phone would film them:

* ``sharp.mp4``: a smooth gimbal-like path sweeping the room (each frame anti-aliased by supersampling);
* ``blurry.mp4``: a handheld path inside the space the sharp path covers; each frame is the mean, in
  linear RGB, of ``blur_samples`` renders along the camera's motion during the exposure, plus shot and
  read noise, then converted to sRGB.

Real-camera effects, each off by default (the settings below give the same bytes as before they existed):

* ``rolling_shutter_ms``: the handheld pass is read out row by row over this many milliseconds (top row first);
  each band of rows (:data:`ROLLING_SHUTTER_BANDS` bands) integrates its own exposure window, shifted along the
  camera shake, of length ``exposure_ms``. The ground truth records the centre row's (the frame's mid) poses. The
  gimbal pass moves slowly and stays global-shutter.
* ``tone_curve``: how linear light becomes the 8-bit values of both videos: ``srgb`` (IEC 61966-2-1), ``gamma22``
  (a pure 2.2 power) or ``filmic`` (a phone-like S-curve that compresses highlights: the ACES fit of Narkowicz,
  then sRGB), see :func:`display`.
* ``highlight_gain``: linear light is multiplied by this before the tone curve and clipped at 1, as a sensor
  saturates: above 1, highlights clip (blow out) in both videos.
* noise and compression already have their settings: ``shot_noise``, ``read_noise`` (linear, before the tone
  curve) and ``crf``.

``ground_truth.parquet`` (schema :data:`gsrealblur.io.GROUND_TRUTH_SCHEMA`) records the intrinsics, the
pose of every sharp frame, and for every blurry frame its mid-exposure pose and its whole exposure
trajectory. Poses are world-to-camera (COLMAP convention), quaternions wxyz, OpenCV camera axes,
pixel centres at (j + 0.5, i + 0.5).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import av
import cv2
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from skimage import data as skdata
from skimage.transform import resize

from ..geometry import blur_length_px, camera_center, look_at, quat_to_rotmat, rotmat_to_quat, so3_exp
from ..geometry.lie import camera_center_torch
from ..io import GROUND_TRUTH_SCHEMA, atomic_path, linear_to_srgb, srgb_to_linear, write_table

log = logging.getLogger(__name__)

# Photographs bundled with scikit-image (no download). Grey ones are tinted.
TEXTURE_NAMES = (
    "astronaut", "coffee", "chelsea", "rocket", "brick", "grass", "gravel", "camera",
    "coins", "immunohistochemistry", "page", "text", "cell",
)


@dataclass
class DemoSettings:
    """Settings of the demo capture (config key ``demo``)."""

    seed: int = 0
    width: int = 320
    height: int = 240
    hfov_deg: float = 60.0
    sharp_frames: int = 60
    blurry_frames: int = 40
    blur_samples: int = 64
    blur_min_px: float = 4.0
    blur_max_px: float = 20.0
    sharp_supersample: int = 2
    shot_noise: float = 0.002
    read_noise: float = 0.002
    fps: float = 30.0
    crf: int = 12
    texture_px_per_m: float = 80.0
    rolling_shutter_ms: float = 0.0  # readout time of the handheld pass, top row to bottom row; 0: global shutter
    exposure_ms: float = 16.0  # the handheld exposure the shake trajectory spans (sets the readout's share of it)
    tone_curve: str = "srgb"  # srgb | gamma22 | filmic (display)
    highlight_gain: float = 1.0  # linear gain before the tone curve; light above 1 clips

    @classmethod
    def from_config(cls, cfg: dict) -> "DemoSettings":
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in cfg.items() if k in known})


# --------------------------------------------------------------------------------------------------
# Scene: textured quads
# --------------------------------------------------------------------------------------------------


@dataclass
class Scene:
    """Axis-aligned textured rectangles. Quad q = {origin + s*edge_u + r*edge_v : s, r in [0, 1]}."""

    origins: torch.Tensor  # (Q, 3)
    edge_u: torch.Tensor  # (Q, 3)
    edge_v: torch.Tensor  # (Q, 3)
    shade: torch.Tensor  # (Q,) Lambertian factor, view independent
    textures: list[torch.Tensor] = field(default_factory=list)  # per quad (3, h, w) linear RGB
    repeats: torch.Tensor | None = None  # (Q, 2) texture repeats along u, v (mirrored tiling)

    @property
    def atlas(self) -> torch.Tensor:
        """All quad textures stacked vertically, (3, Q * side, side)."""
        if getattr(self, "_atlas", None) is None:
            self._atlas = torch.cat(self.textures, dim=1)
        return self._atlas

    @property
    def normals(self) -> torch.Tensor:
        n = torch.cross(self.edge_u, self.edge_v, dim=-1)
        return n / n.norm(dim=-1, keepdim=True)


def _load_textures(rng: np.random.Generator, size: int = 512) -> list[np.ndarray]:
    """The bundled photos as linear-RGB float arrays (size x size x 3), grey ones tinted."""
    out = []
    for name in TEXTURE_NAMES:
        img = getattr(skdata, name)()
        img = img.astype(np.float32) / (255.0 if img.dtype == np.uint8 else max(1.0, float(img.max())))
        if img.ndim == 2:
            tint = 0.55 + 0.45 * rng.random(3)
            img = img[..., None] * tint[None, None, :]
        img = img[..., :3]
        h, w = img.shape[:2]
        side = min(h, w)
        img = img[(h - side) // 2 : (h - side) // 2 + side, (w - side) // 2 : (w - side) // 2 + side]
        img = resize(img, (size, size), anti_aliasing=True, order=1)
        out.append(srgb_to_linear(img).astype(np.float32))
    return out


def _box_faces(center: np.ndarray, size: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    cx, cy, cz = center
    sx, sy, sz = np.asarray(size) / 2
    lo = np.array([cx - sx, cy - sy, cz - sz])
    ex, ey, ez = np.array([2 * sx, 0, 0]), np.array([0, 2 * sy, 0]), np.array([0, 0, 2 * sz])
    return [
        (lo, ex, ey), (lo + ez, ex, ey),  # front (z min), back (z max)
        (lo, ey, ez), (lo + ex, ey, ez),  # left, right
        (lo, ex, ez), (lo + ey, ex, ez),  # top (y min), bottom (y max)
    ]


def build_scene(seed: int, texture_px_per_m: float = 80.0) -> Scene:
    """The demo room for ``seed``: 6 walls and 4 boxes, positions and textures varied by the seed.

    World frame: x right, y down, z forward (the sharp path looks roughly along +z), metres.
    """
    rng = np.random.default_rng(seed)
    textures = _load_textures(rng)
    quads: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    # Room x in [-4, 4], y in [-2.5, 1.5] (floor at y = 1.5), z in [-3, 8].
    x0, x1, y0, y1, z0, z1 = -4.0, 4.0, -2.5, 1.5, -3.0, 8.0
    quads += [
        (np.array([x0, y0, z1]), np.array([x1 - x0, 0, 0]), np.array([0, y1 - y0, 0])),  # back wall
        (np.array([x0, y0, z0]), np.array([x1 - x0, 0, 0]), np.array([0, y1 - y0, 0])),  # wall behind
        (np.array([x0, y0, z0]), np.array([0, y1 - y0, 0]), np.array([0, 0, z1 - z0])),  # left wall
        (np.array([x1, y0, z0]), np.array([0, y1 - y0, 0]), np.array([0, 0, z1 - z0])),  # right wall
        (np.array([x0, y1, z0]), np.array([x1 - x0, 0, 0]), np.array([0, 0, z1 - z0])),  # floor
        (np.array([x0, y0, z0]), np.array([x1 - x0, 0, 0]), np.array([0, 0, z1 - z0])),  # ceiling
    ]
    jitter = lambda s: rng.uniform(-s, s)  # noqa: E731
    boxes = [
        (np.array([-1.7 + jitter(0.2), 0.9, 3.0 + jitter(0.3)]), np.array([1.0, 1.2, 1.0])),
        (np.array([1.3 + jitter(0.2), 1.0, 4.3 + jitter(0.3)]), np.array([1.3, 1.0, 1.2])),
        (np.array([0.1 + jitter(0.3), -0.5, 6.2 + jitter(0.3)]), np.array([0.8, 4.0, 0.8])),  # pillar
    ]
    top_a = boxes[0][0] - np.array([0.0, 0.6 + 0.3, 0.0])
    boxes.append((top_a + np.array([jitter(0.15), 0.0, jitter(0.15)]), np.array([0.6, 0.6, 0.6])))
    for center, size in boxes:
        quads += _box_faces(center, size * (1.0 + rng.uniform(-0.1, 0.1, 3)))
    origins = torch.tensor(np.array([q[0] for q in quads]), dtype=torch.float32)
    eu = torch.tensor(np.array([q[1] for q in quads]), dtype=torch.float32)
    ev = torch.tensor(np.array([q[2] for q in quads]), dtype=torch.float32)
    light = torch.tensor([0.35, -0.8, -0.45])
    light = light / light.norm()
    normals = torch.cross(eu, ev, dim=-1)
    normals = normals / normals.norm(dim=-1, keepdim=True)
    shade = 0.45 + 0.55 * (normals @ light).abs()
    order = rng.permutation(len(quads)) % len(textures)
    tex = [torch.from_numpy(textures[i]).permute(2, 0, 1).contiguous() for i in order]
    tex_side_m = textures[0].shape[0] / texture_px_per_m
    repeats = torch.stack([eu.norm(dim=-1), ev.norm(dim=-1)], dim=-1) / tex_side_m
    return Scene(origins, eu, ev, shade, tex, repeats.clamp(min=0.25))


# --------------------------------------------------------------------------------------------------
# Ray casting
# --------------------------------------------------------------------------------------------------


@dataclass
class RenderResult:
    rgb: torch.Tensor  # (H, W, 3) linear RGB
    depth: torch.Tensor  # (H, W) z-depth in camera frame (inf where nothing is hit)
    quad: torch.Tensor  # (H, W) int64 index of the visible quad (-1 where nothing)
    uv: torch.Tensor  # (H, W, 2) position on that quad in [0, 1]^2


@lru_cache(maxsize=8)
def _pixel_grid(width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Column and row index of every pixel, (H, W) float64 each (shared between renders: never written to)."""
    return torch.meshgrid(torch.arange(width, dtype=torch.float64), torch.arange(height, dtype=torch.float64), indexing="xy")


def camera_rays(rot: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int, offset: tuple[float, float] = (0.5, 0.5)) -> tuple[torch.Tensor, torch.Tensor]:
    """World-space ray origin (3,) and directions (H*W, 3) through pixel positions (j + ox, i + oy)."""
    rot_t = torch.as_tensor(rot, dtype=torch.float64)
    eye = camera_center_torch(rot_t, torch.as_tensor(t, dtype=torch.float64))
    jj, ii = _pixel_grid(width, height)
    x = (jj + offset[0] - K[0, 2]) / K[0, 0]
    y = (ii + offset[1] - K[1, 2]) / K[1, 1]
    dirs_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1).reshape(-1, 3)
    return eye, dirs_cam @ rot_t  # rows: R^T d


def _quad_pixel_boxes(scene: Scene, rot: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int, offset: tuple[float, float]) -> list[tuple[int, int, int, int] | None]:
    """Per quad, the pixel rectangle (i0, i1, j0, j1), end exclusive, outside which no ray can hit it; None when
    no ray can. A quad reaching behind the near plane z = 1e-4 (rays hit nothing nearer) is clipped there
    first; its corners are projected and the rectangle widened by a pixel against rounding."""
    o = scene.origins.double().numpy()
    eu, ev = scene.edge_u.double().numpy(), scene.edge_v.double().numpy()
    corners = np.stack([o, o + eu, o + eu + ev, o + ev], axis=1) @ rot.T + t  # (Q, 4, 3) camera frame, in order
    near = 1e-4
    in_front = corners[..., 2] >= near  # (Q, 4)
    with np.errstate(divide="ignore", invalid="ignore"):  # a quad with a corner behind is clipped and projected below
        us = K[0, 0] * corners[..., 0] / corners[..., 2] + K[0, 2] - offset[0]
        vs = K[1, 1] * corners[..., 1] / corners[..., 2] + K[1, 2] - offset[1]
    boxes: list[tuple[int, int, int, int] | None] = []
    for q, poly in enumerate(corners):
        front = in_front[q]
        if not front.any():
            boxes.append(None)
            continue
        u, v = us[q], vs[q]
        if not front.all():  # Sutherland-Hodgman against z >= near
            kept = []
            for k in range(4):
                a, b = poly[k], poly[(k + 1) % 4]
                if front[k]:
                    kept.append(a)
                if front[k] != front[(k + 1) % 4]:
                    kept.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
            pts = np.array(kept)
            u = K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2] - offset[0]
            v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2] - offset[1]
        j0, j1 = max(0, int(np.floor(u.min())) - 1), min(width, int(np.ceil(u.max())) + 2)
        i0, i1 = max(0, int(np.floor(v.min())) - 1), min(height, int(np.ceil(v.max())) + 2)
        boxes.append((i0, i1, j0, j1) if i0 < i1 and j0 < j1 else None)
    return boxes


RAYCAST_EXTENSION = "gsrealblur_raycast"  # csrc/raycast.cpp (gsrealblur.kernels)


def _nearest_hits_torch(dirs: torch.Tensor, axes: torch.Tensor, num: torch.Tensor, at_uv: torch.Tensor, norm_uv: torch.Tensor,
                        boxes: list[tuple[int, int, int, int] | None], width: int, height: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The nearest hit per pixel, all (pixel, quad) candidates of the quads' pixel boxes at once: ray parameter t
    (inf: none), quad index (-1: none) and the position on it. The reference for ``csrc/raycast.cpp``."""
    pixel_ids, quad_ids = [], []
    for q, box in enumerate(boxes):
        if box is not None:
            i0, i1, j0, j1 = box
            pixel_ids.append((torch.arange(i0, i1)[:, None] * width + torch.arange(j0, j1)[None]).reshape(-1))
            quad_ids.append(torch.full((len(pixel_ids[-1]),), q))
    n_pixels, n_quads = width * height, len(axes)
    tmin = torch.full((n_pixels,), float("inf"))
    quad = torch.full((n_pixels,), -1, dtype=torch.int64)
    uv = torch.zeros(n_pixels, 2)  # position on the visible quad
    if pixel_ids:
        pix, qid = torch.cat(pixel_ids), torch.cat(quad_ids)
        # d . n, d . e_u, d . e_v per candidate, summed in a fixed order (no BLAS kernel whose order varies by CPU)
        d, a = dirs.index_select(0, pix), axes.reshape(n_quads, 9).index_select(0, qid).view(-1, 3, 3)
        proj = d[:, 0, None] * a[:, 0] + d[:, 1, None] * a[:, 1] + d[:, 2, None] * a[:, 2]
        denom = proj[:, 0]
        tt = num.index_select(0, qid) / torch.where(denom.abs() < 1e-9, 1e-9, denom)
        sr = (at_uv.index_select(0, qid) + tt[:, None] * proj[:, 1:]) / norm_uv.index_select(0, qid)
        hit = ((sr >= 0) & (sr <= 1)).all(-1) & (tt > 1e-4)
        tmin.scatter_reduce_(0, pix, torch.where(hit, tt, float("inf")), "amin")  # min is exact: any order gives it
        nearest = hit & (tt == tmin.index_select(0, pix))
        first = torch.full((n_pixels,), n_quads).scatter_reduce_(0, pix, torch.where(nearest, qid, n_quads), "amin")
        quad = torch.where(first < n_quads, first, -1)
        won = (nearest & (qid == first.index_select(0, pix))).nonzero()[:, 0]
        uv.index_copy_(0, pix.index_select(0, won), sr.index_select(0, won))
    return tmin, quad, uv


def _nearest_hits(dirs: torch.Tensor, axes: torch.Tensor, num: torch.Tensor, at_uv: torch.Tensor, norm_uv: torch.Tensor,
                  boxes: list[tuple[int, int, int, int] | None], width: int, height: int, native: bool | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_nearest_hits_torch`'s result, from the native kernel when it is built (``native=None``: when
    available; the same bits either way, tests/test_demo.py) and from the torch path otherwise."""
    from .. import kernels

    if not (kernels.available(RAYCAST_EXTENSION) if native is None else native):
        return _nearest_hits_torch(dirs, axes, num, at_uv, norm_uv, boxes, width, height)
    box_rows = torch.tensor([box if box is not None else (-1, -1, -1, -1) for box in boxes], dtype=torch.int64).reshape(-1, 4)
    return tuple(kernels.load(RAYCAST_EXTENSION).nearest_hits(dirs.contiguous(), axes.contiguous(), num.contiguous(), at_uv.contiguous(),
                                                                 norm_uv.contiguous(), box_rows, height, width))


def render(scene: Scene, rot: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int, offset: tuple[float, float] = (0.5, 0.5),
           native: bool | None = None) -> RenderResult:
    """Ray cast the scene from a world-to-camera pose; exact pinhole, one ray per pixel at ``offset``.

    Each quad is intersected only with the rays of the pixel rectangle its projection covers
    (:func:`_quad_pixel_boxes`); the nearest hit in front of the camera wins (the lowest quad index on a tie).
    ``native``: the intersections by the compiled kernel (True), by torch (False), or the kernel when it is
    built (None); the same image either way."""
    eye, dirs = camera_rays(rot, t, K, width, height, offset)
    eye, dirs = eye.float(), dirs.float()
    normals = scene.normals  # (Q, 3)
    base = eye[None] - scene.origins  # (Q, 3)
    num = -(base * normals).sum(-1)  # (Q,): (origin - eye) . n
    at_uv = torch.stack([(base * scene.edge_u).sum(-1), (base * scene.edge_v).sum(-1)], -1)  # (Q, 2)
    norm_uv = torch.stack([(scene.edge_u**2).sum(-1), (scene.edge_v**2).sum(-1)], -1)  # (Q, 2)
    axes = torch.stack([normals, scene.edge_u, scene.edge_v], dim=-1)  # (Q, 3, 3): columns n, e_u, e_v
    boxes = _quad_pixel_boxes(scene, rot, t, K, width, height, offset)
    tmin, quad, uv = _nearest_hits(dirs, axes, num, at_uv, norm_uv, boxes, width, height, native)
    s_hit, r_hit = uv.unbind(-1)
    nothing = quad < 0
    # One bilinear fetch from a vertical atlas of the quads' textures; mirrored tiling, coordinates kept
    # half a texel inside each tile so neighbouring tiles never bleed into each other.
    reps = scene.repeats[quad.clamp(min=0)]
    u = 1.0 - (torch.remainder(s_hit * reps[:, 0], 2.0) - 1.0).abs()
    v = 1.0 - (torch.remainder(r_hit * reps[:, 1], 2.0) - 1.0).abs()
    atlas = scene.atlas
    n_tiles, side = len(scene.textures), atlas.shape[-1]
    half = 0.5 / side
    u = u.clamp(half, 1 - half)
    v = (quad.clamp(min=0).float() + v.clamp(half, 1 - half)) / n_tiles
    grid = torch.stack([u * 2 - 1, v * 2 - 1], dim=-1)[None, None]
    rgb = F.grid_sample(atlas[None], grid, mode="bilinear", padding_mode="border", align_corners=False)[0, :, 0].T
    rgb = rgb * scene.shade[quad.clamp(min=0)][:, None]
    rgb[nothing] = 0.0
    return RenderResult(
        rgb=rgb.reshape(height, width, 3),
        depth=tmin.reshape(height, width),  # ray parameter t with dirs_cam z = 1: the z-depth
        quad=quad.reshape(height, width),
        uv=uv.reshape(height, width, 2),
    )


# --------------------------------------------------------------------------------------------------
# Camera paths
# --------------------------------------------------------------------------------------------------


def intrinsics(settings: DemoSettings) -> np.ndarray:
    fx = settings.width / 2.0 / np.tan(np.radians(settings.hfov_deg) / 2.0)
    return np.array([[fx, 0.0, settings.width / 2.0], [0.0, fx, settings.height / 2.0], [0.0, 0.0, 1.0]])


def sharp_path(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Gimbal-like smooth sweep: left to right with a slow vertical weave, looking into the room."""
    phase = rng.uniform(0, 2 * np.pi)
    poses = []
    for s in np.linspace(0.0, 1.0, n):
        eye = np.array([-1.6 + 3.2 * s, -0.15 + 0.35 * np.sin(2 * np.pi * 1.5 * s + phase), 0.3 * np.sin(np.pi * s)])
        target = np.array([-0.9 + 1.8 * s, 0.1 + 0.1 * np.cos(2 * np.pi * s + phase), 5.0])
        poses.append(look_at(eye, target))
    return poses


def handheld_path(n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Handheld path inside the sharp path's span: a slower sweep with wobble and jitter."""
    phase = rng.uniform(0, 2 * np.pi)
    poses = []
    for s in np.linspace(0.0, 1.0, n):
        eye = np.array(
            [
                -1.25 + 2.5 * s + rng.normal(0, 0.03),
                -0.15 + 0.22 * np.sin(2 * np.pi * 1.2 * s + phase) + rng.normal(0, 0.03),
                0.25 * np.sin(np.pi * s) + rng.normal(0, 0.03),
            ]
        )
        target = np.array([-0.7 + 1.4 * s + rng.normal(0, 0.1), 0.1 + rng.normal(0, 0.08), 5.0])
        poses.append(look_at(eye, target))
    return poses


def _bezier(ctrl: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Points of the Bézier curve with control points ctrl (k+1, D) at parameters ts."""
    from math import comb

    k = len(ctrl) - 1
    basis = np.stack([comb(k, i) * ts**i * (1 - ts) ** (k - i) for i in range(k + 1)], axis=-1)
    return basis @ ctrl


def exposure_shake(rng: np.random.Generator):
    """Unit-scale camera shake around the mid pose, as a function of time ``ts`` (in exposures, mid-exposure at
    0.5; a rolling shutter's rows also read it before 0 and after 1): the 6-vector offsets (n, 6) [rotation
    3-vector (rad) | camera-centre shift (m)], zero at t = 0.5. The caller scales them to a blur length."""
    order = int(rng.integers(1, 4))  # Bézier order 1-3: straight, curved, S-shaped shake
    ctrl = rng.normal(0, 1, (order + 1, 6))
    ctrl[:, 3:] *= 0.05  # translation small against rotation (which dominates handheld shake)
    centre = _bezier(ctrl, np.array([0.5]))
    return lambda ts: _bezier(ctrl, np.asarray(ts, dtype=float)) - centre


def apply_offset(mid: tuple[np.ndarray, np.ndarray], offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose with the camera rotated by exp(offset[:3]) (in the camera frame) and its centre moved by offset[3:]."""
    rot0, t0 = mid
    centre = camera_center(rot0, t0) + rot0.T @ offset[3:]
    rot = so3_exp(offset[:3]) @ rot0
    return rot, -rot @ centre


def _grid_points(scene: Scene, mid: tuple[np.ndarray, np.ndarray], K: np.ndarray, width: int, height: int, nx: int = 8, ny: int = 6) -> np.ndarray:
    """World points seen at the centres of an nx x ny grid of the mid-exposure view."""
    res = render(scene, mid[0], mid[1], K, width, height)
    eye, dirs = camera_rays(mid[0], mid[1], K, width, height)
    cols = ((np.arange(nx) + 0.5) * width / nx).astype(int)
    rows = ((np.arange(ny) + 0.5) * height / ny).astype(int)
    sel = torch.from_numpy((rows[:, None] * width + cols[None, :]).reshape(-1))
    depth = res.depth.reshape(-1).double()[sel]
    keep = torch.isfinite(depth)
    return (eye[None] + depth[keep][:, None] * dirs[sel[keep]]).numpy()


# --------------------------------------------------------------------------------------------------
# Capture
# --------------------------------------------------------------------------------------------------


def _add_noise(linear: np.ndarray, settings: DemoSettings, rng: np.random.Generator) -> np.ndarray:
    sigma = np.sqrt(settings.shot_noise * np.clip(linear, 0, None) + settings.read_noise**2)
    return linear + rng.normal(0.0, 1.0, linear.shape) * sigma


TONE_CURVES = ("srgb", "gamma22", "filmic")
ROLLING_SHUTTER_BANDS = 16  # rows read out at one time each (a band of height / 16 rows)


def display(linear: np.ndarray, settings: DemoSettings) -> np.ndarray:
    """The camera's encoding of linear light: ``highlight_gain``, clipping at 1 (sensor saturation), then the
    ``tone_curve``; float values in [0, 1]. With the defaults (gain 1, srgb) exactly :func:`gsrealblur.io.linear_to_srgb`."""
    if settings.tone_curve not in TONE_CURVES:
        raise ValueError(f"demo.tone_curve: {settings.tone_curve!r} is not one of {', '.join(TONE_CURVES)}")
    x = linear if settings.highlight_gain == 1.0 else np.clip(linear * settings.highlight_gain, 0.0, 1.0)
    if settings.tone_curve == "gamma22":
        return np.power(np.clip(x, 0.0, 1.0), 1.0 / 2.2)
    if settings.tone_curve == "filmic":  # Narkowicz's ACES fit: lifts shadows less, rolls highlights off
        x = np.clip(x, 0.0, 1.0)
        x = np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)
    return linear_to_srgb(x)


def _to_uint8(linear: np.ndarray, settings: DemoSettings) -> np.ndarray:
    return np.clip(np.round(display(linear, settings) * 255.0), 0, 255).astype(np.uint8)


def rolling_shutter_frame(scene: Scene, mid: tuple[np.ndarray, np.ndarray], shake, ts: np.ndarray, scale: float, K: np.ndarray,
                          width: int, height: int, readout: float, offsets: list[tuple[float, float]],
                          bands: int = ROLLING_SHUTTER_BANDS) -> torch.Tensor:
    """The linear mean of the exposure samples with the rows read out over ``readout`` exposures: a band of rows
    centred at row r sees the shake at times ``ts + (r / height - 0.5) * readout`` (the centre row at ``ts``), each
    band ray cast on its own (its rows of the full image: the intrinsics' cy moved by the band's first row)."""
    acc = torch.zeros(height, width, 3)
    edges = np.linspace(0, height, bands + 1).round().astype(int)
    for r0, r1 in zip(edges[:-1], edges[1:]):
        if r1 <= r0:
            continue
        delay = ((r0 + r1) / 2.0 / height - 0.5) * readout
        K_band = K.copy()
        K_band[1, 2] -= r0
        for t_s, offset in zip(ts, offsets):
            rot, t = apply_offset(mid, scale * shake(np.array([t_s + delay]))[0])
            acc[r0:r1] += render(scene, rot, t, K_band, width, int(r1 - r0), offset).rgb
    return acc / len(ts)


class _VideoWriter:
    """H.264 mp4 through PyAV, single-threaded so the same frames give the same bytes."""

    def __init__(self, path: Path, settings: DemoSettings):
        from fractions import Fraction

        self.container = av.open(str(path), mode="w", format="mp4")
        self.container.metadata.clear()
        self.stream = self.container.add_stream("libx264", rate=Fraction(settings.fps).limit_denominator(1001))
        self.stream.width, self.stream.height = settings.width, settings.height
        self.stream.pix_fmt = "yuv420p"
        self.stream.codec_context.time_base = Fraction(1, 1) / self.stream.codec_context.framerate
        self.count = 0
        self.stream.codec_context.thread_count = 1
        self.stream.options = {"crf": str(settings.crf), "preset": "medium", "threads": "1", "x264-params": "mbtree=0"}  # mbtree made output vary run to run

    def write(self, rgb: np.ndarray) -> None:
        # RGB -> limited-range BT.601 I420 done here (OpenCV, single-threaded and exact) rather than by
        # swscale, whose threaded conversion made the bytes depend on machine load.
        yuv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YUV_I420)
        frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        frame.pts = self.count  # explicit timestamps: without them the encoder's input is not reproducible
        frame.time_base = self.stream.codec_context.time_base
        self.count += 1
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def _pose_row(role: str, index: int, rot: np.ndarray, t: np.ndarray, K: np.ndarray, settings: DemoSettings, blur_px: float, traj: list) -> dict:
    q = rotmat_to_quat(rot)
    return {
        "role": role, "index": index, "width": settings.width, "height": settings.height,
        "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
        "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3], "tx": t[0], "ty": t[1], "tz": t[2],
        "blur_px": blur_px, "trajectory": traj,
    }


def make_demo_capture(out_dir: str | Path, settings: DemoSettings, progress: bool = True) -> pd.DataFrame:
    """Render the demo capture into ``out_dir`` (sharp.mp4, blurry.mp4, ground_truth.parquet).

    Deterministic: the same settings give byte-identical files. Returns the ground-truth table.
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    scene = build_scene(settings.seed, settings.texture_px_per_m)
    K = intrinsics(settings)
    W, H = settings.width, settings.height
    rows = []
    noise_rng = np.random.default_rng(settings.seed + 1)

    with atomic_path(out_dir / "sharp.mp4") as tmp:
        writer = _VideoWriter(tmp, settings)
        ss = max(1, settings.sharp_supersample)
        offsets = [((a + 0.5) / ss, (b + 0.5) / ss) for b in range(ss) for a in range(ss)]
        for i, (rot, t) in enumerate(tqdm(sharp_path(settings.sharp_frames, rng), desc="demo sharp frames", disable=not progress, mininterval=5)):
            img = torch.stack([render(scene, rot, t, K, W, H, o).rgb for o in offsets]).mean(0).numpy()
            writer.write(_to_uint8(_add_noise(img, settings, noise_rng), settings))
            rows.append(_pose_row("sharp", i, rot, t, K, settings, 0.0, []))
        writer.close()

    with atomic_path(out_dir / "blurry.mp4") as tmp:
        writer = _VideoWriter(tmp, settings)
        mids = handheld_path(settings.blurry_frames, rng)
        for i, mid in enumerate(tqdm(mids, desc="demo blurry frames", disable=not progress, mininterval=5)):
            shake = exposure_shake(rng)
            ts = (np.arange(settings.blur_samples) + 0.5) / settings.blur_samples  # sample times, in exposures
            unit = shake(ts)
            target = rng.uniform(settings.blur_min_px, settings.blur_max_px)
            pts = _grid_points(scene, mid, K, W, H)
            scale = 0.01
            for _ in range(3):  # blur length is close to linear in the shake amplitude
                length = blur_length_px(pts, [apply_offset(mid, scale * o) for o in unit], K[0, 0], K[1, 1])
                scale *= target / max(length, 1e-9)
            poses = [apply_offset(mid, scale * o) for o in unit]
            blur = blur_length_px(pts, poses, K[0, 0], K[1, 1])
            offsets = [tuple(rng.uniform(0.0, 1.0, 2)) for _ in poses]  # a pixel offset per sample
            if settings.rolling_shutter_ms > 0:
                img = rolling_shutter_frame(scene, mid, shake, ts, scale, K, W, H, settings.rolling_shutter_ms / settings.exposure_ms, offsets).numpy()
            else:
                acc = torch.zeros(H, W, 3)
                for (rot, t), offset in zip(poses, offsets):
                    acc += render(scene, rot, t, K, W, H, offset).rgb
                img = (acc / len(poses)).numpy()
            writer.write(_to_uint8(_add_noise(img, settings, noise_rng), settings))
            traj = [list(rotmat_to_quat(r)) + list(tt) for r, tt in poses]
            rows.append(_pose_row("blurry", i, mid[0], mid[1], K, settings, blur, traj))
        writer.close()

    table = pd.DataFrame(rows)
    write_table(table, out_dir / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    blur = table.loc[table.role == "blurry", "blur_px"]
    log.info("demo capture: %d sharp, %d blurry frames; blur px min %.1f median %.1f max %.1f", settings.sharp_frames, settings.blurry_frames, blur.min(), blur.median(), blur.max())
    return table


def ground_truth_pose(row: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) world-to-camera from a ground-truth row."""
    return quat_to_rotmat(np.array([row.qw, row.qx, row.qy, row.qz])), np.array([row.tx, row.ty, row.tz])
