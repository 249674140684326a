"""Frame extraction: decode a scene's sharp and blurry inputs (video or image folder) into PNG frames.

Videos are decoded with PyAV and turned upright by their display-matrix rotation, as players show
them. Image folders are read in sorted file-name order (jpg/jpeg/png, EXIF orientation honoured).
Frames are kept by stride and/or a maximum count, optionally downscaled (area filter), scored for
sharpness (variance of the Laplacian of the grey image, 0-255 scale) and, for the sharp capture,
optionally thinned to the sharpest frame of each window. Every ``held_out_every``-th kept sharp frame
(indices 0, n, 2n, ...) is held out of 3DGS training. Same inputs and settings give byte-identical outputs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import av
import cv2
import numpy as np
import pandas as pd

from ..io import FRAMES_SCHEMA, atomic_dir, write_table

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


class CaptureError(RuntimeError):
    """An input capture cannot be used; the message names the file and what to do."""


@dataclass(frozen=True)
class RoleSettings:
    """Frame selection for one capture (config ``extract.sharp`` / ``extract.blurry``)."""

    stride: int = 1  # keep every stride-th frame
    max_frames: int | None = None  # then at most this many, evenly spread
    sharpest_of: int = 1  # keep only the sharpest frame of each window of this many (1 = keep all)


@dataclass(frozen=True)
class ExtractSettings:
    """Config key ``extract``."""

    sharp: RoleSettings = RoleSettings()
    blurry: RoleSettings = RoleSettings()
    downscale: float = 1.0  # divide width and height by this (area filter); 1 = full resolution
    held_out_every: int = 8  # every n-th kept sharp frame is held out; 0 = none

    @classmethod
    def from_config(cls, cfg: dict) -> "ExtractSettings":
        return cls(
            sharp=RoleSettings(**cfg.get("sharp", {})),
            blurry=RoleSettings(**cfg.get("blurry", {})),
            downscale=float(cfg.get("downscale", 1.0)),
            held_out_every=int(cfg.get("held_out_every", 8)),
        )


# --------------------------------------------------------------------------------------------------
# Sources
# --------------------------------------------------------------------------------------------------


def apply_display_rotation(image: np.ndarray, degrees: float) -> np.ndarray:
    """Turn a decoded frame upright: rotate counter-clockwise by ``degrees`` (a multiple of 90).

    ``degrees`` is the display matrix's rotation as FFmpeg's ``av_display_rotation_get`` (and PyAV's
    ``VideoFrame.rotation``) report it: counter-clockwise, e.g. -90 for a phone's portrait video.
    """
    k = int(round(degrees / 90.0)) % 4
    return np.ascontiguousarray(np.rot90(image, k)) if k else image


class FrameSource:
    """A capture: a video file or a folder of images. Iterates (source_index, time_s | None, RGB uint8)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise CaptureError(f"{self.path}: capture not found; fix the path in the scene sheet (config/scenes.tsv)")
        self.is_folder = self.path.is_dir()
        if self.is_folder:
            self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith("."))
            if not self.files:
                raise CaptureError(f"{self.path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)}); point the scene sheet at the folder with the frames")
            self._count = len(self.files)
        else:
            self._count = self._count_video_frames()

    def _open(self) -> av.container.InputContainer:
        try:
            container = av.open(str(self.path))
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            raise CaptureError(f"{self.path}: not a readable video ({exc}); re-export it as mp4/mov or extract its frames to a folder") from exc
        if not container.streams.video:
            container.close()
            raise CaptureError(f"{self.path}: file has no video stream")
        return container

    def _count_video_frames(self) -> int:
        container = self._open()
        try:
            stream = container.streams.video[0]
            count = sum(1 for packet in container.demux(stream) if packet.size)
        except av.error.FFmpegError as exc:
            raise CaptureError(f"{self.path}: video is corrupt ({exc})") from exc
        finally:
            container.close()
        if count == 0:
            raise CaptureError(f"{self.path}: video holds no frames")
        return count

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[tuple[int, float | None, np.ndarray]]:
        if self.is_folder:
            first_shape = None
            for i, file in enumerate(self.files):
                data = cv2.imread(str(file), cv2.IMREAD_COLOR)  # applies EXIF orientation
                if data is None:
                    raise CaptureError(f"{file}: not a readable image (corrupt or unsupported); remove or replace it")
                if first_shape is None:
                    first_shape = data.shape
                elif data.shape != first_shape:
                    raise CaptureError(
                        f"{file}: image is {data.shape[1]}x{data.shape[0]} but {self.files[0].name} is "
                        f"{first_shape[1]}x{first_shape[0]}; all frames of a capture must have one size"
                    )
                yield i, None, cv2.cvtColor(data, cv2.COLOR_BGR2RGB)
            return
        container = self._open()
        try:
            stream = container.streams.video[0]
            stream.thread_type = "SLICE"  # deterministic decode
            i = -1
            for i, frame in enumerate(container.decode(stream)):
                rgb = frame.to_ndarray(format="rgb24")
                rgb = apply_display_rotation(rgb, getattr(frame, "rotation", 0) or 0)
                time = float(frame.time) if frame.time is not None else None
                yield i, time, rgb
            if i < 0:
                raise CaptureError(f"{self.path}: video holds no decodable frames")
        except av.error.FFmpegError as exc:
            raise CaptureError(f"{self.path}: video is corrupt after frame {i} ({exc}); re-export it") from exc
        finally:
            container.close()

    def first_frame_size(self) -> tuple[int, int]:
        """(width, height) of the first frame, upright."""
        for _, _, rgb in self:
            return rgb.shape[1], rgb.shape[0]
        raise CaptureError(f"{self.path}: no frames")


# --------------------------------------------------------------------------------------------------
# Selection
# --------------------------------------------------------------------------------------------------


def select_indices(count: int, stride: int, max_frames: int | None) -> list[int]:
    """Source indices kept: every ``stride``-th, then at most ``max_frames`` spread evenly (first and last kept)."""
    idx = list(range(0, count, max(1, stride)))
    if max_frames is not None and len(idx) > max_frames:
        pick = np.round(np.linspace(0, len(idx) - 1, max_frames)).astype(int)
        idx = [idx[i] for i in pick]
    return idx


def sharpness(rgb: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (uint8 scale): higher is sharper."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return float(cv2.Laplacian(grey, cv2.CV_64F, ksize=1).var())


def _resize(rgb: np.ndarray, downscale: float) -> np.ndarray:
    if downscale == 1.0:
        return rgb
    h, w = rgb.shape[:2]
    size = (max(1, int(round(w / downscale))), max(1, int(round(h / downscale))))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def _extract_role(source: FrameSource, role: str, sel: RoleSettings, settings: ExtractSettings, out_dir: Path, final_dir: Path, progress: bool) -> list[dict]:
    from tqdm import tqdm

    wanted = select_indices(len(source), sel.stride, sel.max_frames)
    wanted_set = set(wanted)
    window = max(1, sel.sharpest_of)
    rows: list[dict] = []
    pending: list[tuple[int, float | None, np.ndarray, float]] = []

    def flush() -> None:
        if not pending:
            return
        best = max(pending, key=lambda c: c[3]) if window > 1 else None
        for cand in pending if best is None else [best]:
            src_idx, time, rgb, score = cand
            index = len(rows)
            name = f"{index:06d}.png"
            path = out_dir / role / name
            path.parent.mkdir(parents=True, exist_ok=True)
            if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
                raise OSError(f"{path}: could not write frame")
            rows.append({
                "role": role, "index": index, "source_index": src_idx, "time": time,
                "path": str(final_dir / role / name), "width": rgb.shape[1], "height": rgb.shape[0],
                "sharpness": score, "held_out": False, "source": str(source.path),
            })
        pending.clear()

    bar = tqdm(total=len(wanted), desc=f"extract {role}", disable=not progress, mininterval=5)
    last = wanted[-1] if wanted else -1
    for src_idx, time, rgb in source:
        if src_idx > last:
            break
        if src_idx not in wanted_set:
            continue
        rgb = _resize(rgb, settings.downscale)
        pending.append((src_idx, time, rgb, sharpness(rgb)))
        if len(pending) >= window:
            flush()
        bar.update(1)
    flush()
    bar.close()
    if role == "sharp" and settings.held_out_every > 0:
        for row in rows:
            row["held_out"] = row["index"] % settings.held_out_every == 0
    return rows


def extract_scene(scene: str, sharp: str | Path, blurry: str | Path, frames_dir: str | Path, table_path: str | Path, settings: ExtractSettings, progress: bool = True) -> pd.DataFrame:
    """Extract both captures of ``scene`` into ``frames_dir/{sharp,blurry}/NNNNNN.png`` and ``table_path``.

    Raises :class:`CaptureError` (naming the file) for unusable input; nothing is left half-written.
    """
    frames_dir, table_path = Path(frames_dir), Path(table_path)
    sources = {"sharp": FrameSource(sharp), "blurry": FrameSource(blurry)}
    sizes = {role: src.first_frame_size() for role, src in sources.items()}
    if sizes["sharp"] != sizes["blurry"]:
        (ws, hs), (wb, hb) = sizes["sharp"], sizes["blurry"]
        kind = "aspect ratio" if ws * hb != wb * hs else "resolution"
        raise CaptureError(
            f"scene '{scene}': sharp capture {sharp} is {ws}x{hs} but blurry capture {blurry} is {wb}x{hb} "
            f"(different {kind}); film both with the same camera settings and orientation"
        )
    with atomic_dir(frames_dir) as tmp:
        rows = []
        for role, sel in (("sharp", settings.sharp), ("blurry", settings.blurry)):
            rows += _extract_role(sources[role], role, sel, settings, tmp, frames_dir, progress)
        table = pd.DataFrame(rows)
        table.insert(0, "scene", scene)
        for role in ("sharp", "blurry"):
            if not (table.role == role).any():
                raise CaptureError(f"scene '{scene}': no {role} frames kept from {sources[role].path}; lower extract.{role}.stride")
    table = write_table(table, table_path, FRAMES_SCHEMA)  # after the frames are in place: the table marks completion
    n = table.role.value_counts()
    log.info("scene %s: %d sharp (%d held out), %d blurry frames", scene, n.get("sharp", 0), int(table.held_out.sum()), n.get("blurry", 0))
    return table


class FrameFileError(RuntimeError):
    """Extracted frame files of a scene that cannot be decoded; the message names them and the fix."""


def unreadable_frames(paths) -> list[str]:
    """The paths among ``paths`` that OpenCV cannot decode (missing, truncated or corrupt files)."""
    return [str(p) for p in paths if cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is None]


def check_frames_readable(scene: str, frames: pd.DataFrame, role: str) -> None:
    """Raise FrameFileError when any ``role`` frame of ``frames`` cannot be decoded."""
    bad = unreadable_frames(frames.loc[frames.role == role, "path"])
    if bad:
        raise FrameFileError(
            f"scene '{scene}': {len(bad)} extracted {role} frame(s) are not readable images (corrupt, truncated or deleted): "
            + ", ".join(bad[:5]) + (" ..." if len(bad) > 5 else "")
            + f"; extract them again: snakemake --forcerun extract (or delete results/scenes/{scene}/frames.parquet) and rerun"
        )
