"""Experiment 2.3's grid: every scene × every method × seeds, each trained and evaluated by us.

The thesis' ``tab:benchresults1`` copies five of its six columns from other papers; here every
column that is a pose regressor is trained in the regime of the chapter's base config
(:data:`METHODS`), on the same scenes and seeds, through one grid of cached runs
(:func:`geoloss.experiments.runs.run_grid`: local processes or a Dask cluster). The "Active
Search" column is the structure-based localiser against a map triangulated from the training
frames at their labelled poses (:func:`structure_benchmark`), and the mean-pose and retrieval
baselines (:func:`baseline_rows`) show whether a regressor learned anything.

:mod:`geoloss.experiments.benchresults` lays the results out like the thesis' tables and
computes the chapter's verdicts.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss import evaluate, thesis
from geoloss.cache import cached_dir, stat_fingerprint
from geoloss.config import LEARNED, RunConfig
from geoloss.experiments.runs import read_table, run_grid
from geoloss.experiments.stats import t_interval

#: the loss "ID" of the reprojection loss (:data:`geoloss.losses.REPROJECTION`; here without
#: importing torch)
REPROJECTION = "reprojection"

__all__ = ["BASELINES", "DATASET_NAMES", "LOCALIZER", "METHODS", "STRUCTURE", "THESIS_CELLS",
           "THESIS_ORDER", "Method",
           "baseline_rows", "benchmark_datasets", "benchmark_grid", "cost_table", "median_table",
           "run_benchmark", "structure_benchmark", "thesis_scene"]


@dataclass(frozen=True)
class Method:
    """A column of ``tab:benchresults1``: its name in the thesis and how a base config becomes it."""

    thesis_name: str
    make: Callable[[RunConfig], RunConfig]


#: the methods we train; the loss ID's iterations follow the base (``base.iterations``)
METHODS: dict[str, Method] = {
    "posenet": Method("PoseNet (default)", lambda b: b.for_loss("0")),
    "proposed": Method("Proposed (ID 6)", lambda b: b.for_loss("6")),
    # Kendall & Cipolla 2017 (CVPR): the thesis' "Geometric PoseNet" cells are that paper's
    # geometric reprojection-loss row (the scene points of each training image projected with the
    # predicted and the true pose), so they stand beside this column; the same paper's learned
    # homoscedastic weighting is a column of its own
    "reprojection": Method("reprojection (Geometric PoseNet)",
                           lambda b: b.for_loss(REPROJECTION)),
    "geometric": Method("learned weighting (Kendall & Cipolla 2017)",
                        lambda b: b.for_loss(LEARNED)),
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


def _memory_mib(config: dict[str, Any], shape: tuple[int, int], train_batch: int) -> dict[str, float]:
    """Weights + newly touched memory (MiB) of inference at batch 1, then of end-to-end
    training at ``train_batch``, of a config's model (run in a fresh process)."""
    from geoloss import regimes

    model = regimes.build_model(replace(RunConfig.from_dict(config), regime="finetune", n_crops=1))
    inference = evaluate.peak_memory(model, (1, 3, *shape))
    # one step: the first is the peak (it also allocates Adam's moments)
    train = evaluate.peak_training_memory(model, (train_batch, 3, *shape), n_steps=1)
    return {"inference": (inference["peak_bytes"] + inference["param_bytes"]) / 2**20,
            "train": (train["peak_bytes"] + train["param_bytes"]) / 2**20,
            "model_MB": inference["param_bytes"] / 1e6}


def _network(config: RunConfig) -> str:
    """The network a method's config trains, in the cost table's words: backbone and head."""
    return f"{config.backbone}, {config.head} head"


def cost_table(runs: pd.DataFrame, base: RunConfig, methods: Iterable[str] | None = None,
               batch_sizes: Iterable[int] = (1, 32), n_runs: int = 10, train_batch: int = 32,
               structure: pd.DataFrame | None = None) -> pd.DataFrame:
    """What each method costs: mean training time of its runs (s, in the runs' regime), the full
    model's inference time per frame on images at each batch size (ms; this process' torch
    threads, :func:`geoloss.evaluate.latency`), the memory to train the whole network end to end
    at ``train_batch`` (:func:`geoloss.evaluate.peak_training_memory`) and to run it at batch 1
    (:func:`geoloss.evaluate.peak_memory`) — MiB of weights plus what the step newly touched,
    measured in a fresh process per method (inference first; the few MiB it leaves to the
    allocator may make the training figure that much lower) —
    and the model's size (MB of parameters and buffers), each measured once per network
    (``network``: backbone and head; the losses train the same one). Rows: the methods of ``runs`` (or
    ``methods``); with ``structure`` (:func:`structure_benchmark`'s rows) a row for the
    structure-based localiser: mean map-building time, time per query, map size."""
    from geoloss import regimes

    names = list(methods) if methods is not None else list(dict.fromkeys(runs["method"]))
    shape = (base.crop, base.crop)
    # the losses of tab:lossforms train the same network: inference and memory are measured once
    # per network (backbone and head) and shown on every method that has it — measuring the
    # same network again only measures the machine's noise (and cost the book a minute)
    network_of = {name: _network(METHODS[name].make(base)) for name in names}
    networks = {net: name for name, net in reversed(network_of.items())}  # net -> its first method
    measured: dict[str, dict[str, Any]] = {}
    for net, name in networks.items():  # the timings first, with nothing else running in this process' cores
        model = regimes.build_model(replace(METHODS[name].make(base), regime="finetune", n_crops=1))
        measured[net] = {f"inference ms/frame (batch {b})":
                         evaluate.latency(model, (b, 3, *shape), n_warmup=2, n_runs=n_runs)["ms_per_frame_median"]
                         for b in batch_sizes}
    # then the memory, each network in a fresh process (memory this one's allocator already holds
    # would not be counted), two at once: a process' peak is its own, whatever runs beside it
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"),
                             max_tasks_per_child=1) as pool:
        futures = {net: pool.submit(_memory_mib, METHODS[name].make(base).to_dict(), shape, train_batch)
                   for net, name in networks.items()}
        for net, future in futures.items():
            memory = future.result()
            measured[net].update({f"training MiB (batch {train_batch})": memory["train"],
                                  "inference MiB (batch 1)": memory["inference"], "model MB": memory["model_MB"]})
    rows = []
    for name in names:
        trained = runs.loc[runs["method"] == name, "train_seconds"] if len(runs) else []
        rows.append({"method": name, "thesis name": METHODS[name].thesis_name, "network": network_of[name],
                     "training s (mean)": float(pd.Series(trained).mean()) if len(trained) else None,
                     **measured[network_of[name]]})
    if structure is not None and len(structure):
        rows.append({"method": STRUCTURE, "thesis name": thesis.THESIS_METHODS[STRUCTURE],
                     "training s (mean)": float(structure["map_seconds"].mean()),
                     "inference ms/frame (batch 1)": float(structure["query_ms"].mean()),
                     "model MB": float(structure["map_MB"].mean())})
    return pd.DataFrame(rows).set_index("method")


# --- the scenes, the structure-based column and the baselines -----------------------------------

#: the thesis' dataset groups in the order of its tables, and their names in the book
DATASET_NAMES = {"7scenes": "7Scenes", "cambridge": "Cambridge Landmarks", "university": "University",
                 "uwa": "UWA lab"}
#: the thesis' method order in ``tab:benchresults1`` (learned weighting, which the thesis does not
#: show, beside the reprojection loss, its Geometric PoseNet)
THESIS_ORDER = ("active_search", "reprojection", "geometric", "lstm", "bayesian", "posenet",
                "proposed")
#: the thesis' key (:func:`geoloss.thesis.benchmark_results`) of a method's cells, where it is
#: not the method's own: its "geometric" cells are Kendall & Cipolla's reprojection-loss row, and
#: our ``geometric`` (learned weighting) has none
THESIS_CELLS: dict[str, str | None] = {"reprojection": "geometric", "geometric": None}
#: the columns that localise nothing and show whether a regressor learned (never in bold)
BASELINES = {"retrieval": "retrieval (nearest image)", "mean_pose": "mean training pose"}
STRUCTURE = "active_search"
_STRUCTURE_VERSION = 1
#: the structure-based localiser's settings (:class:`~geoloss.photogrammetry.StructureLocalizer`)
LOCALIZER = {"ratio": 0.85, "min_inliers": 12, "max_error_px": 8.0, "max_features": 2048,
             "min_track_length": 3, "first_octave": 0}


def thesis_scene(scene: str) -> tuple[str, str] | None:
    """The thesis' ``(dataset, scene)`` a benchmark scene stands for: a suite scene by its name
    (``uni_meeting`` → University Meeting), a dataset folder by ``dataset/scene``
    (``7scenes/chess``); None for a scene the thesis does not have."""
    if "/" in scene:
        return thesis.scene_for(*scene.split("/", 1))
    return thesis.scene_for("synthetic", scene)


def benchmark_datasets(scenes: Iterable[str], profile: str,
                       frame_scales: Mapping[str, float] | None = None,
                       real: bool = True) -> dict[str, Path]:
    """The chapter's scenes as ``{name: folder}``: each suite scene (or dataset folder) of
    ``scenes`` resolved at ``profile`` (:func:`geoloss.experiments.data.resolve_dataset`;
    ``frame_scales`` overrides a scene's share of the thesis' image counts), and with ``real``
    every real dataset under the data root that stands for a scene of the thesis' tables
    (``7scenes/chess`` once fetched)."""
    from geoloss.experiments import data

    frame_scales = dict(frame_scales or {})
    out = {s: data.resolve_dataset(s, profile, frame_scale=frame_scales.get(s)) for s in scenes}
    if real:
        rows = {(d, s) for d, s in thesis.benchmark_results()[["dataset", "scene"]].itertuples(index=False)}
        for found in data.present_datasets().itertuples(index=False):
            label = f"{found.dataset}/{found.scene}"
            if found.dataset != "synthetic" and thesis_scene(label) in rows:
                out[label] = Path(found.path)
    return out


def _structure_run(folder: Path, options: Any, max_queries: int | None) -> Path:
    from geoloss.photogrammetry import StructureLocalizer, structure_map

    table = read_table(folder)
    test = table[table["split"] == "test"]
    if max_queries is not None and len(test) > max_queries:  # evenly spaced over the split
        test = test.iloc[np.unique(np.linspace(0, len(test) - 1, max_queries).round().astype(int))]
    map_dir = structure_map(folder, options=options, table=table)
    key = {"map": map_dir.name, "test": stat_fingerprint(test["image"]), "localizer": LOCALIZER,
           "version": _STRUCTURE_VERSION}

    def build(out: Path) -> None:
        localizer = StructureLocalizer(map_dir, **LOCALIZER)
        started = time.perf_counter()
        errors = localizer.evaluate(test)
        seconds = time.perf_counter() - started
        errors.to_csv(out / "errors.csv", index=False)
        built = json.loads((map_dir / "stats.json").read_text())
        summary = evaluate.summary(errors).to_dict()
        summary.update({"query_ms": 1000 * seconds / max(len(test), 1),
                        "map_seconds": sum(built["seconds"].values()),
                        "n_points3D": built["n_points3D"], "map_MB": built["map_MB"]})
        (out / "summary.json").write_text(json.dumps(summary, indent=1))

    return cached_dir("structure-runs", key, build, name=f"{folder.name}-test")


def structure_benchmark(datasets: Mapping[str, str | Path], options: Any = None,
                        max_queries: int | None = None,
                        progress: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The "Active Search" column: per scene a map triangulated from the training frames at
    their labelled poses (:func:`geoloss.photogrammetry.structure_map`), then every test frame
    localised against it (:class:`~geoloss.photogrammetry.StructureLocalizer`: SIFT → 2D–3D →
    PnP + RANSAC; a failed query counts as an infinite error) — with ``max_queries``, that many
    test frames evenly spaced over the split. Both steps are cached. Returns
    ``(rows, failures)`` like :func:`run_benchmark`: a row per scene (``method`` =
    ``active_search``, the :func:`geoloss.evaluate.summary` statistics, ``query_ms`` per test
    frame, ``map_seconds`` to build the map, ``n_points3D``, ``map_MB``, ``folder``)."""
    from geoloss.parallel import side_by_side
    from geoloss.photogrammetry import MapOptions

    options = options or MapOptions()
    if progress:
        print(f"active search: {len(datasets)} scene(s), side by side", flush=True)
    # the scenes at once: SIFT and the triangulation run on one thread each (deterministic)
    done = side_by_side(*(partial(_structure_scene, scene, str(folder), options, max_queries)
                          for scene, folder in datasets.items()), what="the structure-based column")
    rows = [row for row, _ in done if row is not None]
    failed = [failure for _, failure in done if failure is not None]
    return pd.DataFrame(rows), pd.DataFrame(failed, columns=["scene", "method", "seed", "error"])


def _structure_scene(scene: str, folder: str, options: Any, max_queries: int | None
                     ) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """One scene of :func:`structure_benchmark`: ``(row, None)``, or ``(None, failure)``."""
    from geoloss.errors import GeolossError

    try:
        out = _structure_run(Path(folder), options, max_queries)
    except GeolossError as err:  # no map (too few matches): the scene's cell stays empty
        return None, {"scene": scene, "method": STRUCTURE, "seed": 0, "error": str(err).splitlines()[0]}
    row = json.loads((out / "summary.json").read_text())
    return {"method": STRUCTURE, "scene": scene, "seed": 0, **row, "folder": str(out)}, None


def baseline_rows(datasets: Mapping[str, str | Path], base: RunConfig,
                  progress: bool = False) -> pd.DataFrame:
    """The mean training pose and nearest-image retrieval by the frozen backbone's pooled
    features (:mod:`geoloss.baselines`, on the features the runs trained on) per scene: rows
    like :func:`run_benchmark`'s (``method`` ``mean_pose`` / ``retrieval``, seed 0)."""
    from geoloss import baselines

    rows = []
    head = base.head if base.regime == "heads" else "posenet"
    for scene, folder in datasets.items():
        table = read_table(folder)
        found = {"mean_pose": baselines.mean_pose(table, "test"),
                 "retrieval": baselines.descriptor_retrieval(
                     table, "test", base.backbone, base.short_side, base.crop, progress=progress,
                     head=head)}
        for method, errors in found.items():
            rows.append({"method": method, "scene": scene, "seed": 0,
                         **evaluate.summary(errors).to_dict()})
    return pd.DataFrame(rows)
