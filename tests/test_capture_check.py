"""`gsrealblur check-capture` and rule check_capture: what it reports and when it warns."""

import json
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest
import yaml

from conftest import ROOT, TINY_DEMO, make_workdir, planned_jobs, run_snakemake
from gsrealblur.capture.check import CheckSettings, check_capture, to_markdown, to_text
from gsrealblur.cli import main as cli
from gsrealblur.io import linear_to_srgb, srgb_to_linear
from test_frames import set_mp4_rotation

# The pans are 2D warps of one photo, without parallax by construction: the parallax check is off for them and
# has tests of its own (test_a_pan_without_parallax_..., test_a_sharp_pass_too_short_...).
FAST = CheckSettings(sample_points=6, run_length=3, min_parallax_px=0.0)


def pan_frames(n=30, size=(320, 240), scale_jitter=0.0, seed=0, blur=0.0, gain=(1.0, 1.0, 1.0)):
    """A smooth pan over a bundled photograph (small steps, as 30 fps video), optionally with a random
    per-frame zoom (what a stabiliser's re-crop does), a Gaussian blur and a linear per-channel gain."""
    from skimage import data

    photo = cv2.resize(data.astronaut(), (1024, 1024), interpolation=cv2.INTER_AREA)
    linear = srgb_to_linear(photo / 255.0) * 0.6 + 0.02  # no clipping after a gain up to 1.5
    rng = np.random.default_rng(seed)
    w, h = size
    out = []
    for i in range(n):
        s = 1.0 + rng.uniform(-scale_jitter, scale_jitter)
        cx, cy, hw, hh = 300 + 4.0 * i, 500 + 1.5 * i, 200 / s, 150 / s
        src = np.float32([[cx - hw, cy - hh], [cx + hw, cy - hh], [cx - hw, cy + hh]])
        frame = cv2.warpAffine(linear.astype(np.float32), cv2.getAffineTransform(src, np.float32([[0, 0], [w, 0], [0, h]])), (w, h))
        frame = frame * np.float32(gain)
        if blur:
            frame = cv2.GaussianBlur(frame, (0, 0), blur)
        out.append(np.round(linear_to_srgb(frame) * 255).astype(np.uint8))
    return out


def encode(path, frames, codec="libx264", pix_fmt="yuv420p", gop=None, trc=None):
    with av.open(str(path), "w", format="mp4") as c:
        s = c.add_stream(codec, rate=Fraction(30))
        s.height, s.width = frames[0].shape[:2]
        s.pix_fmt = pix_fmt
        s.options = {"crf": "16", **({"g": str(gop)} if gop else {}), **({"x265-params": "log-level=error"} if codec == "libx265" else {})}
        if trc is not None:
            s.codec_context.color_trc = trc
        for i, f in enumerate(frames):
            fr = av.VideoFrame.from_ndarray(f, format="rgb24")
            fr = fr.reformat(format=pix_fmt) if pix_fmt != "yuv420p" else fr
            fr.pts = i
            for p in s.encode(fr):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


@pytest.fixture(scope="module")
def pans(tmp_path_factory):
    d = tmp_path_factory.mktemp("pans")
    return {
        "sharp": encode(d / "sharp.mp4", pan_frames()),
        "blurry": encode(d / "blurry.mp4", pan_frames(blur=2.0)),
    }


def codes(report):
    return [w["code"] for w in report["warnings"]]


def test_demo_capture_report_and_cli(tiny_demo, tmp_path, capsys):
    report = check_capture(tiny_demo / "sharp.mp4", tiny_demo / "blurry.mp4", scene="demo")
    sharp, blurry = report["sharp"], report["blurry"]
    assert (sharp["frames"], blurry["frames"]) == (TINY_DEMO["sharp_frames"], TINY_DEMO["blurry_frames"])
    assert sharp["fps"] == 30 and (sharp["width"], sharp["height"]) == (TINY_DEMO["width"], TINY_DEMO["height"])
    assert sharp["codec"] == "h264" and sharp["bit_depth"] == 8 and sharp["rotation_deg"] == 0
    assert sharp["sampled_frames"] == TINY_DEMO["sharp_frames"]  # a short video: every frame
    assert report["comparison"]["sharpness_ratio"] > 2 and abs(report["comparison"]["exposure_stops"]) < 0.2
    # filmed as docs/capture.md asks, but only 10 frames: 8 to train on once every 8th is held out (extract's defaults)
    assert (sharp["kept_frames"], sharp["training_frames"]) == (10, 8)
    assert codes(report) == ["few_sharp_frames"] and "gives 8 frames to train 3DGS on" in report["warnings"][0]["message"]
    assert report["warnings"][0]["message"].endswith("raise extract.sharp.max_frames)")
    assert check_capture(tiny_demo / "sharp.mp4", tiny_demo / "blurry.mp4", CheckSettings(min_sharp_frames=8))["warnings"] == []
    text = to_text(report)
    assert "capture check of scene demo" in text and "96x72 upright" in text and "WARNING [few_sharp_frames]" in text
    assert "| sharpness |" in to_markdown(report) and "| frames for 3DGS | 10 kept by extract, 8 to train on | n/a |" in to_markdown(report)

    out = tmp_path / "report"
    rc = cli(["check-capture", str(tiny_demo / "sharp.mp4"), str(tiny_demo / "blurry.mp4"), "--json", f"{out}.json", "--markdown", f"{out}.md", "--strict"])
    assert rc == 1 and "blurry / sharp:" in capsys.readouterr().out  # --strict: a warning fails
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["sharp"]["frames"] == TINY_DEMO["sharp_frames"] and codes(saved) == ["few_sharp_frames"]
    assert (tmp_path / "report.md").read_text().startswith("# Capture check")
    assert cli(["check-capture", str(tiny_demo / "sharp.mp4"), str(tiny_demo / "blurry.mp4"), "--strict"]) == 1


def test_matched_capture_has_no_warning(pans):
    report = check_capture(pans["sharp"], pans["blurry"], FAST)
    assert report["warnings"] == []
    assert report["comparison"]["sharpness_ratio"] > 3
    st = report["sharp"]["stabilisation"]
    assert st["measured"] and st["median_scale_jitter"] < FAST.max_scale_jitter / 2  # a smooth pan: steady scale


def test_exposure_and_white_balance_are_measured_and_warned(pans, tmp_path, capsys):
    darker = encode(tmp_path / "dark.mp4", pan_frames(blur=2.0, gain=(0.6, 0.5, 0.4)))  # -1 stop in green, warmer
    report = check_capture(pans["sharp"], darker, FAST)
    cmp = report["comparison"]
    assert cmp["channel_ratio"] == pytest.approx([0.6, 0.5, 0.4], abs=0.03)  # grey world: the gains themselves
    assert -1.2 < cmp["exposure_stops"] < -0.85
    assert cmp["white_balance"]["red_over_green"] == pytest.approx(1.2, abs=0.04)
    assert cmp["white_balance"]["blue_over_green"] == pytest.approx(0.8, abs=0.04)
    assert codes(report) == ["exposure", "white_balance"]
    messages = " ".join(w["message"] for w in report["warnings"])
    assert "stops darker" in messages and "lock exposure" in messages and "lock white balance" in messages
    # --strict: warnings give exit status 1, and each warning is printed
    assert cli(["check-capture", str(pans["sharp"]), str(darker), "--strict"]) == 1
    printed = capsys.readouterr().out  # the command's settings are the config's: the pan's missing parallax is a third warning
    assert printed.count("WARNING") == 3 and "WARNING [little_parallax]" in printed


def test_sharp_pass_that_is_not_sharp(pans, tmp_path):
    soft = encode(tmp_path / "soft.mp4", pan_frames(blur=1.9))
    report = check_capture(soft, pans["blurry"], FAST)
    assert codes(report) == ["sharp_not_sharper"] and "gimbal or tripod" in report["warnings"][0]["message"]
    swapped = check_capture(pans["blurry"], pans["sharp"], FAST)
    assert codes(swapped) == ["sharp_not_sharper", "sharp_low"] and "swapped" in swapped["warnings"][0]["message"]
    featureless = encode(tmp_path / "flat.mp4", [np.full((240, 320, 3), 120, np.uint8)] * 6)
    assert "sharp_low" in codes(check_capture(featureless, featureless, FAST))


def test_resolution_and_orientation_mismatch(pans, tmp_path):
    small = encode(tmp_path / "small.mp4", [cv2.resize(f, (160, 120), interpolation=cv2.INTER_AREA) for f in pan_frames(n=6, blur=2.0)])
    report = check_capture(pans["sharp"], small, FAST)
    assert codes(report)[0] == "resolution" and "320x240 but the blurry pass is 160x120" in report["warnings"][0]["message"]
    wide = encode(tmp_path / "wide.mp4", [f[:180] for f in pan_frames(n=6, blur=2.0)])
    assert codes(check_capture(pans["sharp"], wide, FAST))[0] == "aspect_ratio"
    portrait = encode(tmp_path / "portrait.mp4", pan_frames(n=6, blur=2.0))
    set_mp4_rotation(portrait, [0, 65536, 0, -65536, 0, 0, 0, 0, 1 << 30])  # a phone held upright
    report = check_capture(pans["sharp"], portrait, FAST)
    assert report["blurry"]["rotation_deg"] == -90 and (report["blurry"]["width"], report["blurry"]["height"]) == (240, 320)
    assert codes(report)[0] == "orientation" and "hold the phone the same way" in report["warnings"][0]["message"]


def test_stabilisation_cropping_is_flagged_on_a_long_video(pans, tmp_path):
    """A 90-frame clip with a keyframe every 10 frames is sought (not decoded through); its scale jitters."""
    jittery = encode(tmp_path / "stabilised.mp4", pan_frames(n=90, scale_jitter=0.02), gop=10)
    report = check_capture(jittery, pans["blurry"], FAST)
    sharp = report["sharp"]
    assert sharp["sampling"] == "seek" and sharp["sampled_frames"] == FAST.sample_points * FAST.run_length
    assert sharp["stabilisation"]["median_scale_jitter"] > 2 * FAST.max_scale_jitter
    (warning,) = [w for w in report["warnings"] if w["code"].startswith("stabilisation")]  # (the longer pan also differs in colour)
    assert warning["code"] == "stabilisation_sharp" and "Turn video stabilisation off" in warning["message"]


def test_10bit_hdr_video_and_image_folder(pans, tmp_path):
    frames = pan_frames(n=6)
    hlg = tmp_path / "hlg.mp4"
    if "libx265" in av.codecs_available:
        encode(hlg, frames, codec="libx265", pix_fmt="yuv420p10le", trc=18)  # tagged HLG, as an iPhone's HDR video
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(pan_frames(n=5, blur=2.0)):
        cv2.imwrite(str(folder / f"IMG_{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    if not hlg.exists():
        pytest.skip("PyAV's FFmpeg has no libx265 encoder")
    report = check_capture(hlg, folder, FAST)
    sharp, blurry = report["sharp"], report["blurry"]
    assert (sharp["codec"], sharp["pixel_format"], sharp["bit_depth"]) == ("hevc", "yuv420p10le", 10)
    assert sharp["hdr"] and "hdr_sharp" in codes(report)
    assert (blurry["kind"], blurry["frames"], blurry["codec"], blurry["fps"]) == ("images", 5, "png", None)
    assert not blurry["stabilisation"]["measured"] and report["comparison"]["sharpness_ratio"] > 2


def test_settings_defaults_have_one_home():
    """CheckSettings' defaults are the schema's defaults and config.yaml's values."""
    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())["properties"]["check_capture"]["properties"]
    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())["check_capture"]
    defaults = CheckSettings().__dict__
    assert {k: v["default"] for k, v in schema.items()} == defaults == config
    with pytest.raises(ValueError, match="unknown keys"):
        CheckSettings.from_config({"sample_point": 3})


@pytest.mark.slow
def test_rule_runs_first_and_feeds_no_stage(tmp_path):
    work = make_workdir(tmp_path, {**{f"demo.{k}": v for k, v in TINY_DEMO.items()}, "extract.held_out_every": 2})  # the tiny demo: seconds
    # no stage needs it: the scene's heavy outputs do not plan it
    assert "check_capture" not in planned_jobs(work, "results/scenes/demo/poses_initial.parquet")
    assert planned_jobs(work)["check_capture"] == 1  # rule all asks for it
    proc = run_snakemake(work, "--cores", "1", "results/scenes/demo/frames.parquet", "results/scenes/demo/capture_check.json")
    log = proc.stdout + proc.stderr
    assert log.index("rule check_capture") < log.index("rule extract")  # priority: it runs as soon as its inputs exist
    report = json.loads((work / "results/scenes/demo/capture_check.json").read_text())
    assert report["scene"] == "demo" and codes(report) == ["few_sharp_frames"]  # the tiny demo's 10 frames, every 2nd held out
    assert "gives 5 frames to train 3DGS on" in report["warnings"][0]["message"]  # the scene's extract settings reached the job
    assert "WARNING" in (work / "results/logs/check_capture/demo.log").read_text()  # and the warning its log
    assert (work / "results/scenes/demo/capture_check.md").exists() and (work / "results/logs/check_capture/demo.log").exists()
    # rerunning it (e.g. a threshold changed) reruns nothing else
    assert planned_jobs(work, "results/scenes/demo/frames.parquet", "results/scenes/demo/capture_check.json", "--forcerun", "check_capture") == {"check_capture": 1}


def test_a_pan_without_parallax_is_warned_and_the_demo_is_not(pans, tiny_demo, tmp_path):
    """A pan over a photo is a homography between any two frames (no parallax: a camera turning on the spot, or a
    wall); the demo's sweep through a 3D scene is not. Measured at 320x240: the pan's largest departure from a
    homography is under 1 px, the demo's several px."""
    from gsrealblur.capture.demo import DemoSettings, make_demo_capture

    settings = CheckSettings(sample_points=6, run_length=3)
    pan = check_capture(pans["sharp"], pans["blurry"], settings)
    geo = pan["sharp"]["view_geometry"]
    assert geo["measured"] and geo["min_matches"] >= 100 and geo["max_parallax_px"] < 1.0
    assert codes(pan) == ["little_parallax"] and "move the camera, don't only turn it" in pan["warnings"][0]["message"]
    demo = tmp_path / "demo"
    make_demo_capture(demo, DemoSettings.from_config({**TINY_DEMO, "width": 320, "height": 240, "sharp_frames": 24, "blurry_frames": 2}), progress=False)
    report = check_capture(demo / "sharp.mp4", demo / "blurry.mp4", settings)
    assert report["sharp"]["view_geometry"]["max_parallax_px"] > 2 * settings.min_parallax_px
    assert "little_parallax" not in codes(report) and "little_overlap" not in codes(report)


def test_a_sharp_pass_too_short_and_too_sparse_for_a_model(tmp_path):
    """Four photos of a street taken metres apart (Lund) as the sharp pass: three to train on once one is held out,
    and neighbours that share too little for SfM to chain them. Each warning says what to film instead."""
    from conftest import LUND, repo_data

    folder = tmp_path / "sharp"
    folder.mkdir()
    files = sorted(repo_data(LUND).glob("*.jpg"))
    for i, f in enumerate(files[::6][:4]):
        cv2.imwrite(str(folder / f"{i:03d}.png"), cv2.resize(cv2.imread(str(f)), (400, 300), interpolation=cv2.INTER_AREA))
    report = check_capture(folder, folder, CheckSettings(min_sharpness_ratio=0.0))
    sharp = report["sharp"]
    assert (sharp["frames"], sharp["kept_frames"], sharp["training_frames"]) == (4, 4, 3)
    geo = sharp["view_geometry"]
    assert geo["measured"] and geo["judged_overlap"] and geo["pairs"] == 3
    assert codes(report) == ["few_sharp_frames", "little_overlap"]
    assert "Film a longer, slower gimbal pass" in report["warnings"][0]["message"]
    assert "Move the gimbal slower" in report["warnings"][1]["message"] and f"< {CheckSettings().min_overlap_matches}" in report["warnings"][1]["message"]
    # the same street, every photo (19, one step apart): enough overlap, and parallax
    whole = check_capture(repo_data(LUND), repo_data(LUND), CheckSettings(min_sharpness_ratio=0.0, min_sharp_frames=16))
    assert whole["sharp"]["view_geometry"]["min_matches"] >= CheckSettings().min_overlap_matches and codes(whole) == []
