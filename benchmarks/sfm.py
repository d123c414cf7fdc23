"""SfM wall time against the number of frames: exhaustive vs sequential vs retrieval matching.

    python benchmarks/sfm.py [--scene uwa_lab_rich] [--frames 100 250 500 1000] [--sequences 5]
                             [--matchers exhaustive sequential retrieval] [--mappers global]
                             [--exhaustive-max 250] [--scale 0.25] [--stride 5]
                             [--max-features 4096]

Renders ``--sequences`` hand-held video sequences of a suite scene (cached), then reconstructs
the first ``n / sequences`` frames of each for every ``n`` of ``--frames`` with each matcher and
mapper (exhaustive matching only up to ``--exhaustive-max`` frames: its N²/2 pairs take hours
beyond that)
(:func:`geoloss.experiments.sfm.timing_study`; runs are cached, and a cached run reports the wall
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
    from geoloss.experiments.sfm import timing_study

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="uwa_lab_rich")
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 250, 500, 1000])
    ap.add_argument("--sequences", type=int, default=5,
                    help="hand-held sequences (the thesis: 15 of ~22 s, ~220 kept frames each)")
    ap.add_argument("--matchers", nargs="+", default=list(pg.MATCHERS), choices=pg.MATCHERS)
    ap.add_argument("--mappers", nargs="+", default=["global"], choices=pg.MAPPERS)
    ap.add_argument("--exhaustive-max", type=int, default=250)
    ap.add_argument("--scale", type=float, default=0.25, help="of the 1920×1080 DSLR (0.25: 480×270)")
    ap.add_argument("--stride", type=int, default=5, help="every k-th frame of 50 fps video")
    ap.add_argument("--max-features", type=int, default=4096)
    ap.add_argument("--overlap", type=int, default=10)
    ap.add_argument("--retrieval-k", type=int, default=20)
    ap.add_argument("--csv", default=None, help="also write the table to this CSV file")
    args = ap.parse_args()

    options = pg.SfmOptions(max_features=args.max_features, overlap=args.overlap,
                            retrieval_k=args.retrieval_k)
    t0 = time.perf_counter()
    table = timing_study(args.scene, args.frames, args.matchers, args.sequences, args.scale,
                            args.stride, options, mappers=args.mappers,
                            exhaustive_max=args.exhaustive_max, progress=True)
    print(f"\n{args.scene}, {args.sequences} sequences, scale {args.scale:.4g}, stride {args.stride}, "
          f"{args.max_features} SIFT features, camera known; {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; this call {time.perf_counter() - t0:.0f} s")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    for row in table[table["frames"] >= 1000].itertuples(index=False):
        met = (row.seconds <= 600 and row.registered_fraction >= 0.95 and row.label_cm <= 2
               and row.label_deg <= 1)
        print(f"target (1000 frames <= 600 s, >= 95 % registered, labels <= 2 cm / 1°), "
              f"{row.matcher}/{row.mapper}: {'met' if met else 'MISSED'} ({row.seconds:.0f} s, "
              f"{100 * row.registered_fraction:.1f} %, {row.label_cm:.2f} cm, {row.label_deg:.2f}°)")
    if args.csv:
        table.to_csv(args.csv, index=False)


if __name__ == "__main__":
    main()
