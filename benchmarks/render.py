"""Render throughput: frames/s of 640×480 RGB-D on this machine, rendering in parallel processes.

    python benchmarks/render.py [--scene chess] [--frames 120] [--workers 2] [--repeat 3]
                                [--chunksize 4] [--shadows] [--exact] [--no-blur]

Renders a hand-held sequence of a suite scene through the 7Scenes Kinect (640×480, f = 525 px)
with the renderer's default options (block interpolation on, motion blur on, shadows off — what
``render_scene`` uses for the 7Scenes-like scenes at the smoke and book profiles); frames
(RGB + depth) come back to the parent process, nothing is written to disk. The pool start-up
(spawning workers, building the ray-casting scene in each) and each worker's first chunk of
frames are timed separately. Besides wall-clock frames/s it prints the workers' CPU time per frame,
and the load average, so that a figure from a busy machine can be read for what it is.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import dataclass

import numpy as np

from geoloss.scenes import KINECT_7SCENES, RenderOptions, build_scene, handheld, render_frames


@dataclass(frozen=True)
class _Timed:
    """Frame sink: the frame plus the worker's pid and CPU seconds so far."""

    def __call__(self, frame):
        return os.getpid(), time.process_time(), frame


def run_once(scene, jobs, opts: RenderOptions, workers: int, chunksize: int) -> dict:
    """One timed run; returns frames/s, start-up seconds, worker CPU ms per frame."""
    t0 = time.perf_counter()
    it = render_frames(scene, KINECT_7SCENES, jobs, options=opts, workers=workers, chunksize=chunksize,
                       sink=_Timed())
    first: dict[int, float] = {}
    for _ in range(workers * chunksize):  # the first chunk of each worker includes its start-up
        pid, cpu, _frame = next(it)
        first[pid] = cpu
    t1 = time.perf_counter()
    last: dict[int, float] = {}
    n, n_cpu = 0, 0
    for pid, cpu, frame in it:
        assert frame.rgb.shape == (480, 640, 3)
        n += 1
        if pid in first:  # CPU per frame only from workers seen warm (start-up excluded)
            last[pid] = cpu
            n_cpu += 1
    t2 = time.perf_counter()
    cpu_total = sum(last[p] - first[p] for p in last)
    return {"fps": n / (t2 - t1), "startup_s": t1 - t0, "frames": n, "seconds": t2 - t1,
            "cpu_ms": 1e3 * cpu_total / max(n_cpu, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="chess")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs (reports the spread)")
    ap.add_argument("--chunksize", type=int, default=4, help="frames per task (render_frames' default)")
    ap.add_argument("--shadows", action="store_true", help="cast shadow rays (off by default)")
    ap.add_argument("--exact", action="store_true", help="one ray per pixel (no block interpolation)")
    ap.add_argument("--no-blur", action="store_true", help="no motion blur")
    args = ap.parse_args()
    scene = build_scene(args.scene, seed=0)
    traj = handheld(scene.camera_region, args.frames + args.workers * args.chunksize, np.random.default_rng(0),
                    targets=scene.look_targets)
    jobs = traj.jobs()
    opts = RenderOptions(shadows=args.shadows, interpolate=not args.exact,
                         motion_blur_samples=0 if args.no_blur else RenderOptions().motion_blur_samples)
    print(f"scene {args.scene} ({scene.n_triangles} triangles), 640x480, workers {args.workers}, "
          f"chunksize {args.chunksize}, shadows {args.shadows}, interpolate {not args.exact}, "
          f"motion blur {not args.no_blur}")
    fps = []
    for k in range(args.repeat):
        load = os.getloadavg()[0]
        r = run_once(scene, jobs, opts, args.workers, args.chunksize)
        fps.append(r["fps"])
        print(f"run {k + 1}: start-up {r['startup_s']:.1f} s, {r['frames']} frames in {r['seconds']:.2f} s "
              f"= {r['fps']:.1f} frames/s; worker CPU {r['cpu_ms']:.1f} ms/frame; "
              f"load average before {load:.2f}")
    if len(fps) > 1:
        print(f"frames/s over {len(fps)} runs: median {statistics.median(fps):.1f}, "
              f"min {min(fps):.1f}, max {max(fps):.1f}")


if __name__ == "__main__":
    main()
