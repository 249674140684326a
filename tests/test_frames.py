"""Frame extraction from videos and image folders, selection, determinism and bad input."""

import hashlib
import shutil
import struct
import sys
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest

from conftest import LUND, TINY_DEMO, repo_data
from gsrealblur.capture.frames import CaptureError, ExtractSettings, FrameSource, apply_display_rotation, extract_scene, select_indices
from gsrealblur.io import FRAMES_SCHEMA, read_table


def extract(tmp_path, sharp_input, blurry_input, name="s", **cfg):
    return extract_scene(name, sharp_input, blurry_input, tmp_path / name / "frames", tmp_path / name / "frames.parquet", ExtractSettings.from_config(cfg), progress=False)


def tree_digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def write_video(path, frames, fps=30, codec="libx264", pix_fmt="yuv420p", colorspace=None, color_range=None):
    """An mp4 of RGB ``frames``; ``colorspace``/``color_range`` (FFmpeg enum values) are used for the
    RGB->YUV conversion and tagged on the stream, as a phone tags its video."""
    with av.open(str(path), "w", format="mp4") as c:
        s = c.add_stream(codec, rate=Fraction(fps))
        s.height, s.width = frames[0].shape[:2]
        s.pix_fmt = pix_fmt
        s.options = {"crf": "4", "x265-params": "log-level=error"} if codec == "libx265" else {"crf": "10"}
        if colorspace is not None:
            s.codec_context.colorspace = s.codec_context.color_primaries = s.codec_context.color_trc = colorspace
        if color_range is not None:
            s.codec_context.color_range = color_range
        for i, f in enumerate(frames):
            fr = av.VideoFrame.from_ndarray(f, format="rgb24")
            if pix_fmt != "yuv420p" or colorspace is not None or color_range is not None:
                fr = fr.reformat(format=pix_fmt, dst_colorspace=colorspace, dst_color_range=color_range)
            fr.pts = i
            for p in s.encode(fr):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def set_mp4_rotation(path, matrix):
    """Write a display matrix into the mp4's track header (as phones do for portrait video)."""
    data = bytearray(path.read_bytes())
    i = data.find(b"tkhd")
    assert data[i + 4] == 0  # version 0 header
    off = i + 4 + 4 + 20 + 8 + 8
    data[off : off + 36] = struct.pack(">9i", *matrix)
    path.write_bytes(bytes(data))


def test_extract_demo_videos_and_determinism(tiny_demo, tmp_path):
    table = extract(tmp_path, tiny_demo / "sharp.mp4", tiny_demo / "blurry.mp4", held_out_every=4)
    sharp, blurry = table[table.role == "sharp"], table[table.role == "blurry"]
    assert len(sharp) == TINY_DEMO["sharp_frames"] and len(blurry) == TINY_DEMO["blurry_frames"]
    assert sharp.held_out.tolist() == [i % 4 == 0 for i in range(len(sharp))]
    assert not blurry.held_out.any()
    assert (table.width == TINY_DEMO["width"]).all() and (table.height == TINY_DEMO["height"]).all()
    np.testing.assert_allclose(sharp.time.to_numpy(), np.arange(len(sharp)) / 30.0, atol=1e-6)
    # real blur shows in the sharpness score
    assert blurry.sharpness.median() < 0.7 * sharp.sharpness.median()
    assert read_table(tmp_path / "s" / "frames.parquet", FRAMES_SCHEMA).equals(table)
    for p in table.path:
        assert (tmp_path / "s" / "frames").as_posix() in p and cv2.imread(p) is not None
    # same inputs and settings: byte-identical outputs
    again = tmp_path / "again"
    extract(again, tiny_demo / "sharp.mp4", tiny_demo / "blurry.mp4", held_out_every=4)
    assert tree_digest(tmp_path / "s" / "frames") == tree_digest(again / "s" / "frames")
    assert read_table(again / "s" / "frames.parquet", FRAMES_SCHEMA).drop(columns="path").equals(table.drop(columns="path"))


def test_extract_real_image_folder_with_selection_and_downscale(tmp_path):
    lund = repo_data(LUND)  # 19 photos 11.jpg-29.jpg, 800x600
    table = extract(tmp_path, lund, lund, downscale=2, sharp={"stride": 2}, blurry={"max_frames": 4})
    sharp, blurry = table[table.role == "sharp"], table[table.role == "blurry"]
    assert sharp.source_index.tolist() == list(range(0, 19, 2))
    assert blurry.source_index.tolist() == [0, 6, 12, 18]
    assert (table.width == 400).all() and (table.height == 300).all()
    assert table.time.isna().all() and (table.sharpness > 1).all()
    frame = cv2.imread(sharp.path.iloc[1])
    original = cv2.resize(cv2.imread(str(sorted(lund.glob("*.jpg"))[2])), (400, 300), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(frame, original)


def test_sharpest_of_window_keeps_the_sharpest_frame(tmp_path):
    rng = np.random.default_rng(0)
    base = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
    folder = tmp_path / "imgs"
    folder.mkdir()
    sigmas = [3, 0, 2, 1, 0, 3]  # windows of 2: the sharper is index 1, 3, 4
    for i, s in enumerate(sigmas):
        img = cv2.GaussianBlur(base, (0, 0), s) if s else base
        cv2.imwrite(str(folder / f"{i:02d}.png"), img)
    table = extract(tmp_path, folder, folder, sharp={"sharpest_of": 2})
    assert table[table.role == "sharp"].source_index.tolist() == [1, 3, 4]
    assert len(table[table.role == "blurry"]) == 6


def test_select_indices():
    assert select_indices(10, 3, None) == [0, 3, 6, 9]
    assert select_indices(100, 1, 5) == [0, 25, 50, 74, 99]
    assert select_indices(3, 1, 10) == [0, 1, 2]


def test_display_rotation_is_honoured(tmp_path):
    img = np.zeros((48, 64, 3), np.uint8)
    img[:12, :12] = [255, 0, 0]  # red marker top-left
    video = tmp_path / "portrait.mp4"
    write_video(video, [img] * 3)
    set_mp4_rotation(video, [0, 65536, 0, -65536, 0, 0, 0, 0, 1 << 30])  # QuickTime's 90 degrees clockwise
    frames = list(FrameSource(video))
    upright = frames[0][2]
    assert upright.shape == (64, 48, 3)
    assert upright[:10, -10:, 0].mean() > 200 and upright[:10, :10, 0].mean() < 50  # marker now top-right
    np.testing.assert_array_equal(apply_display_rotation(img, -90), np.rot90(img, 3))
    np.testing.assert_array_equal(apply_display_rotation(img, 180), img[::-1, ::-1])


# ------------------------------------------------------------------------------------- decoding at scale

PATCH_COLOURS = np.array([[200, 40, 40], [40, 180, 60], [50, 60, 210], [230, 220, 90],
                          [128, 128, 128], [20, 20, 20], [250, 250, 250], [180, 90, 200]], np.uint8)


def colour_patches(shift=0):
    """2 x 4 flat 32 px patches of saturated and grey colours (a wrong YUV matrix or range shows on them)."""
    img = np.zeros((64, 128, 3), np.uint8)
    for k, colour in enumerate(np.roll(PATCH_COLOURS, shift, axis=0)):
        r, c = divmod(k, 4)
        img[r * 32 : (r + 1) * 32, c * 32 : (c + 1) * 32] = colour
    return img


def patch_centres(rgb):
    return np.array([rgb[r * 32 + 8 : r * 32 + 24, c * 32 + 8 : c * 32 + 24].reshape(-1, 3).mean(0) for r in range(2) for c in range(4)])


@pytest.mark.skipif("libx265" not in av.codecs_available, reason="PyAV's FFmpeg has no libx265 encoder")
@pytest.mark.parametrize("color_range", [1, 2], ids=["limited-range", "full-range"])
def test_10bit_hevc_is_decoded_to_8bit_srgb(tmp_path, color_range):
    """A 10-bit BT.709 HEVC clip, as recent iPhones film it (1 = MPEG/limited, 2 = JPEG/full range)."""
    frames = [colour_patches(i) for i in range(3)]
    video = tmp_path / "hevc10.mp4"
    write_video(video, frames, codec="libx265", pix_fmt="yuv420p10le", colorspace=1, color_range=color_range)
    with av.open(str(video)) as c:
        assert c.streams.video[0].codec_context.pix_fmt == "yuv420p10le"
    table = extract(tmp_path, video, video)
    assert table.source_name.eq("hevc10.mp4").all()
    for row in table[table.role == "sharp"].itertuples():
        png = cv2.imread(row.path, cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint8 and png.shape == (64, 128, 3)  # 8-bit sRGB frames
        got = patch_centres(cv2.cvtColor(png, cv2.COLOR_BGR2RGB))
        assert np.abs(got - patch_centres(frames[row.source_index])).max() < 4  # BT.601 or a wrong range: > 15


class CountingRGB:
    """Counts Frame.rgb conversions (frames are decoded but only the kept ones become RGB)."""

    def __init__(self, monkeypatch):
        from gsrealblur.capture import frames as module

        self.converted, original = [], module.Frame.rgb

        def rgb(frame):
            if frame._rgb is None:
                self.converted.append(frame.source_index)
            return original(frame)

        monkeypatch.setattr(module.Frame, "rgb", rgb)


def test_selection_happens_before_rgb_conversion(tiny_demo, tmp_path, monkeypatch):
    from gsrealblur.capture.frames import sharpness

    # reference: the sharpest of each window of 2 among every 2nd frame, scored on full RGB frames
    rgb = [f for _, _, f in FrameSource(tiny_demo / "sharp.mp4")]
    wanted = select_indices(len(rgb), 2, None)
    reference = [max(pair, key=lambda i: sharpness(rgb[i])) for pair in (wanted[k : k + 2] for k in range(0, len(wanted), 2))]
    counter = CountingRGB(monkeypatch)
    table = extract(tmp_path, tiny_demo / "sharp.mp4", tiny_demo / "blurry.mp4", sharp={"stride": 2, "sharpest_of": 2}, blurry={"max_frames": 2})
    sharp, blurry = table[table.role == "sharp"], table[table.role == "blurry"]
    assert sharp.source_index.tolist() == reference  # ranking on luma picks the frames RGB would
    assert counter.converted == sharp.source_index.tolist() + blurry.source_index.tolist()  # only kept frames became RGB
    assert sharp.sharpness.tolist() == [sharpness(rgb[i]) for i in reference]  # stored score: the kept RGB frame's
    assert table.source_name.eq("sharp.mp4").sum() == len(sharp) and blurry.source_name.eq("blurry.mp4").all()


def heic_folder(tmp_path, images):
    pillow_heif = pytest.importorskip("pillow_heif")
    from PIL import Image

    folder = tmp_path / "heic"
    folder.mkdir()
    for i, img in enumerate(images):
        pillow_heif.from_pillow(Image.fromarray(img)).save(str(folder / f"IMG_{i:04d}.HEIC"), quality=95)
    return folder


def test_heic_folder_is_read(tmp_path):
    from conftest import bundled_photo

    photo = (bundled_photo("astronaut", (128, 96)) * 255).round().astype(np.uint8)
    images = [np.roll(photo, 3 * i, axis=1) for i in range(3)]
    folder = heic_folder(tmp_path, images)
    table = extract(tmp_path, folder, folder)
    sharp = table[table.role == "sharp"]
    assert sharp.source_name.tolist() == ["IMG_0000.HEIC", "IMG_0001.HEIC", "IMG_0002.HEIC"]
    for row in sharp.itertuples():
        got = cv2.cvtColor(cv2.imread(row.path), cv2.COLOR_BGR2RGB).astype(float)
        assert got.shape == (96, 128, 3) and np.abs(got - images[row.source_index]).mean() < 4  # lossy HEVC stills


def test_heic_without_pillow_heif_names_the_package(tmp_path, monkeypatch):
    folder = tmp_path / "heic"
    folder.mkdir()
    (folder / "IMG_0001.HEIC").write_bytes(b"not decoded")
    monkeypatch.setitem(sys.modules, "pillow_heif", None)  # import fails as if it were not installed
    with pytest.raises(CaptureError, match=r"IMG_0001.HEIC: HEIC/HEIF images need the pillow-heif package: pip install 'gsrealblur\[heic\]'"):
        extract(tmp_path, folder, folder)


# ---------------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("content", [b"", b"\x00\x01garbage" * 100])
def test_unreadable_or_empty_video(tmp_path, tiny_demo, content):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(content)
    with pytest.raises(CaptureError, match="bad.mp4"):
        extract(tmp_path, bad, tiny_demo / "blurry.mp4")


def test_folder_without_images(tmp_path, tiny_demo):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no frames here")
    with pytest.raises(CaptureError, match="empty: folder holds no images"):
        extract(tmp_path, empty, tiny_demo / "blurry.mp4")


def test_frames_of_different_sizes_in_one_folder(tmp_path):
    folder = tmp_path / "mixed"
    shutil.copytree(repo_data(LUND), folder)
    cv2.imwrite(str(folder / "16.jpg"), np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(CaptureError, match=r"16.jpg: image is 100x100 but 11.jpg is 800x600"):
        extract(tmp_path, folder, repo_data(LUND))


def test_sharp_and_blurry_of_different_resolution(tmp_path, tiny_demo):
    with pytest.raises(CaptureError, match=r"sharp capture .*lund/images is 800x600 but blurry capture .*blurry.mp4 is 96x72 \(different resolution\)"):
        extract(tmp_path, repo_data(LUND), tiny_demo / "blurry.mp4")
    wide = tmp_path / "wide"
    wide.mkdir()
    cv2.imwrite(str(wide / "a.png"), np.zeros((72, 128, 3), np.uint8))
    with pytest.raises(CaptureError, match="different aspect ratio"):
        extract(tmp_path, tiny_demo / "sharp.mp4", wide)


def test_missing_capture(tmp_path, tiny_demo):
    with pytest.raises(CaptureError, match="nope.mp4: capture not found"):
        extract(tmp_path, tmp_path / "nope.mp4", tiny_demo / "blurry.mp4")


def test_failed_extraction_leaves_earlier_output_intact(tmp_path, tiny_demo):
    extract(tmp_path, tiny_demo / "sharp.mp4", tiny_demo / "blurry.mp4")
    before = tree_digest(tmp_path / "s")
    folder = tmp_path / "corrupt"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((72, 96, 3), 60 * i, np.uint8))
    (folder / "3.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(CaptureError, match="3.png: not a readable image"):
        extract(tmp_path, tiny_demo / "sharp.mp4", folder)
    assert tree_digest(tmp_path / "s") == before
    assert not [p for p in (tmp_path / "s").iterdir() if p.name.startswith(".")]  # no temp leftovers
