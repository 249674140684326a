"""Frame extraction from videos and image folders, selection, determinism and bad input."""

import hashlib
import shutil
import struct
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest

from conftest import TINY_DEMO, shared_data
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


def write_video(path, frames, fps=30):
    with av.open(str(path), "w", format="mp4") as c:
        s = c.add_stream("libx264", rate=Fraction(fps))
        s.height, s.width = frames[0].shape[:2]
        s.pix_fmt = "yuv420p"
        s.options = {"crf": "10"}
        for i, f in enumerate(frames):
            fr = av.VideoFrame.from_ndarray(f, format="rgb24")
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
    kermit = shared_data("kermit")
    table = extract(tmp_path, kermit, kermit, downscale=2, sharp={"stride": 2}, blurry={"max_frames": 4})
    sharp, blurry = table[table.role == "sharp"], table[table.role == "blurry"]
    assert sharp.source_index.tolist() == [0, 2, 4, 6, 8, 10]
    assert blurry.source_index.tolist() == [0, 3, 7, 10]
    assert (table.width == 320).all() and (table.height == 240).all()
    assert table.time.isna().all() and (table.sharpness > 1).all()
    frame = cv2.imread(sharp.path.iloc[1])
    original = cv2.resize(cv2.imread(str(sorted(kermit.glob("*.jpg"))[2])), (320, 240), interpolation=cv2.INTER_AREA)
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
    shutil.copytree(shared_data("kermit"), folder)
    cv2.imwrite(str(folder / "kermit005.jpg"), np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(CaptureError, match=r"kermit005.jpg: image is 100x100 but kermit000.jpg is 640x480"):
        extract(tmp_path, folder, shared_data("kermit"))


def test_sharp_and_blurry_of_different_resolution(tmp_path, tiny_demo):
    with pytest.raises(CaptureError, match=r"sharp capture .*kermit is 640x480 but blurry capture .*blurry.mp4 is 96x72 \(different resolution\)"):
        extract(tmp_path, shared_data("kermit"), tiny_demo / "blurry.mp4")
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
