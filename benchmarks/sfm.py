"""SfM wall time against the number of frames: exhaustive vs sequential vs retrieval matching.

    python benchmarks/sfm.py [--scene uwa_lab_rich] [--frames 50 100 200] [--sequences 2]
                             [--matchers exhaustive sequential retrieval] [--scale 0.1667]
                             [--stride 5] [--max-features 2048]

Renders ``--sequences`` hand-held video sequences of a suite scene (cached), then reconstructs
the first ``n / sequences`` frames of each for every ``n`` of ``--frames`` with each matcher
(:func:`geoloss.photogrammetry.timing_study`; runs are cached, and a cached run reports the wall
times it was built with). Prints one row per run: wall time per stage, the share of registered
frames, verified pairs, and the median error of the SfM labels against ground truth after a
Sim(3) alignment (unregistered frames count as infinite), plus the load average, so that a
figure from a busy machine can be read for what it is.

The issue's target: 1000 frames of the rich room in <= 10 minutes on 2 cores with >= 95 %
registered and labels within 2 cm / 1°.
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    from geoloss import photogrammetry as pg

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="uwa_lab_rich")
    ap.add_argument("--frames", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--matchers", nargs="+", default=list(pg.MATCHERS), choices=pg.MATCHERS)
    ap.add_argument("--scale", type=float, default=1 / 6, help="of the 1920×1080 DSLR (1/6: 320×180)")
    ap.add_argument("--stride", type=int, default=5, help="every k-th frame of 50 fps video")
    ap.add_argument("--max-features", type=int, default=2048)
    ap.add_argument("--overlap", type=int, default=10)
    ap.add_argument("--retrieval-k", type=int, default=20)
    args = ap.parse_args()

    options = pg.SfmOptions(max_features=args.max_features, overlap=args.overlap,
                            retrieval_k=args.retrieval_k, init_min_inliers=50, abs_pose_min_inliers=15)
    t0 = time.perf_counter()
    table = pg.timing_study(args.scene, args.frames, args.matchers, args.sequences, args.scale,
                            args.stride, options, progress=True)
    print(f"\n{args.scene}, {args.sequences} sequences, scale {args.scale:.4g}, stride {args.stride}, "
          f"{args.max_features} SIFT features; {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; this call {time.perf_counter() - t0:.0f} s")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))


if __name__ == "__main__":
    main()
