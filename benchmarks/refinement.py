"""Render-and-compare refinement of a network's estimates on the synthetic Chess (chapter 4.1).

    python benchmarks/refinement.py [--queries 100] [--frame-scale 0.25] [--iterations 600]
                                    [--loss 0] [--seeds 0 1 2] [--workers 2] [--json]

The network is chapter 2.1's at the ``book`` profile (spatial head on the frozen
EfficientNet-Lite0, 600 iterations, cached in the step cache like the chapter's); ``--queries``
evenly spaced test frames are refined by both refiners of :mod:`geoloss.refinement` —
``sample`` (the thesis' proposal: K = 32 renders a round, 6 rounds) and ``match`` (render →
SIFT → PnP, 2 rounds) — for each seed's network. Prints per seed and refiner the medians before
and after, the factor they fell by, seconds a query (one core; ``--workers`` processes share the
queries) and the share of queries left worse. The goal (issue 13): medians cut ≥ 5× at ≤ 1 s a
query on this 2-core machine. Every refinement goes through the step cache: ``GEOLOSS_CACHE`` a
fresh folder for a cold measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--frame-scale", type=float, default=0.25)
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--loss", default="0")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import pandas as pd

    from geoloss.config import RunConfig
    from geoloss.experiments import data, regression
    from geoloss.experiments import refinement as rf
    from geoloss.refinement import RefineOptions

    dataset = data.resolve_dataset("chess", "book", frame_scale=args.frame_scale)
    base = RunConfig(dataset=str(dataset), regime="heads", backbone="efficientnet-lite0", head="spatial",
                     iterations=args.iterations, lr=1e-3, lr_schedule="cosine", weight_decay=1e-4,
                     start_at_mean=True, batch_size=75, n_crops=1)
    methods = {"sample": RefineOptions(method="sample", candidates=32, iterations=6),
               "match": RefineOptions(method="match", iterations=2)}
    rows = []
    for seed in args.seeds:
        frames = rf.network_estimates(regression.loss_run(base, args.loss, seed), args.queries)
        for name, options in methods.items():
            started = time.perf_counter()
            rounds = rf.refine(dataset, frames, options, workers=args.workers, progress=False)
            wall = time.perf_counter() - started
            table = rf.refinement_table(frames, {name: rounds})
            r, n = table.loc[name], table.iloc[0]
            rows.append({"seed": seed, "refiner": name, "queries": len(frames),
                         "network m": n["median position (m)"], "network deg": n["median rotation (°)"],
                         "refined m": r["median position (m)"], "refined deg": r["median rotation (°)"],
                         "position cut": r["position cut (×)"], "rotation cut": r["rotation cut (×)"],
                         "s/query (one core)": r["seconds / query"], "worse %": r["worse (%)"],
                         "wall s (all queries)": wall})
    result = pd.DataFrame(rows)
    summary = result.groupby("refiner")[["position cut", "rotation cut", "s/query (one core)", "worse %"]].agg(["mean", "min", "max"])
    if args.json:
        print(json.dumps({"machine": platform.node(), "cpus": os.cpu_count(), "runs": rows}, indent=1))
    else:
        with pd.option_context("display.width", 200, "display.max_columns", 20):
            print(result.round(4).to_string(index=False))
            print()
            print(summary.round(3))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
