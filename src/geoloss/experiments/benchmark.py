"""Experiment 2.3's grid: every scene × every method × seeds, each trained and evaluated by us.

The thesis' ``tab:benchresults1`` copies five of its six columns from other papers; here every
column that is a pose regressor is trained in the regime of the chapter's base config
(:data:`METHODS`), on the same scenes and seeds, through one grid of cached runs
(:func:`geoloss.experiments.runs.run_grid`: local processes or a Dask cluster).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from geoloss.config import LEARNED, RunConfig
from geoloss.experiments.runs import run_grid
from geoloss.experiments.stats import t_interval

__all__ = ["METHODS", "Method", "benchmark_grid", "cost_table", "median_table", "run_benchmark"]


@dataclass(frozen=True)
class Method:
    """A column of ``tab:benchresults1``: its name in the thesis and how a base config becomes it."""

    thesis_name: str
    make: Callable[[RunConfig], RunConfig]


#: the methods we train; the loss ID's iterations follow the base (``base.iterations``)
METHODS: dict[str, Method] = {
    "posenet": Method("PoseNet (default)", lambda b: b.for_loss("0")),
    "proposed": Method("Proposed (ID 6)", lambda b: b.for_loss("6")),
    # Kendall & Cipolla 2017's learned homoscedastic weighting (its reprojection loss needs
    # scene geometry the thesis' column did not use either)
    "geometric": Method("Geometric PoseNet", lambda b: b.for_loss(LEARNED)),
    "lstm": Method("LSTM PoseNet", lambda b: replace(b.for_loss("0"), head="lstm")),
    "bayesian": Method("Bayesian PoseNet", lambda b: replace(b.for_loss("0"), head="bayesian")),
}


def benchmark_grid(datasets: Mapping[str, str | Path], methods: Iterable[str],
                   seeds: Iterable[int], base: RunConfig) -> list[tuple[str, str, RunConfig]]:
    """``(scene, method, config)`` for every scene × method × seed (``datasets``: scene name →
    folder); an unknown method raises ``ValueError`` naming the known ones."""
    methods, seeds = list(methods), list(seeds)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method {', '.join(unknown)}; known: {', '.join(METHODS)}")
    return [(scene, m, replace(METHODS[m].make(base), dataset=str(folder), seed=int(s)))
            for scene, folder in datasets.items() for m in methods for s in seeds]


def run_benchmark(datasets: Mapping[str, str | Path], methods: Iterable[str],
                  seeds: Iterable[int], base: RunConfig, workers: int | None = None,
                  scheduler: Any = None, progress: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Train and evaluate the grid (cached runs are read). Returns ``(runs, failures)``: one row
    per finished run with ``scene`` and ``method`` (and the run's statistics), and one per failed
    run (``scene``, ``method``, ``seed``, ``error``); a failure does not stop the others."""
    grid = benchmark_grid(datasets, methods, seeds, base)
    done, failed = run_grid([c for _, _, c in grid], workers=workers, scheduler=scheduler,
                            progress=progress)
    names = {i: (scene, m) for i, (scene, m, _) in enumerate(grid)}
    if len(done):
        done["scene"] = [names[i][0] for i in done["position"]]
        done.insert(0, "method", [names[i][1] for i in done["position"]])
    if len(failed):
        failed["scene"] = [names[i][0] for i in failed["position"]]
        failed.insert(1, "method", [names[i][1] for i in failed["position"]])
    return done, failed.drop(columns=["position", "cell"], errors="ignore")


def median_table(runs: pd.DataFrame, split: str = "test") -> pd.DataFrame:
    """Per scene and method (rows, in the order of the runs): the mean over seeds of the median
    position (m) and rotation (°) errors on ``split``, the half-widths of their 95 % t-intervals
    and the seed count."""
    prefix = "" if split == "test" else f"{split}_"
    rows = []
    for (scene, method), group in runs.groupby(["scene", "method"], sort=False):
        (pm, ph), (rm, rh) = (t_interval(group[f"{prefix}{m}"])
                              for m in ("median_position_m", "median_rotation_deg"))
        rows.append({"scene": scene, "method": method, "median position m": pm, "± m": ph,
                     "median rotation °": rm, "± °": rh, "seeds": len(group)})
    return pd.DataFrame(rows, columns=["scene", "method", "median position m", "± m",
                                       "median rotation °", "± °", "seeds"]).set_index(
        ["scene", "method"])


def cost_table(runs: pd.DataFrame, base: RunConfig, methods: Iterable[str] | None = None,
               batch_sizes: Iterable[int] = (1, 32), n_runs: int = 10) -> pd.DataFrame:
    """What each method costs: mean training time of its runs (s, in the runs' regime), the full
    model's inference time per frame on images at each batch size (ms; this process' torch
    threads, :func:`geoloss.evaluate.latency`), peak inference memory at batch 1 (MiB, the rise
    of the resident set, :func:`geoloss.evaluate.peak_memory`) and the model's size (MB of
    parameters and buffers). Rows: the methods of ``runs`` (or ``methods``)."""
    from geoloss import evaluate, regimes

    names = list(methods) if methods is not None else list(dict.fromkeys(runs["method"]))
    shape = (base.crop, base.crop)
    rows = []
    for name in names:
        model = regimes.build_model(replace(METHODS[name].make(base), regime="finetune"))
        row: dict[str, Any] = {"method": name, "thesis name": METHODS[name].thesis_name}
        trained = runs.loc[runs["method"] == name, "train_seconds"] if len(runs) else []
        row["training s (mean)"] = float(pd.Series(trained).mean()) if len(trained) else None
        for b in batch_sizes:
            ms = evaluate.latency(model, (b, 3, *shape), n_warmup=2, n_runs=n_runs)
            row[f"inference ms/frame (batch {b})"] = ms["ms_per_frame_median"]
        memory = evaluate.peak_memory(model, (1, 3, *shape))
        row["peak inference MiB"] = memory["peak_bytes"] / 2**20
        row["model MB"] = memory["param_bytes"] / 1e6
        rows.append(row)
    return pd.DataFrame(rows).set_index("method")
