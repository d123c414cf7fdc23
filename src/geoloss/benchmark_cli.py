"""``geoloss benchmark``: Experiment 2.3's grid (scenes × methods × seeds) outside the book.

Every run is a cached step (:mod:`geoloss.experiments.runs`), so a benchmark re-run after an
interruption trains only what is missing, and its runs are the chapters' when the configs agree.
``--scheduler tcp://HOST:8786`` sends the runs to a Dask cluster (the step cache must be on a
filesystem every worker sees: ``$GEOLOSS_CACHE``); by default ``--workers`` local processes train
them. The training regime is ``--preset`` (default ``cpu-shared``, the book's), any regime flag
overriding its values, as ``geoloss train``'s.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from geoloss.argtypes import (
    add_regime_flags,
    nonnegative_int,
    positive_float,
    positive_int,
    regime_fields,
)
from geoloss.config import RunConfig
from geoloss.errors import GeolossError

__all__ = ["add_subcommand"]

_METHODS = ("posenet", "proposed", "geometric", "reprojection", "lstm", "bayesian")  # benchmark.METHODS
_STRUCTURE = "active_search"  # benchmark.STRUCTURE: the SIFT + PnP localiser, no training


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from geoloss import evaluate
    from geoloss.experiments import benchmark, data

    try:
        base = RunConfig(**regime_fields(args))
    except ValueError as err:
        raise GeolossError(str(err)) from None
    folders = {scene: data.resolve_dataset(scene, args.profile, frame_scale=args.frame_scale)
               for scene in args.scenes}
    import pandas as pd

    regressors = [m for m in args.methods if m != _STRUCTURE]
    runs, failures = benchmark.run_benchmark(folders, regressors, args.seeds, base,
                                             workers=args.workers, scheduler=args.scheduler,
                                             progress=not args.quiet) if regressors else \
        (pd.DataFrame(), pd.DataFrame())
    if _STRUCTURE in args.methods:
        located, not_located = benchmark.structure_benchmark(folders, progress=not args.quiet)
        runs = pd.concat([runs, located], ignore_index=True)
        failures = pd.concat([failures, not_located], ignore_index=True)
    table = benchmark.median_table(runs) if len(runs) else None
    if table is not None:
        print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    for f in failures.itertuples():
        print(f"failed: {f.scene} {f.method} seed {f.seed}: {f.error}")
    if args.csv:  # last: a bad --csv path is one line of error after the results
        sys.stdout.flush()
        evaluate.write_csv(runs.drop(columns=["folder"], errors="ignore"), args.csv,
                           "the runs' statistics")
    return 1 if len(failures) else 0


def add_subcommand(subparsers: Any) -> None:
    """Add ``geoloss benchmark`` to the CLI."""
    p = subparsers.add_parser("benchmark", help="train and evaluate scenes × methods × seeds (2.3)",
                              description=__doc__.splitlines()[0])
    p.add_argument("scenes", nargs="+", metavar="SCENE",
                   help="suite scenes (geoloss scenes list) or dataset folders")
    p.add_argument("--methods", nargs="+", choices=[*_METHODS, _STRUCTURE],
                   default=["posenet", "proposed"],
                   help="posenet (ID 0), proposed (ID 6), geometric (learned weighting), reprojection "
                        "(Geometric PoseNet's reprojection loss), lstm, "
                        "bayesian, active_search (SIFT + PnP against a map triangulated from the "
                        "training frames; one run, no seeds) (default: posenet proposed)")
    p.add_argument("--seeds", type=nonnegative_int, nargs="+", default=[0, 1, 2])
    p.add_argument("--profile", default="book", help="the suite scenes' render profile")
    p.add_argument("--frame-scale", type=positive_float, default=None,
                   help="suite scenes: share of the thesis' image counts (default: the profile's)")
    add_regime_flags(p)
    p.add_argument("--workers", type=positive_int, default=None,
                   help="local training processes (default: $GEOLOSS_WORKERS or 1)")
    p.add_argument("--scheduler", default=None,
                   help="a Dask scheduler address, e.g. tcp://HOST:8786 (default: local processes)")
    p.add_argument("--csv", default=None, help="also write every run's statistics here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_benchmark)
