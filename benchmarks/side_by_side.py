"""Independent one-core steps one after the other against side by side (``geoloss.parallel``).

    python benchmarks/side_by_side.py --before REV [--step photos scenes structure cost] [--profile book]

Each step is what a chapter runs, at the profile's sizes, computed cold twice — by the library
of commit ``REV`` (a git worktree of it, one step after the other) and by this checkout's (side
by side) — each in a fresh step cache (only the rendered captures or datasets it reads are
shared, made first and not timed), so the two timings do the same work on the same machine in
the same minutes:

* ``photos``: chapter 0.3's SfM of the plain and the rich room's photos (and 1.1's, which
  reads them);
* ``scenes``: the scenes chapter's SfM check of the rich and the plain lab;
* ``structure``: the structure-based column (SIFT + PnP against a map triangulated at the
  labelled poses) of chapter 2.3's scenes but Chess (the suite's scenes at the profile's scale);
* ``cost``: chapter 2.3's cost table of every method (each network measured once now, each
  method before);
* ``lite0``: the frozen backbone's spatial map of 256 random 224 × 224 images, batch 32, on one
  core — what the heads regime's feature cache and every retrieval database compute
  (channels-last since 9ba4844).

Prints seconds per step and configuration, and the ratio.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STEPS = ("photos", "scenes", "structure", "cost", "lite0")
SCENES_23 = ("kingscollege", "uni_meeting", "uni_kitchen", "uni_conference", "uni_coffee")


def _child(step: str, profile: str, mode: str) -> None:
    """One timed step in this process (the parent set its cache and workers)."""
    from geoloss.chapter_params import resolved_parameters

    if step == "photos":
        from functools import partial

        from geoloss.experiments import sfm

        p = resolved_parameters("0.3-room-photogrammetry-plain", {"profile": profile})
        options = sfm.options("small-frames", matcher=p["matcher"], mapper=p["mapper"], max_features=p["max_features"])
        steps = [partial(sfm.photos_experiment, room, p["frames"], p["camera_scale"], options)
                 for room in ("uwa_lab_plain", "uwa_lab_rich")]
        if mode == "prepare":
            from geoloss.scenes.capture import render_capture
            for room in ("uwa_lab_plain", "uwa_lab_rich"):
                render_capture(room, 1, p["frames"], "photos", p["camera_scale"], 0)
        elif mode == "before":
            [step() for step in steps]
        else:
            from geoloss.parallel import side_by_side

            side_by_side(*steps)
    elif step == "scenes":
        from geoloss.experiments import scenes

        p = resolved_parameters("scenes", {"profile": profile})
        if mode == "prepare":  # the surveys' renders
            from geoloss.scenes.cameras import get_camera
            from geoloss.scenes.capture import render_capture
            from geoloss.scenes.suite import SCENES

            for name in scenes.SFM_SCENES:
                scale = p["sfm_size"] / get_camera(SCENES[name].camera).width
                render_capture(name, 1, p["sfm_frames"], "survey", camera_scale=scale, seed=p["seed"])
        else:
            scenes.sfm_check(frames=p["sfm_frames"], width=p["sfm_size"], seed=p["seed"])
    elif step == "structure":
        from geoloss.experiments import benchmark

        found = benchmark.benchmark_datasets(list(SCENES_23), profile, {}, real=False)
        if mode != "prepare":
            benchmark.structure_benchmark(found, max_queries=20, progress=False)
    elif step == "lite0":
        import torch

        from geoloss.models.efficientnet import EfficientNetLite0

        if mode != "prepare":
            torch.set_num_threads(1)
            net = EfficientNetLite0(pretrained=True, num_classes=None).eval()
            x = torch.randn(32, 3, 224, 224, generator=torch.Generator().manual_seed(0))
            with torch.inference_mode():
                for _ in range(8):
                    net.taps(x, pool=False)
    elif step == "cost":
        import pandas as pd

        from geoloss.config import RunConfig
        from geoloss.experiments import benchmark

        if mode != "prepare":
            base = RunConfig.preset("cpu-shared", iterations=400, n_crops=3)
            benchmark.cost_table(pd.DataFrame(), base, methods=list(benchmark.METHODS), batch_sizes=(1, 32),
                                 n_runs=2)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", nargs="+", choices=STEPS, default=list(STEPS))
    parser.add_argument("--profile", default="book")
    parser.add_argument("--before", default="HEAD", help="the commit whose library is 'before' (default HEAD)")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(args.child[0], args.profile, args.child[1])
        return 0
    rows = []
    root = Path(__file__).resolve().parents[1]
    before = Path(tempfile.mkdtemp(prefix="sbs-before-")) / "tree"
    subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(before), args.before],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for step in args.step:
            shared = Path(tempfile.mkdtemp(prefix=f"sbs-{step}-"))
            try:
                env = {**os.environ, "GEOLOSS_CACHE": str(shared / "prepared")}
                (shared / "prepared").mkdir()
                subprocess.run([sys.executable, __file__, "--profile", args.profile, "--child", step, "prepare"],
                               env=env, check=True)
                seconds = {}
                for mode, src in (("before", before / "src"), ("after", root / "src")):
                    cache = shared / mode
                    shutil.copytree(shared / "prepared", cache)
                    t0 = time.perf_counter()
                    # PYTHONPATH comes before the editable install's path: the child imports that tree's geoloss
                    subprocess.run([sys.executable, __file__, "--profile", args.profile, "--child", step, mode],
                                   env={**env, "GEOLOSS_CACHE": str(cache), "PYTHONPATH": str(src)},
                                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                    seconds[mode] = time.perf_counter() - t0
                    print(f"{step}: {mode} ({args.before if mode == 'before' else 'this checkout'}): "
                          f"{seconds[mode]:.1f} s", flush=True)
                rows.append((step, seconds["before"], seconds["after"]))
            finally:
                shutil.rmtree(shared, ignore_errors=True)
    finally:
        subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(before)], check=False)
    print("\n| step | before (s) | after (s) | after ÷ before |\n| --- | ---: | ---: | ---: |")
    for step, a, b in rows:
        print(f"| {step} | {a:.1f} | {b:.1f} | {b / a:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
