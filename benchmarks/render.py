"""Render throughput: frames/s of 640×480 RGB-D on this machine, rendering in parallel processes.

    python benchmarks/render.py [--scene chess] [--frames 120] [--workers 2] [--shadows]

Renders a hand-held sequence of a suite scene through the 7Scenes Kinect (640×480, f = 525 px),
frames returned to the parent process (RGB + depth), nothing written to disk. The pool start-up
(spawning workers, building the ray-casting scene in each) is timed separately.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from geoloss.scenes import KINECT_7SCENES, RenderOptions, build_scene, handheld, render_frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="chess")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--shadows", action="store_true")
    args = ap.parse_args()
    scene = build_scene(args.scene, seed=0)
    traj = handheld(scene.camera_region, args.frames + args.workers * 2, np.random.default_rng(0),
                    targets=scene.look_targets)
    jobs = traj.jobs()
    opts = RenderOptions(shadows=args.shadows)
    t0 = time.perf_counter()
    it = render_frames(scene, KINECT_7SCENES, jobs, options=opts, workers=args.workers, chunksize=2)
    # the first frames include the workers' start-up; time the rest
    for _ in range(args.workers * 2):
        next(it)
    t1 = time.perf_counter()
    n = sum(1 for _ in it)
    t2 = time.perf_counter()
    print(f"scene {args.scene} ({scene.n_triangles} triangles), 640x480, workers {args.workers}, "
          f"shadows {args.shadows}: start-up {t1 - t0:.1f} s, {n} frames in {t2 - t1:.2f} s "
          f"= {n / (t2 - t1):.1f} frames/s")


if __name__ == "__main__":
    main()
