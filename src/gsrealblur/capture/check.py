"""Check a scene's two captures before building: `gsrealblur check-capture SHARP BLURRY` and rule check_capture.

It reads a spread of frames of each capture (a video is sought to ``sample_points`` places, a run of
``run_length`` consecutive frames decoded at each; an image folder is sampled evenly), each converted
straight to a small RGB frame (long side at most ``analysis_side``), and reports per capture: frames,
fps, resolution (upright), rotation, codec, pixel format and bit depth, colour tags, the sharpness
distribution (variance of the Laplacian of the grey frame at the analysis size, as
:func:`gsrealblur.capture.frames.sharpness` scores extracted frames) and the linear-RGB channel means;
between the two, the brightness ratio and the grey-world colour ratio (blurry / sharp). It warns,
each warning saying what to do, when (thresholds in :class:`CheckSettings`, config ``check_capture``):

* the resolution, aspect ratio or orientation differs (``extract`` refuses such a scene);
* the handheld (blurry) pass is more than ``max_exposure_stops`` darker or brighter, or its grey-world
  red/green or blue/green ratio differs by more than ``max_white_balance_shift`` (white balance);
* the "sharp" pass is not clearly sharper (median below ``min_sharpness_ratio`` x the blurry pass's),
  or its median sharpness is below ``min_sharpness`` at the analysis size;
* signs of stabilisation cropping: a similarity transform (tracked corners, RANSAC) between consecutive
  frames whose scale steps jitter from one frame pair to the next by more than ``max_scale_jitter``
  (median of |Δ log scale|). A smooth camera move changes scale smoothly; an electronic stabiliser that
  re-crops each frame does not. It is a heuristic: it cannot prove stabilisation, nor rule it out. A
  smooth 30 fps pan measures about 0.02%, the demo's sparse sweep 0.05%, a re-crop of +-1% about 0.9%.
  Not measured on frames under 320 px (too few features) nor on image folders;
* HDR video (PQ/HLG), which is converted to 8 bits without tone mapping;
* a sharp pass that cannot give a model (:func:`view_geometry`): fewer than ``min_sharp_frames`` frames to train
  3DGS on once ``extract`` has selected its frames and held some out; neighbouring sampled sharp frames that share
  fewer than ``min_overlap_matches`` verified SIFT matches (judged only where the samples are at most two kept
  frames apart, i.e. on short passes: farther apart, frames in between may still chain); or too little parallax:
  no pair of sampled sharp frames whose matches depart from the best homography by ``min_parallax_px`` (90th
  percentile, at the analysis size). A homography maps all matches of a camera that only turns, or of a flat or
  distant scene, so SfM cannot triangulate it. Pure pans, tripod sweeps and views of a wall trip it.

Nothing here changes what the build does: the report is for the person who filmed the scene.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from ..io import atomic_path, srgb_to_linear
from .frames import HDR_TRANSFERS, CaptureError, FrameSource, apply_display_rotation, grey_sharpness, read_image_file

log = logging.getLogger(__name__)

LUMA_709 = np.array([0.2126, 0.7152, 0.0722])

# FFmpeg's colour enums (libavutil/pixfmt.h) as names, for the report.
COLORSPACES = {0: "rgb", 1: "bt709", 2: "unspecified", 4: "fcc", 5: "bt470bg", 6: "smpte170m", 7: "smpte240m", 9: "bt2020nc", 10: "bt2020c"}
TRANSFERS = {1: "bt709", 2: "unspecified", 4: "gamma22", 5: "gamma28", 6: "smpte170m", 8: "linear", 13: "srgb", 14: "bt2020-10", 15: "bt2020-12",
             16: "smpte2084 (PQ, HDR)", 18: "arib-std-b67 (HLG, HDR)"}
PRIMARIES = {1: "bt709", 2: "unspecified", 5: "bt470bg", 6: "smpte170m", 9: "bt2020", 12: "p3-d65 (Display P3)"}
RANGES = {0: "unspecified", 1: "limited", 2: "full"}
EXIF_ROTATION = {1: 0, 2: 0, 3: 180, 4: 180, 5: -90, 6: -90, 7: 90, 8: 90}  # EXIF orientation -> degrees counter-clockwise


@dataclass(frozen=True)
class CheckSettings:
    """Config key ``check_capture`` (defaults: workflow/schemas/config.schema.yaml)."""

    sample_points: int = 16  # places sampled per capture (a video is sought there)
    run_length: int = 3  # consecutive frames decoded at each place (>= 3 for the stabilisation check)
    analysis_side: int = 960  # frames are analysed with their long side at most this (area filter)
    max_exposure_stops: float = 0.5  # warn when |log2(blurry / sharp linear brightness)| exceeds this
    max_white_balance_shift: float = 0.1  # warn when blurry/sharp red/green or blue/green differs from 1 by more
    min_sharpness_ratio: float = 1.25  # warn when sharp median sharpness < this x blurry median
    min_sharpness: float = 10.0  # warn when the sharp pass's median sharpness (analysis size) is below this
    max_scale_jitter: float = 0.004  # warn when consecutive scale steps differ by more (median |Δ log scale|)
    min_sharp_frames: int = 20  # warn when the sharp pass gives fewer frames to train 3DGS on (after extract's selection and held-out split)
    min_overlap_matches: int = 40  # warn when neighbouring sharp frames share fewer geometrically verified matches
    min_parallax_px: float = 2.0  # warn when no pair of sampled sharp frames departs from a homography by this much (p90, analysis size)

    @classmethod
    def from_config(cls, cfg: dict | None) -> "CheckSettings":
        known = set(cls.__dataclass_fields__)
        unknown = set(cfg or {}) - known
        if unknown:
            raise ValueError(f"check_capture: unknown keys {sorted(unknown)}")
        return cls(**(cfg or {}))


# --------------------------------------------------------------------------------------------------
# Reading a spread of frames
# --------------------------------------------------------------------------------------------------


def _analysis_size(width: int, height: int, side: int) -> tuple[int, int]:
    scale = min(1.0, side / max(width, height))
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


def _name(table: dict, value) -> str:
    try:
        value = int(value)
    except (TypeError, ValueError):
        return str(value)
    return table.get(value, str(value))


def _video_info(path: Path, settings: CheckSettings) -> tuple[dict, list[list[np.ndarray]]]:
    """Metadata of a video and runs of consecutive small RGB frames (upright) spread over it."""
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError, ValueError) as exc:
        raise CaptureError(f"{path}: not a readable video ({exc}); re-export it as mp4/mov or extract its frames to a folder") from exc
    with container:
        if not container.streams.video:
            raise CaptureError(f"{path}: file has no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        cc = stream.codec_context
        rate = stream.average_rate or stream.guessed_rate
        fps = float(rate) if rate else None
        tb = float(stream.time_base) if stream.time_base else None
        duration = float(stream.duration * stream.time_base) if stream.duration and tb else (container.duration / 1e6 if container.duration else None)
        frames = int(stream.frames or 0)
        estimated = frames == 0
        if estimated:
            frames = int(round(duration * fps)) if duration and fps else len(FrameSource(path))  # else count packets
        try:
            fmt = av.VideoFormat(cc.pix_fmt)
            bit_depth = max(c.bits for c in fmt.components)
        except (ValueError, TypeError):
            bit_depth = None
        small = _analysis_size(cc.width, cc.height, settings.analysis_side)
        run = max(1, settings.run_length)
        first: dict = {}

        def take(frame: av.VideoFrame) -> np.ndarray:
            if not first:
                first.update(rotation=float(frame.rotation or 0), colorspace=frame.colorspace, range=frame.color_range,
                             transfer=frame.color_trc, primaries=frame.color_primaries)
            rgb = frame.reformat(width=small[0], height=small[1], format="rgb24", interpolation="AREA").to_ndarray()
            return apply_display_rotation(rgb, frame.rotation or 0)

        runs: list[list[np.ndarray]] = []
        method = "seek"
        try:
            long_video = frames > settings.sample_points * run * 2 and bool(tb and stream.duration)
            if long_video:  # seek to each place, decode a run of frames from the keyframe there
                start = stream.start_time or 0
                seen = set()
                for k in range(settings.sample_points):
                    target = start + int(stream.duration * (k + 0.5) / settings.sample_points)
                    container.seek(target, stream=stream, backward=True, any_frame=False)
                    got: list[np.ndarray] = []
                    key = None
                    for frame in container.decode(stream):
                        if key is None:
                            key = frame.pts
                            if key in seen:
                                break
                        got.append(take(frame))
                        if len(got) == run:
                            break
                    if got:
                        seen.add(key)
                        runs.append(got)
            if len(runs) < max(2, settings.sample_points // 2):  # short video, or few keyframes: decode through
                if long_video:
                    container.seek(stream.start_time or 0, stream=stream, backward=True, any_frame=False)
                method, runs = "sequential", []
                if frames <= settings.sample_points * run:  # a short video: every frame (one run of them all)
                    wanted = {i: 0 if run > 1 else i for i in range(max(1, frames))}
                else:  # runs that do not overlap, spread evenly
                    starts = np.round(np.linspace(0, frames - run, settings.sample_points)).astype(int).tolist()
                    wanted = {s + j: s for s in starts for j in range(run)}
                by_start: dict[int, list[np.ndarray]] = {}
                for i, frame in enumerate(container.decode(stream)):
                    if i in wanted:
                        by_start.setdefault(wanted[i], []).append(take(frame))
                    if i >= max(wanted):
                        break
                runs = [by_start[s] for s in sorted(by_start)]
        except av.error.FFmpegError as exc:
            raise CaptureError(f"{path}: video is corrupt ({exc}); re-export it") from exc
        if not runs:
            raise CaptureError(f"{path}: video holds no decodable frames")
    rotation = first.get("rotation", 0.0)
    w, h = (cc.height, cc.width) if int(round(rotation / 90.0)) % 2 else (cc.width, cc.height)
    transfer = first.get("transfer")
    info = {
        "kind": "video", "frames": frames, "frames_estimated": estimated, "fps": fps, "duration_s": duration,
        "width": w, "height": h, "coded_width": cc.width, "coded_height": cc.height, "rotation_deg": rotation,
        "codec": cc.name, "profile": cc.profile, "pixel_format": cc.pix_fmt, "bit_depth": bit_depth,
        "colorspace": _name(COLORSPACES, first.get("colorspace")), "color_range": _name(RANGES, first.get("range")),
        "transfer": _name(TRANSFERS, transfer), "primaries": _name(PRIMARIES, first.get("primaries")),
        "hdr": HDR_TRANSFERS.get(int(transfer)) if transfer is not None else None, "sampling": method,
    }
    return info, runs


def _folder_info(path: Path, settings: CheckSettings) -> tuple[dict, list[list[np.ndarray]]]:
    """Metadata of an image folder and single-frame runs of small RGB frames spread over it."""
    source = FrameSource(path)
    files = source.files
    first = read_image_file(files[0])
    h, w = first.shape[:2]
    small = _analysis_size(w, h, settings.analysis_side)
    picks = sorted(set(np.round(np.linspace(0, len(files) - 1, min(len(files), settings.sample_points * settings.run_length))).astype(int).tolist()))
    runs = [[cv2.resize(read_image_file(files[i]) if i else first, small, interpolation=cv2.INTER_AREA)] for i in picks]
    fmt, mode, orientation = files[0].suffix.lower().lstrip("."), None, None
    try:
        from PIL import Image

        if files[0].suffix.lower() in (".heic", ".heif"):
            import pillow_heif

            pillow_heif.register_heif_opener()
        with Image.open(files[0]) as img:
            fmt, mode = (img.format or fmt).lower(), img.mode
            orientation = img.getexif().get(0x0112)
    except Exception:  # metadata only: the frames were read above
        pass
    info = {
        "kind": "images", "frames": len(files), "frames_estimated": False, "fps": None, "duration_s": None,
        "width": w, "height": h, "coded_width": None, "coded_height": None,
        "rotation_deg": float(EXIF_ROTATION.get(int(orientation), 0)) if orientation else 0.0,
        "codec": fmt, "profile": None, "pixel_format": mode, "bit_depth": 16 if mode and "16" in mode else 8,
        "colorspace": None, "color_range": None, "transfer": None, "primaries": None, "hdr": None,
        "sampling": "files", "suffixes": sorted({p.suffix.lower() for p in files}),
    }
    return info, runs


# --------------------------------------------------------------------------------------------------
# Measures
# --------------------------------------------------------------------------------------------------


def similarity_scale(a: np.ndarray, b: np.ndarray, min_inliers: int = 30, min_inlier_share: float = 0.5) -> float | None:
    """Scale of the similarity transform taking grey frame ``a`` to ``b``, or None when the fit is unsure
    (few trackable corners, or a motion a similarity does not explain: parallax).

    Corners of ``a`` (Shi-Tomasi) are tracked into ``b`` with pyramidal Lucas-Kanade, kept where the
    backward track returns within 0.5 px, and a similarity is fitted to them with RANSAC (seeded, so the
    same frames give the same scale). Sub-pixel tracks measure scale to about 0.03% on a 320 px pan,
    blurred or not, where matching ORB keypoints (pixel positions on a pyramid) gave 0.2-0.5%.
    """
    corners = cv2.goodFeaturesToTrack(a, maxCorners=600, qualityLevel=0.005, minDistance=6, blockSize=7)
    if corners is None or len(corners) < min_inliers:
        return None
    lk = {"winSize": (21, 21), "maxLevel": 3, "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.003)}
    tracked, found, _ = cv2.calcOpticalFlowPyrLK(a, b, corners, None, **lk)
    back, found_back, _ = cv2.calcOpticalFlowPyrLK(b, a, tracked, None, **lk)
    good = (found[:, 0] == 1) & (found_back[:, 0] == 1) & (np.linalg.norm((back - corners)[:, 0], axis=1) < 0.5)
    if good.sum() < min_inliers:
        return None
    cv2.setRNGSeed(0)
    matrix, inliers = cv2.estimateAffinePartial2D(corners[good], tracked[good], method=cv2.RANSAC, ransacReprojThreshold=1.0, maxIters=2000, confidence=0.999, refineIters=10)
    if matrix is None or inliers is None or int(inliers.sum()) < max(min_inliers, min_inlier_share * good.sum()):
        return None
    return float(math.hypot(matrix[0, 0], matrix[1, 0]))


def _percentiles(values) -> dict | None:
    if len(values) == 0:
        return None
    v = np.asarray(values, float)
    p = np.percentile(v, [5, 25, 50, 75, 95])
    return {"p5": float(p[0]), "p25": float(p[1]), "median": float(p[2]), "p75": float(p[3]), "p95": float(p[4]), "mean": float(v.mean()), "n": int(len(v))}


_SRGB_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0)  # uint8 sRGB -> linear, as a look-up table
STABILISATION_SIDE = 640  # frames for the similarity fits: long side at most this (precise enough, fast)
STABILISATION_MIN_SIDE = 320  # below this, too few and too coarse features to judge a scale to 0.1%


def _linear_mean(rgb: np.ndarray) -> np.ndarray:
    """Mean linear RGB of a uint8 sRGB frame (per-channel histograms through the sRGB curve)."""
    hist = np.stack([np.bincount(rgb[..., c].ravel(), minlength=256) for c in range(3)])
    return hist @ _SRGB_TO_LINEAR / (rgb.shape[0] * rgb.shape[1])


def _stabilisation_grey(grey: np.ndarray) -> np.ndarray:
    h, w = grey.shape
    if max(h, w) <= STABILISATION_SIDE:
        return grey
    return cv2.resize(grey, _analysis_size(w, h, STABILISATION_SIDE), interpolation=cv2.INTER_AREA)


def _measure(runs: list[list[np.ndarray]], stabilisation: bool) -> dict:
    greys = [[cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in run] for run in runs]
    sharp = [grey_sharpness(g) for run in greys for g in run]
    linear = np.mean([_linear_mean(f) for run in runs for f in run], axis=0)
    out = {
        "sampled_frames": int(sum(len(r) for r in runs)),
        "analysis_size": [int(runs[0][0].shape[1]), int(runs[0][0].shape[0])],
        "sharpness": _percentiles(sharp),
        "linear_rgb_mean": [float(x) for x in linear],
        "linear_brightness": float(linear @ LUMA_709),
    }
    if not stabilisation:
        out["stabilisation"] = {"measured": False, "reason": "image folder (no consecutive video frames)"}
        return out
    if max(runs[0][0].shape[:2]) < STABILISATION_MIN_SIDE:
        out["stabilisation"] = {"measured": False, "reason": f"frames smaller than {STABILISATION_MIN_SIDE} px"}
        return out
    steps, jitter = [], []
    for run in greys:
        run = [_stabilisation_grey(g) for g in run]
        logs = []
        for a, b in zip(run, run[1:]):
            s = similarity_scale(a, b)
            logs.append(None if s is None else math.log(s))
        steps += [abs(x) for x in logs if x is not None]
        jitter += [abs(y - x) for x, y in zip(logs, logs[1:]) if x is not None and y is not None]
    out["stabilisation"] = {
        "measured": bool(jitter), "pairs": len(steps), "step_triples": len(jitter),
        "median_abs_scale_step": float(np.median(steps)) if steps else None,
        "median_scale_jitter": float(np.median(jitter)) if jitter else None,
        "max_scale_jitter": float(np.max(jitter)) if jitter else None,
        **({} if jitter else {"reason": "too few corners tracked between consecutive frames, or motion a similarity does not explain (strong motion blur that changes from frame to frame, parallax), or runs shorter than 3 frames"}),
    }
    return out


def describe_capture(path: str | Path, settings: CheckSettings | None = None, geometry: bool = False) -> dict:
    """Metadata and measures of one capture (video file or image folder); ``geometry``: also its overlap and
    parallax between sampled places (:func:`view_geometry`)."""
    settings = settings or CheckSettings()
    path = Path(path)
    if not path.exists():
        raise CaptureError(f"{path}: capture not found; fix the path (or the scene sheet, config/scenes.tsv)")
    t0 = time.perf_counter()
    info, runs = _folder_info(path, settings) if path.is_dir() else _video_info(path, settings)
    info = {"path": str(path), **info, **_measure(runs, info["kind"] == "video")}
    if geometry:
        info["view_geometry"] = view_geometry(runs)
    info["seconds"] = round(time.perf_counter() - t0, 3)
    return info


# --------------------------------------------------------------------------------------------------
# Can the sharp pass give a model? Frames, overlap and parallax
# --------------------------------------------------------------------------------------------------

GEOMETRY_MIN_SIDE = 160  # below this, SIFT finds too few features to judge overlap or parallax


def kept_sharp_frames(frames: int, extract: dict | None) -> tuple[int, int]:
    """(frames extract keeps of a sharp capture of ``frames`` frames, of which 3DGS trains on) under config
    section ``extract`` (its ``sharp`` stride/max_frames and ``held_out_every``; defaults without one)."""
    from .frames import ExtractSettings, select_indices

    s = ExtractSettings.from_config(dict(extract or {}))
    kept = len(select_indices(frames, s.sharp.stride, s.sharp.max_frames))
    held = len(range(0, kept, s.held_out_every)) if s.held_out_every > 0 else 0
    return kept, kept - held


def _pair_geometry(a: tuple, b: tuple, ratio: float = 0.8) -> dict:
    """Verified matches and parallax between two frames' SIFT (keypoints, descriptors)."""
    (ka, da), (kb, db) = a, b
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return {"matches": 0, "parallax_px": None}
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < ratio * n.distance]
    if len(good) < 8:
        return {"matches": 0, "parallax_px": None}
    pa = np.float32([ka[m.queryIdx].pt for m in good])
    pb = np.float32([kb[m.trainIdx].pt for m in good])
    cv2.setRNGSeed(0)
    _, inliers = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 1.0, 0.999, 5000)
    if inliers is None:
        return {"matches": 0, "parallax_px": None}
    keep = inliers[:, 0].astype(bool)
    pa, pb = pa[keep], pb[keep]
    if len(pa) < 8:
        return {"matches": int(len(pa)), "parallax_px": None}
    homography, _ = cv2.findHomography(pa, pb, cv2.RANSAC, 1.0, maxIters=5000, confidence=0.999)
    if homography is None:
        return {"matches": int(len(pa)), "parallax_px": None}
    mapped = cv2.perspectiveTransform(pa[:, None], homography)[:, 0]
    return {"matches": int(len(pa)), "parallax_px": float(np.percentile(np.linalg.norm(mapped - pb, axis=1), 90))}


def view_geometry(runs: list[list[np.ndarray]]) -> dict:
    """Overlap and parallax between neighbouring sampled places of a capture (the first frame of each run, in
    capture order; every frame of a short video read as one run): SIFT on the grey frame, ratio-tested matches verified by a fundamental matrix (RANSAC, 1 px,
    seeded), and the 90th percentile of their distance to the best homography (RANSAC, 1 px): the parallax."""
    frames = runs[0] if len(runs) == 1 else [run[0] for run in runs]  # one run: a short video read whole
    if len(frames) < 2:
        return {"measured": False, "reason": "fewer than two sampled frames"}
    if max(frames[0].shape[:2]) < GEOMETRY_MIN_SIDE:
        return {"measured": False, "reason": f"frames smaller than {GEOMETRY_MIN_SIDE} px"}
    sift = cv2.SIFT_create(nfeatures=2000)
    features = [sift.detectAndCompute(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), None) for f in frames]
    pairs = [_pair_geometry(a, b) for a, b in zip(features, features[1:])]
    parallax = [p["parallax_px"] for p in pairs if p["parallax_px"] is not None]
    return {"measured": True, "pairs": len(pairs), "matches": [p["matches"] for p in pairs],
            "min_matches": int(min(p["matches"] for p in pairs)),
            "parallax_px": [None if p["parallax_px"] is None else round(p["parallax_px"], 3) for p in pairs],
            "max_parallax_px": float(max(parallax)) if parallax else None}


def _geometry_warnings(sharp: dict, s: CheckSettings, warn) -> None:
    kept, trained = sharp["kept_frames"], sharp["training_frames"]
    if trained < s.min_sharp_frames:
        warn("few_sharp_frames", f"the sharp pass gives {trained} frames to train 3DGS on ({sharp['frames']} in the capture, {kept} kept by "
             f"extract.sharp's stride and max_frames, the rest held out for its quality gate): fewer than {s.min_sharp_frames}, too few views "
             "for a model whose renders cover the blurry frames. Film a longer, slower gimbal pass over the whole scene (30 s or more, "
             "walking along it), or keep more frames (lower extract.sharp.stride, raise extract.sharp.max_frames)")
    geo = sharp.get("view_geometry") or {}
    if not geo.get("measured"):
        return
    if geo["judged_overlap"] and geo["min_matches"] < s.min_overlap_matches:
        worst = int(np.argmin(geo["matches"]))
        warn("little_overlap", f"neighbouring sharp frames share too little of the scene (sampled frames {worst + 1} and {worst + 2} of "
             f"{geo['pairs'] + 1}: {geo['min_matches']} verified matches < {s.min_overlap_matches}): SfM cannot chain them into one model. "
             "Move the gimbal slower and keep the scene in view between frames (each frame should share most of its view with the next), "
             "or keep more frames (lower extract.sharp.stride)")
    top = geo["max_parallax_px"]
    if top is not None and top < s.min_parallax_px:
        warn("little_parallax", f"the sharp pass shows almost no parallax (largest {top:.2f} px from a homography between sampled frames "
             f"< {s.min_parallax_px} px at {sharp['analysis_size'][0]}x{sharp['analysis_size'][1]}): the camera turned on the spot, or the "
             "scene is flat or far away, so SfM cannot triangulate it. Walk the gimbal sideways along or around the scene (move the "
             "camera, don't only turn it), with near and far things in view")


# --------------------------------------------------------------------------------------------------
# Comparison and warnings
# --------------------------------------------------------------------------------------------------


def _orientation(info: dict) -> str:
    return "portrait" if info["height"] > info["width"] else "landscape" if info["width"] > info["height"] else "square"


def _warnings(sharp: dict, blurry: dict, cmp: dict, s: CheckSettings) -> list[dict]:
    out = []

    def warn(code: str, message: str) -> None:
        out.append({"code": code, "message": message})

    size = lambda i: f"{i['width']}x{i['height']}"  # noqa: E731
    if _orientation(sharp) != _orientation(blurry) and "square" not in (_orientation(sharp), _orientation(blurry)):
        warn("orientation", f"the sharp pass is {_orientation(sharp)} ({size(sharp)}) but the blurry pass is {_orientation(blurry)} "
             f"({size(blurry)}): hold the phone the same way for both passes (extract refuses the scene otherwise)")
    elif sharp["width"] * blurry["height"] != blurry["width"] * sharp["height"]:
        warn("aspect_ratio", f"the sharp pass is {size(sharp)} but the blurry pass is {size(blurry)} (different aspect ratio): "
             "film both with the same video format and zoom (extract refuses the scene otherwise)")
    elif (sharp["width"], sharp["height"]) != (blurry["width"], blurry["height"]):
        warn("resolution", f"the sharp pass is {size(sharp)} but the blurry pass is {size(blurry)}: film both at the same "
             "resolution (same camera app and video format; extract refuses the scene otherwise)")
    stops = cmp["exposure_stops"]
    if stops is not None and abs(stops) > s.max_exposure_stops:
        warn("exposure", f"the handheld (blurry) pass is {abs(stops):.2f} stops {'darker' if stops < 0 else 'brighter'} than the "
             f"gimbal (sharp) pass (more than {s.max_exposure_stops}): lock exposure (AE/AF lock, or a camera app with manual "
             "shutter and ISO) and film both passes in the same light")
    wb = cmp["white_balance"]
    if wb and max(abs(wb["red_over_green"] - 1), abs(wb["blue_over_green"] - 1)) > s.max_white_balance_shift:
        warn("white_balance", f"the two passes are white-balanced differently (blurry/sharp grey-world red/green "
             f"{wb['red_over_green']:.3f}, blue/green {wb['blue_over_green']:.3f}; more than {s.max_white_balance_shift:.0%} from 1): "
             "lock white balance (or set a fixed colour temperature) for both passes")
    ratio, sm = cmp["sharpness_ratio"], (sharp["sharpness"] or {}).get("median")
    if ratio is not None and ratio < s.min_sharpness_ratio:
        swapped = " Sharper handheld than gimbal frames: are sharp and blurry swapped in the scene sheet?" if ratio < 1 / s.min_sharpness_ratio else ""
        warn("sharp_not_sharper", f"the sharp pass is not clearly sharper than the blurry pass (median sharpness {sm:.1f} vs "
             f"{blurry['sharpness']['median']:.1f}, ratio {ratio:.2f} < {s.min_sharpness_ratio}): film the sharp pass slower, on a "
             f"gimbal or tripod, with more light (a shorter shutter) and focus locked.{swapped}")
    if sm is not None and sm < s.min_sharpness:
        warn("sharp_low", f"the sharp pass has low sharpness (median {sm:.1f} < {s.min_sharpness} at {sharp['analysis_size'][0]}x"
             f"{sharp['analysis_size'][1]}): out of focus, motion-blurred or a scene without texture; lock focus on the subject, add light")
    for role, info in (("sharp", sharp), ("blurry", blurry)):
        st = info["stabilisation"]
        if st.get("measured") and st["median_scale_jitter"] > s.max_scale_jitter:
            warn(f"stabilisation_{role}", f"signs of stabilisation cropping in the {role} pass: the scale between consecutive frames "
                 f"jitters (median {st['median_scale_jitter']:.2%} change between consecutive steps > {s.max_scale_jitter:.2%}). "
                 "Turn video stabilisation off (iPhone: Settings > Camera > Record Video > Enhanced Stabilization / Action mode off; "
                 "Android: the camera's video stabilisation setting) and film again. A heuristic: it cannot prove stabilisation")
        if info.get("hdr"):
            warn(f"hdr_{role}", f"the {role} pass is HDR video ({info['hdr']}): it is converted to 8-bit RGB without tone mapping, "
                 "so highlights and colours are off; film with HDR video off (iPhone: Settings > Camera > Formats / Record Video > HDR Video)")
    if "kept_frames" in sharp:
        _geometry_warnings(sharp, s, warn)
    return out


def compare(sharp: dict, blurry: dict, settings: CheckSettings) -> dict:
    """Blurry / sharp ratios (brightness, grey-world channels, sharpness) and the warnings."""
    ls, lb = np.array(sharp["linear_rgb_mean"]), np.array(blurry["linear_rgb_mean"])
    ok = bool((ls > 1e-6).all() and (lb > 1e-6).all())
    channel = (lb / ls) if ok else None
    brightness = blurry["linear_brightness"] / sharp["linear_brightness"] if sharp["linear_brightness"] > 1e-6 and blurry["linear_brightness"] > 1e-6 else None
    ms, mb = (sharp["sharpness"] or {}).get("median"), (blurry["sharpness"] or {}).get("median")
    cmp = {
        "brightness_ratio": brightness,
        "exposure_stops": math.log2(brightness) if brightness else None,
        "channel_ratio": [float(x) for x in channel] if channel is not None else None,
        "white_balance": {"red_over_green": float(channel[0] / channel[1]), "blue_over_green": float(channel[2] / channel[1])} if channel is not None else None,
        "sharpness_ratio": ms / mb if ms is not None and mb else None,
    }
    cmp["warnings"] = _warnings(sharp, blurry, cmp, settings)
    return cmp


def check_capture(sharp: str | Path, blurry: str | Path, settings: CheckSettings | None = None, scene: str | None = None,
                  extract: dict | None = None) -> dict:
    """The whole report of one scene's captures (see the module docstring); ``extract``: the scene's config section
    ``extract`` (defaults without one), for how many sharp frames the build keeps."""
    settings = settings or CheckSettings()
    s, b = describe_capture(sharp, settings, geometry=True), describe_capture(blurry, settings)
    s["kept_frames"], s["training_frames"] = kept_sharp_frames(int(s["frames"]), extract)
    geo = s["view_geometry"]
    if geo.get("measured"):  # samples at most two kept frames apart: neighbouring samples must overlap for SfM
        geo["judged_overlap"] = s["kept_frames"] <= 2 * (geo["pairs"] + 1)
    cmp = compare(s, b, settings)
    return {"scene": scene, "sharp": s, "blurry": b, "comparison": {k: v for k, v in cmp.items() if k != "warnings"},
            "warnings": cmp["warnings"], "settings": asdict(settings)}


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------


def _fmt(value, spec: str = ".3g") -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return format(value, spec)
    return str(value)


def _geometry_row(geo: dict | None) -> str:
    if not geo:
        return "n/a"
    if not geo.get("measured"):
        return f"not measured: {geo.get('reason')}"
    top = geo["max_parallax_px"]
    return (f"{geo['min_matches']} verified matches at least between neighbouring samples ({geo['pairs']} pairs"
            f"{'' if geo.get('judged_overlap') else ', too far apart to judge overlap'}), largest parallax "
            f"{'n/a' if top is None else f'{top:.2f} px'}")


def _rows(info: dict) -> list[tuple[str, str]]:
    sh, st = info["sharpness"] or {}, info["stabilisation"]
    fps = f"{info['fps']:.3f}".rstrip("0").rstrip(".") if info["fps"] else "n/a"
    colour = ", ".join(f"{k} {info[k]}" for k in ("colorspace", "color_range", "transfer", "primaries") if info.get(k)) or "n/a"
    stab = (f"median |scale step| {st['median_abs_scale_step']:.3%}, jitter {st['median_scale_jitter']:.3%} ({st['step_triples']} triples)"
            if st.get("measured") else f"not measured: {st.get('reason')}")
    return [
        ("path", info["path"]),
        ("frames", f"{info['frames']}{' (estimated)' if info['frames_estimated'] else ''}" + (f", {info['duration_s']:.2f} s" if info["duration_s"] else "")),
        ("fps", fps),
        ("resolution", f"{info['width']}x{info['height']} upright" + (f" (coded {info['coded_width']}x{info['coded_height']})" if info["coded_width"] else "")),
        ("rotation", f"{info['rotation_deg']:g} deg"),
        ("codec", f"{info['codec']}" + (f" ({info['profile']})" if info.get("profile") else "")),
        ("pixel format", f"{info['pixel_format']}, {info['bit_depth']}-bit" + (f", HDR {info['hdr']}" if info.get("hdr") else "")),
        ("colour tags", colour),
        ("sharpness", f"median {_fmt(sh.get('median'), '.1f')} (p5 {_fmt(sh.get('p5'), '.1f')}, p25 {_fmt(sh.get('p25'), '.1f')}, "
                      f"p75 {_fmt(sh.get('p75'), '.1f')}, p95 {_fmt(sh.get('p95'), '.1f')}) on {info['sampled_frames']} frames at "
                      f"{info['analysis_size'][0]}x{info['analysis_size'][1]} ({info['sampling']})"),
        ("linear RGB mean", ", ".join(f"{x:.4f}" for x in info["linear_rgb_mean"]) + f" (brightness {info['linear_brightness']:.4f})"),
        ("stabilisation", stab),
        ("frames for 3DGS", f"{info['kept_frames']} kept by extract, {info['training_frames']} to train on" if "kept_frames" in info else "n/a"),
        ("overlap, parallax", _geometry_row(info.get("view_geometry"))),
        ("read in", f"{info['seconds']:.2f} s"),
    ]


def _comparison_rows(cmp: dict) -> list[tuple[str, str]]:
    wb = cmp["white_balance"] or {}
    ch = cmp["channel_ratio"]
    return [
        ("brightness ratio", f"{_fmt(cmp['brightness_ratio'], '.3f')} ({_fmt(cmp['exposure_stops'], '+.2f')} stops)"),
        ("channel ratio (R, G, B)", ", ".join(f"{x:.3f}" for x in ch) if ch else "n/a"),
        ("white balance (R/G, B/G)", f"{_fmt(wb.get('red_over_green'), '.3f')}, {_fmt(wb.get('blue_over_green'), '.3f')}"),
        ("sharpness ratio (sharp / blurry)", _fmt(cmp["sharpness_ratio"], ".2f")),
    ]


def to_text(report: dict) -> str:
    title = f"capture check{' of scene ' + report['scene'] if report.get('scene') else ''}"
    lines = [title, "=" * len(title)]
    for role in ("sharp", "blurry"):
        lines.append(f"{role}:")
        lines += [f"  {k:<16} {v}" for k, v in _rows(report[role])]
    lines.append("blurry / sharp:")
    lines += [f"  {k:<33} {v}" for k, v in _comparison_rows(report["comparison"])]
    lines.append(f"warnings: {len(report['warnings'])}" if report["warnings"] else "warnings: none")
    lines += [f"  WARNING [{w['code']}] {w['message']}" for w in report["warnings"]]
    return "\n".join(lines) + "\n"


def to_markdown(report: dict) -> str:
    title = f"# Capture check{' of scene `' + report['scene'] + '`' if report.get('scene') else ''}"
    sharp, blurry = _rows(report["sharp"]), _rows(report["blurry"])
    lines = [title, "", "| | sharp (gimbal) | blurry (handheld) |", "|---|---|---|"]
    lines += [f"| {k} | {a.replace('|', '/')} | {b.replace('|', '/')} |" for (k, a), (_, b) in zip(sharp, blurry)]
    lines += ["", "## Blurry / sharp", "", "| | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in _comparison_rows(report["comparison"])]
    lines += ["", "## Warnings", ""]
    lines += [f"- **{w['code']}**: {w['message']}" for w in report["warnings"]] or ["None."]
    return "\n".join(lines) + "\n"


def write_report(report: dict, json_path: str | Path | None = None, markdown_path: str | Path | None = None) -> None:
    """Write the report as JSON and/or Markdown, each atomically."""
    if json_path:
        with atomic_path(json_path) as tmp:
            tmp.write_text(json.dumps(report, indent=2, sort_keys=False) + "\n")
    if markdown_path:
        with atomic_path(markdown_path) as tmp:
            tmp.write_text(to_markdown(report))
