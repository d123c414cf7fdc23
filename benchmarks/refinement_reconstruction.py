"""Matching refinement against a reconstruction beside the true scene (chapter 4.1's honest column).

    python benchmarks/refinement_reconstruction.py [--queries 100] [--losses 0 6] [--workers 2]
                                                   [--stations 6 --face-px 160 --photo-px 480 --depth 8]

The networks are chapter 2.1's at the ``book`` profile (Chess at 1/4 scale, ``cpu-shared``, 600
iterations, seed 0: cached in the step cache like the chapter's); ``--queries`` evenly spaced test
frames of each are refined by matching (render → SIFT → PnP, 2 rounds, chapter 4.1's refiner)
against the true scene and against the Poisson mesh of a laser scan of it (chapter 0.1's
pipeline: the stations, range-view and photo resolutions, octree depth given). Prints the table of
:func:`geoloss.experiments.refinement.refinement_table` for both models and the seconds each took.
"""

from __future__ import annotations

import argparse
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--losses", nargs="+", default=["0", "6"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--stations", type=int, default=6)
    parser.add_argument("--face-px", type=int, default=160)
    parser.add_argument("--photo-px", type=int, default=480)
    parser.add_argument("--depth", type=int, default=8)
    args = parser.parse_args(argv)

    import pandas as pd

    from geoloss.config import RunConfig
    from geoloss.experiments import data, regression
    from geoloss.experiments import refinement as rf
    from geoloss.refinement import RefineOptions

    t0 = time.perf_counter()
    dataset = data.resolve_dataset("chess", "book", frame_scale=0.25)
    base = RunConfig.preset("cpu-shared", dataset=str(dataset), iterations=600, n_crops=1)
    match = RefineOptions(method="match", iterations=2)
    scanned = rf.scanned_model(args.stations, args.face_px, args.photo_px, args.depth)
    tables = []
    for loss_id in args.losses:
        estimates = rf.network_estimates(regression.loss_run(base, loss_id, 0), args.queries)
        t = time.perf_counter()
        true = rf.refine(dataset, estimates, match, workers=args.workers, progress=False)
        t_true = time.perf_counter() - t
        t = time.perf_counter()
        mesh = rf.refine(dataset, estimates, match, workers=args.workers, progress=False, model=scanned)
        t_mesh = time.perf_counter() - t
        print(f"ID {loss_id}: true scene {t_true:.0f} s, scan's mesh {t_mesh:.0f} s (scan and mesh included)")
        tables.append(rf.refinement_table(estimates, {f"match, true scene (ID {loss_id})": true,
                                                      f"match, scan's Poisson mesh (ID {loss_id})": mesh},
                                          network=f"network (ID {loss_id})"))
    table = pd.concat(tables)
    with pd.option_context("display.width", 250, "display.max_columns", 20):
        print(table.round(3).to_string())
    print(rf.reconstruction_sentence(table, "match, true scene", "match, scan's Poisson mesh"))
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
