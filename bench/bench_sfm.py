"""Benchmark: reconstruct + estimate_pose wall time and peak memory vs frame count and resolution.

Each configuration runs in its own process (demo capture, extract, then the two timed stages) so that
peak RSS is that configuration's. Writes results/bench/sfm.json (and a Markdown table beside it).

    python bench/bench_sfm.py            # full sweep (about 10 minutes on 2 cores)
    python bench/bench_sfm.py --quick    # one small configuration (a check of the script)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from output import write_results


def one(width: int, height: int, sharp: int, blurry: int, work: Path) -> dict:
    from gsrealblur.capture.demo import DemoSettings, make_demo_capture
    from gsrealblur.capture.frames import ExtractSettings, extract_scene
    from gsrealblur.sfm.reconstruct import SfMSettings, reconstruct_scene
    from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses

    settings = DemoSettings(seed=0, width=width, height=height, sharp_frames=sharp, blurry_frames=blurry, blur_samples=16)
    make_demo_capture(work / "capture", settings, progress=False)
    frames = extract_scene("b", work / "capture/sharp.mp4", work / "capture/blurry.mp4", work / "frames", work / "frames.parquet", ExtractSettings(), progress=False)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    summary = reconstruct_scene("b", frames, work / "sfm", work / "cameras.parquet", work / "sharp_poses.parquet", SfMSettings())
    t1 = time.perf_counter()
    poses = estimate_scene_poses("b", frames, work / "sfm", work / "poses.parquet", work / "bu", RegisterSettings())
    t2 = time.perf_counter()
    return {
        "width": width, "height": height, "sharp_frames": sharp, "blurry_frames": blurry,
        "reconstruct_s": t1 - t0, "estimate_pose_s": t2 - t1, "estimate_pose_s_per_frame": (t2 - t1) / blurry,
        "matching": summary["matching"], "mapper": summary["mapper"], "registered": summary["registered"],
        "blurry_registered": int((poses.status == "registered").sum()), "stage_timings": summary["timings"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "rss_before_stages_mb": rss0 / 1024,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one small configuration (a check of the script, not a measurement)")
    parser.add_argument("--one", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        w, h, s, b, work = args.one
        print(json.dumps(one(int(w), int(h), int(s), int(b), Path(work))))
        return
    configs = [(320, 240, 20, 10), (320, 240, 40, 10), (320, 240, 80, 10), (160, 120, 40, 10), (640, 480, 40, 10)]
    if args.quick:
        configs = [(192, 144, 24, 4)]
    import tempfile

    rows = []
    for w, h, s, b in configs:
        with tempfile.TemporaryDirectory() as tmp:
            out = subprocess.run([sys.executable, __file__, "--one", str(w), str(h), str(s), str(b), tmp], capture_output=True, text=True)
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
                raise SystemExit(f"configuration {w}x{h} {s} frames failed")
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(f"{w}x{h} {s:3d} sharp: reconstruct {row['reconstruct_s']:6.1f} s ({row['matching']}), estimate_pose {row['estimate_pose_s']:5.1f} s, peak {row['peak_rss_mb']:.0f} MB", flush=True)
    result = {"benchmark": "sfm", "quick": args.quick, "machine": {"cpus": os.cpu_count(), "platform": platform.platform()}, "rows": rows}
    write_results("sfm", result, ["size", "sharp frames", "matching", "reconstruct (s)", "estimate_pose (s/frame)", "peak RSS (MB)"],
                  [f"| {r['width']}x{r['height']} | {r['sharp_frames']} | {r['matching']} | {r['reconstruct_s']:.1f} | {r['estimate_pose_s_per_frame']:.2f} | {r['peak_rss_mb']:.0f} |" for r in rows])


if __name__ == "__main__":
    main()
