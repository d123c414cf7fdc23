"""The West Wing's hallway: AMCL against a camera localiser made from a laser scan (chapter 0.4).

    python benchmarks/hallway.py [--places 120] [--stations 12] [--hypotheses 1 4] [--seeds 0 1 2]
                                 [--camera-scale 0.5] [--fix-every 4]

The chapter's hallway drive (x = 14 → 30 m along the centre line at 0.5 m/s, 3 Kinect frames a
second, a cached ROS bag) is localised open loop from no start by the camera localiser of
:func:`geoloss.experiments.chain.scanned_localiser` — retrieval over views of a scan's Poisson
mesh, refined against the mesh, fused with the odometry — once per filter seed and per phase of
its fixes (which of every ``--fix-every`` frames gets one: the chapter's drive is one of them),
with one and with several hypotheses; and by AMCL from a uniform start over the building, per
seed. Prints each run's final error, its share of the time within 0.5 m and when it was first
within it, then the summary per localiser: how many of the runs end within 0.5 m.
"""

from __future__ import annotations

import argparse
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--places", type=int, default=120)
    parser.add_argument("--stations", type=int, default=12)
    parser.add_argument("--face-px", type=int, default=160)
    parser.add_argument("--photo-px", type=int, default=480)
    parser.add_argument("--depth", type=int, default=9)
    parser.add_argument("--hypotheses", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--camera-scale", type=float, default=0.5)
    parser.add_argument("--fix-every", type=int, default=4)
    parser.add_argument("--converged-m", type=float, default=0.5)
    args = parser.parse_args(argv)

    import numpy as np
    import pandas as pd

    from geoloss.experiments import chain
    from geoloss.experiments import navigation as nav
    from geoloss.navigation import bags
    from geoloss.navigation.fusion import CameraParticleFilter
    from geoloss.navigation.simulate import CAMERA_HEIGHT
    from geoloss.scenes import trajectories
    from geoloss.scenes.cameras import get_camera

    t0 = time.perf_counter()
    building, fps = "westwing", 3.0
    maps = nav.floor_maps(building)
    z = nav.hallway_centre(maps["robot"], 14.0, 30.0)
    line = trajectories.turtlebot_line((14.0, z), (30.0, z), int(round(16.0 / 0.5 * fps)), fps=fps)
    bag = nav.record_drives(building, nav.drives({"hallway": line}, 0), camera_scale=args.camera_scale)["hallway"]
    recording = bags.read_drive_bag(bag)
    camera = get_camera("kinect_turtlebot").scaled(args.camera_scale)
    scanned, mesh = chain.scanned_localiser(
        building, camera, CAMERA_HEIGHT, maps["map"], region="hallway", stations=args.stations,
        face_px=args.face_px, photo_px=args.photo_px, depth=args.depth, places=args.places,
        fix_every=args.fix_every, hypotheses=max(args.hypotheses))
    built = time.perf_counter() - t0
    print(f"{len(recording.images)} frames; the scan's mesh {len(mesh.vertices)} vertices and the "
          f"retrieval's {args.places} × 12 views in {built:.0f} s", flush=True)

    def summary(trace: pd.DataFrame) -> dict:
        ok = trace.error_m < args.converged_m
        return {"final_error_m": float(trace.error_m.iloc[-1]),
                "within_share": float(ok.mean()),
                "first_within_s": float(trace.t[ok].iloc[0]) if ok.any() else float("nan")}

    rows = []
    fixes = scanned.fixes
    for hypotheses in args.hypotheses:
        for seed in args.seeds:
            for phase in range(args.fix_every):
                localiser = CameraParticleFilter(fixes, 0.1, 0.1, seed=seed, hypotheses=hypotheses)
                fixes._frames = phase  # this run's fixes fall on frames phase, phase + every, …
                t = time.perf_counter()
                trace = nav.camera_trace(localiser, recording)
                rows.append({"localiser": f"camera, {hypotheses} hypothes{'is' if hypotheses == 1 else 'es'}",
                             "seed": seed, "phase": phase, **summary(trace), "seconds": time.perf_counter() - t})
                print(rows[-1], flush=True)
    for seed in args.seeds:
        trace = nav.amcl_trace(maps["map"], recording, "uniform", seed=seed, max_particles=5000, min_particles=500)
        rows.append({"localiser": "AMCL (depth scans)", "seed": seed, "phase": np.nan, **summary(trace)})
        print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    print(table.round(3).to_string(index=False))
    ends = table.assign(ended_within=table.final_error_m < args.converged_m).groupby("localiser").agg(
        runs=("seed", "size"), ended_within=("ended_within", "sum"), median_final_m=("final_error_m", "median"))
    print(ends.to_string())
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
