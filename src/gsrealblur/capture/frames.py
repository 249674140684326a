"""Frame extraction: decode a scene's sharp and blurry inputs (video or image folder) into PNG frames.

Videos are decoded with PyAV (any bit depth: 10-bit HEVC included, converted to 8-bit sRGB with the
stream's own colour matrix and range) and turned upright by their display-matrix rotation, as players
show them. Image folders are read in sorted file-name order (jpg/jpeg/png, EXIF orientation honoured;
heic/heif through the optional pillow-heif). Frames are kept by stride and/or a maximum count,
optionally downscaled (area filter), scored for sharpness (variance of the Laplacian of the grey image,
0-255 scale) and, for the sharp capture, optionally thinned to the sharpest frame of each window
(ranked on the luma plane). Selection happens before RGB conversion: only kept frames are converted.
Every ``held_out_every``-th kept sharp frame (indices 0, n, 2n, ...) is held out of 3DGS training. Same
inputs and settings give byte-identical outputs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator

import av
import cv2
import numpy as np
import pandas as pd

from ..io import FRAMES_SCHEMA, atomic_dir, write_table

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
HEIF_SUFFIXES = (".heic", ".heif")  # read through pillow-heif (optional extra `heic`)
HEIF_PACKAGE = "pillow-heif"

# FFmpeg transfer characteristics of HDR video (AVCOL_TRC_SMPTE2084 = PQ, AVCOL_TRC_ARIB_STD_B67 = HLG).
HDR_TRANSFERS = {16: "PQ (SMPTE ST 2084)", 18: "HLG (ARIB STD-B67)"}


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
        """From config section ``extract``; a key left out takes the field's default (one source: the dataclass)."""
        from ..config import settings_from_config

        roles = {k: RoleSettings(**cfg[k]) for k in ("sharp", "blurry") if k in cfg}
        rest = {k: v for k, v in cfg.items() if k not in roles}
        s = settings_from_config(cls, rest, "extract", **roles)
        return replace(s, downscale=float(s.downscale), held_out_every=int(s.held_out_every))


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


def read_image_file(path: str | Path) -> np.ndarray:
    """An image file as upright uint8 sRGB RGB (H, W, 3): jpg/png through OpenCV (EXIF orientation
    honoured), HEIC/HEIF through pillow-heif (its orientation honoured, HDR brought to 8 bits)."""
    path = Path(path)
    if path.suffix.lower() in HEIF_SUFFIXES:
        try:
            import pillow_heif
        except ImportError:
            raise CaptureError(
                f"{path}: HEIC/HEIF images need the {HEIF_PACKAGE} package: pip install 'gsrealblur[heic]' "
                f"(or pip install {HEIF_PACKAGE}), or convert the folder to JPEG/PNG"
            ) from None
        from PIL import Image, ImageOps

        pillow_heif.register_heif_opener()  # libheif applies the image's rotation/mirror; EXIF orientation is then 1
        try:
            with Image.open(path) as img:
                return np.asarray(ImageOps.exif_transpose(img).convert("RGB")).copy()
        except (ValueError, OSError, RuntimeError) as exc:
            raise CaptureError(f"{path}: not a readable HEIC image ({exc}); remove or replace it") from exc
    data = cv2.imread(str(path), cv2.IMREAD_COLOR)  # applies EXIF orientation
    if data is None:
        raise CaptureError(f"{path}: not a readable image (corrupt or unsupported); remove or replace it")
    return cv2.cvtColor(data, cv2.COLOR_BGR2RGB)


class Frame:
    """One frame of a capture as decoded, before any RGB conversion: the selection looks at its luma
    and only the frames kept pay for :meth:`rgb`."""

    __slots__ = ("source_index", "time", "source_name", "_video", "_file", "_rgb")

    def __init__(self, source_index: int, time: float | None, source_name: str, video: "av.VideoFrame | None" = None, file: Path | None = None):
        self.source_index, self.time, self.source_name = source_index, time, source_name
        self._video, self._file, self._rgb = video, file, None

    def rgb(self) -> np.ndarray:
        """Upright uint8 sRGB RGB (H, W, 3). Video: converted by FFmpeg with the stream's own matrix
        (BT.601/709/2020) and range, any bit depth (10-bit HEVC included) to 8 bits per channel."""
        if self._rgb is None:
            if self._video is not None:
                rgb = self._video.to_ndarray(format="rgb24")
                self._rgb = apply_display_rotation(rgb, self._video.rotation or 0)
            else:
                self._rgb = read_image_file(self._file)
        return self._rgb

    def luma(self) -> np.ndarray:
        """Upright uint8 grey (H, W): the video's luma plane brought to full range (no chroma is
        converted), or the grey of an image file."""
        if self._video is not None and self._rgb is None:
            return apply_display_rotation(self._video.to_ndarray(format="gray"), self._video.rotation or 0)
        return cv2.cvtColor(self.rgb(), cv2.COLOR_RGB2GRAY)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), upright, without converting the frame."""
        if self._video is None:
            h, w = self.rgb().shape[:2]
            return w, h
        w, h = self._video.width, self._video.height
        return (h, w) if int(round((self._video.rotation or 0) / 90.0)) % 2 else (w, h)


class FrameSource:
    """A capture: a video file or a folder of images.

    :meth:`frames` yields :class:`Frame` objects not yet converted to RGB (only the wanted ones); iterating the
    source yields (source_index, time_s | None, RGB uint8) for every frame.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise CaptureError(f"{self.path}: capture not found; fix the path in the scene sheet (config/scenes.tsv)")
        self.is_folder = self.path.is_dir()
        self.hdr_transfer: str | None = None  # set while decoding a PQ/HLG video
        if self.is_folder:
            suffixes = IMAGE_SUFFIXES + HEIF_SUFFIXES
            self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in suffixes and not p.name.startswith("."))
            if not self.files:
                raise CaptureError(f"{self.path}: folder holds no images ({', '.join(suffixes)}); point the scene sheet at the folder with the frames")
            self._count = len(self.files)
            self._first_shape: tuple[int, ...] | None = None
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

    def _checked_image(self, i: int) -> np.ndarray:
        file = self.files[i]
        rgb = read_image_file(file)
        if self._first_shape is None:
            self._first_shape = rgb.shape if i == 0 else read_image_file(self.files[0]).shape
        if rgb.shape != self._first_shape:
            first = self._first_shape
            raise CaptureError(
                f"{file}: image is {rgb.shape[1]}x{rgb.shape[0]} but {self.files[0].name} is "
                f"{first[1]}x{first[0]}; all frames of a capture must have one size"
            )
        return rgb

    def frames(self, wanted: list[int] | None = None) -> Iterator[Frame]:
        """The frames whose source index is in ``wanted`` (all when None), in order. A video is decoded
        up to the last wanted frame; image files not wanted are never read."""
        wanted_set = None if wanted is None else set(wanted)
        last = None if wanted is None else (max(wanted) if wanted else -1)
        if self.is_folder:
            for i, file in enumerate(self.files):
                if last is not None and i > last:
                    return
                if wanted_set is None or i in wanted_set:
                    frame = Frame(i, None, file.name, file=file)
                    frame._rgb = self._checked_image(i)  # read now: errors name the file in order
                    yield frame
            return
        container = self._open()
        try:
            stream = container.streams.video[0]
            stream.thread_type = "SLICE"  # deterministic decode
            i = -1
            for i, frame in enumerate(container.decode(stream)):
                if i == 0 and frame.color_trc in HDR_TRANSFERS:
                    self.hdr_transfer = HDR_TRANSFERS[frame.color_trc]
                    log.warning("%s: HDR video (%s) is converted to 8-bit RGB without tone mapping: highlights and colours are off; "
                                "film with HDR video off (see docs/capture.md)", self.path, self.hdr_transfer)
                if last is not None and i > last:
                    break
                if wanted_set is None or i in wanted_set:
                    yield Frame(i, float(frame.time) if frame.time is not None else None, self.path.name, video=frame)
            if i < 0:
                raise CaptureError(f"{self.path}: video holds no decodable frames")
        except av.error.FFmpegError as exc:
            raise CaptureError(f"{self.path}: video is corrupt after frame {i} ({exc}); re-export it") from exc
        finally:
            container.close()

    def __iter__(self) -> Iterator[tuple[int, float | None, np.ndarray]]:
        for frame in self.frames():
            yield frame.source_index, frame.time, frame.rgb()

    def first_frame_size(self) -> tuple[int, int]:
        """(width, height) of the first frame, upright (a video's first frame is not converted)."""
        for frame in self.frames([0]):
            return frame.size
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


def grey_sharpness(grey: np.ndarray) -> float:
    """Variance of the Laplacian of a uint8 grey image: higher is sharper."""
    return float(cv2.Laplacian(grey, cv2.CV_64F, ksize=1).var())


def sharpness(rgb: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (uint8 scale): higher is sharper."""
    return grey_sharpness(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))


def downscale_image(image: np.ndarray, downscale: float) -> np.ndarray:
    """``image`` with both sides divided by ``downscale`` (rounded, at least 1 px) by area averaging: how extract
    downscales every frame (``extract.downscale``); the image itself at 1."""
    if downscale == 1.0:
        return image
    h, w = image.shape[:2]
    size = (max(1, int(round(w / downscale))), max(1, int(round(h / downscale))))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def _extract_role(source: FrameSource, role: str, sel: RoleSettings, settings: ExtractSettings, out_dir: Path, final_dir: Path, progress: bool) -> list[dict]:
    """Decode, select and write one capture's frames. Selection (stride, max_frames, sharpest_of) runs
    before RGB conversion: windows are ranked on the downscaled luma, and only kept frames are
    converted, written and scored (``sharpness`` is the kept frame's RGB grey, as before)."""
    from tqdm import tqdm

    wanted = select_indices(len(source), sel.stride, sel.max_frames)
    window = max(1, sel.sharpest_of)
    rows: list[dict] = []

    def keep(frame: Frame) -> None:
        rgb = downscale_image(frame.rgb(), settings.downscale)
        index = len(rows)
        name = f"{index:06d}.png"
        path = out_dir / role / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{path}: could not write frame")
        rows.append({
            "role": role, "index": index, "source_index": frame.source_index, "time": frame.time,
            "path": str(final_dir / role / name), "width": rgb.shape[1], "height": rgb.shape[0],
            "sharpness": sharpness(rgb), "held_out": False, "source": str(source.path), "source_name": frame.source_name,
        })

    bar = tqdm(total=len(wanted), desc=f"extract {role}", disable=not progress, mininterval=5)
    best: tuple[Frame, float] | None = None  # sharpest frame of the current window so far (first one on ties)
    seen = 0
    for frame in source.frames(wanted):
        bar.update(1)
        if window == 1:
            keep(frame)
            continue
        score = grey_sharpness(downscale_image(frame.luma(), settings.downscale))
        if best is None or score > best[1]:
            best = (frame, score)
        seen += 1
        if seen == window:
            keep(best[0])
            best, seen = None, 0
    if best is not None:
        keep(best[0])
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
