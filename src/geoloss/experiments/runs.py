"""Training runs: one cached run (:func:`run`), and a grid of them executed locally or on Dask.

A *run* is one :class:`~geoloss.config.RunConfig` trained (:func:`geoloss.regimes.train_run`) and
evaluated on the test split (and the ``novel`` split where there is one). Each run is a step of
the cache (``"loss-runs"``) keyed by the dataset's images and
:meth:`~geoloss.config.RunConfig.key`, so a chapter re-executed after a prose change trains
nothing, and a changed cell of a grid trains only that cell. A cached run keeps its per-frame
errors, its training log and its summary; the checkpoint (~80 MB of weights and Adam state) is
not kept.

A chapter's grid (scenes × methods × seeds) is a list of :class:`~geoloss.config.RunConfig`.
:func:`run_grid` trains the uncached ones through one executor interface and returns a row per
run plus a table of the runs that failed:

* **local processes** (the default): ``workers`` spawned processes, one core each, the longest
  runs first;
* **Dask distributed** (``scheduler="tcp://HOST:8786"``, a ``distributed.Client`` or a
  ``LocalCluster``): one task per run, submitted with retries. The step cache must be on a
  filesystem every worker sees (``$GEOLOSS_CACHE``); each task returns its summary row through
  its future, so the client needs nothing from a worker's disk but the run folder the row names.
  A worker that dies mid-run (killed, out of memory) has its task rescheduled on another worker
  by the scheduler; since a run is seeded and its cache entry is written atomically, the rerun
  gives the same numbers.

A failed run (an exception in training) is reported by scene and method, and the other runs go
on. One progress bar counts the grid's runs, with ``cached`` / ``failed`` in its postfix.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pandas as pd

from geoloss import datasets, evaluate
from geoloss.cache import cached_dir, stat_fingerprint
from geoloss.config import RunConfig
from geoloss.errors import WorkersDied, require_main_guard

__all__ = ["DaskExecutor", "Executor", "LocalProcesses", "executor", "prepare_features", "run",
           "mc_samples", "read_table", "run_grid", "run_key", "task_key"]

_RUNS_VERSION = 7  # 7: features channels-last (rounding-level changes); 6: the shared head 32 × 1024 (its sizes are no config field); 5: errors.csv holds the estimate
#: retries of a Dask task whose run raised (a dead worker's task is rescheduled regardless)
DASK_RETRIES = 1
#: MC-dropout passes of a Bayesian PoseNet run's evaluation (Kendall & Cipolla 2016 use 40)
MC_SAMPLES = 40
_TABLES: dict[tuple, pd.DataFrame] = {}


def read_table(dataset: str | Path | None) -> pd.DataFrame:
    """The pose table of a run's dataset (:func:`geoloss.datasets.read_dataset`), read once per
    process while the folder stays the same (a worker serves many runs of few datasets; a
    dataset rewritten into place is a new folder: another inode or mtime)."""
    if not dataset:
        raise ValueError("the run config names no dataset (RunConfig(dataset=...))")
    try:
        st = os.stat(dataset)
        key: tuple = (str(dataset), st.st_ino, st.st_mtime_ns)
    except OSError:
        return datasets.read_dataset(dataset)  # its own one-line error
    if key not in _TABLES:
        _TABLES[key] = datasets.read_dataset(dataset)
    return _TABLES[key]


def _images_fingerprint(table: pd.DataFrame) -> list:
    """Each image's ``[path, split, size, mtime]`` (a re-split dataset is a new one)."""
    return [[path, split, size, mtime] for (path, size, mtime), split in
            zip(stat_fingerprint(table["image"]), table["split"], strict=True)]


def mc_samples(config: RunConfig) -> int | None:
    """MC-dropout passes a run is evaluated with: :data:`MC_SAMPLES` for Bayesian PoseNet
    (``head="bayesian"``, whose estimate is the samples' mean), None (one pass) otherwise."""
    return MC_SAMPLES if config.head == "bayesian" else None


def run_key(config: RunConfig, table: pd.DataFrame) -> tuple[dict, str]:
    key = {"images": _images_fingerprint(table), "run": config.key(), "version": _RUNS_VERSION}
    if mc_samples(config):  # only the Bayesian runs' key: the others' caches stay valid
        key["mc_samples"] = mc_samples(config)
    if config.n_crops > 1:  # their crops were once drawn per run seed (each run extracted its own)
        from geoloss.regimes import CROP_SEED

        key["crop_seed"] = CROP_SEED
    name = f"{Path(str(config.dataset)).name}-loss{config.loss_id.replace('*', 'star')}-seed{config.seed}"
    return key, name


def run(config: RunConfig, table: pd.DataFrame | None = None, progress: bool = False) -> Path:
    """Train and evaluate one run (cached); returns its folder.

    ``table``: ``config.dataset`` already read (else it is read here). The folder holds
    ``errors.csv`` (per test frame: the image, the estimate px_hat … qz_hat, position_error_m,
    rotation_error_deg, failed; a Bayesian
    PoseNet run's pose is the mean of :data:`MC_SAMPLES` MC-dropout passes, and its file adds
    the uncertainties position_uncertainty_m2 and rotation_uncertainty),
    ``summary.json`` (:func:`geoloss.evaluate.summary`, ``train_seconds``, the loss ID, seed and
    options) and the trainer's ``log.jsonl``; a dataset with a ``novel`` split (the suite's second
    test split, paths no training sequence went) also gets ``errors_novel.csv`` and ``novel_*``
    statistics.
    """
    import torch

    from geoloss import regimes

    table = read_table(config.dataset) if table is None else table
    key, name = run_key(config, table)
    splits = ["test"] + (["novel"] if (table["split"] == "novel").any() else [])

    def build(folder: Path) -> None:
        import time

        started = time.perf_counter()
        # the run's only checkpoint is its last: it is not kept, so nothing to resume from
        checkpoint = regimes.train_run(replace(config, checkpoint_every=config.iterations),
                                       folder, table, progress=progress)
        model, _ = regimes.load_run(checkpoint)
        summary: dict[str, Any] = {"train_seconds": time.perf_counter() - started}
        # the estimate is kept beside its error: chapter 4.1 refines it by rendering
        columns = ["image", "px_hat", "py_hat", "pz_hat", "qw_hat", "qx_hat", "qy_hat", "qz_hat",
                   "position_error_m", "rotation_error_deg", "failed"]
        if mc_samples(config):
            columns += ["position_uncertainty_m2", "rotation_uncertainty"]
        for split in splits:
            torch.manual_seed(config.seed)  # the MC-dropout masks
            predictions = regimes.predict_split(model, config, table, split, progress=progress,
                                                mc_samples=mc_samples(config))
            suffix = "" if split == "test" else f"_{split}"
            predictions[columns].to_csv(folder / f"errors{suffix}.csv", index=False)
            prefix = "" if split == "test" else f"{split}_"
            summary.update({f"{prefix}{k}": v for k, v in evaluate.summary(predictions).to_dict().items()})
        summary.update({"loss_id": config.loss_id, "seed": config.seed,
                        "beta_scale": config.beta_scale, "iterations": config.iterations,
                        **config.loss_options})
        (folder / "summary.json").write_text(json.dumps(summary, indent=1))
        Path(checkpoint).unlink(missing_ok=True)  # the weights are not needed again

    return cached_dir("loss-runs", key, build, name=name)


def prepare_features(config: RunConfig, table: pd.DataFrame | None = None,
                     progress: bool = False) -> None:
    """Extract the frozen backbone's features of every split of ``config``'s dataset once (heads
    regime; cached), before parallel runs, which would otherwise all extract the same features
    at the same time."""
    if config.regime != "heads":
        return
    from geoloss import features, regimes

    table = read_table(config.dataset) if table is None else table

    model = regimes.build_model(config)
    features.extract_features(model, table, "train", config.short_side, config.crop,
                              progress=progress, n_crops=config.n_crops, seed=regimes.CROP_SEED)
    for split in ("test", "novel"):
        if (table["split"] == split).any():
            features.extract_features(model, table, split, config.short_side, config.crop,
                                      progress=progress)


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(n)


def _train_one(config: RunConfig) -> dict[str, Any]:
    """Train (or read) one run; its summary row with ``folder``. The task of every executor."""
    folder = run(config, read_table(config.dataset))
    row = json.loads((folder / "summary.json").read_text())
    row["folder"] = str(folder)
    return row


def _dask_task(config: RunConfig, threads: int) -> dict[str, Any]:
    _threads(threads)
    return _train_one(config)


class Executor:
    """Runs ``fn(item)`` for every item; yields ``(position, result, error)`` as each finishes
    (``position`` in ``items``; ``error``: the exception's one-line text, or None)."""

    def map(self, fn: Callable[[RunConfig], dict], items: list[RunConfig]
            ) -> Iterator[tuple[int, dict | None, str | None]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release what the executor started."""


class LocalProcesses(Executor):
    """``workers`` spawned processes on this machine, one torch thread each (1: in this process)."""

    def __init__(self, workers: int = 1) -> None:
        self.workers = max(1, int(workers))

    def map(self, fn, items):
        if self.workers == 1 or len(items) == 1:
            for i, item in enumerate(items):
                try:
                    yield i, fn(item), None
                except Exception as err:  # reported per run; Ctrl-C still stops the grid
                    yield i, None, _one_line(err)
            return
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool
        from multiprocessing import get_context

        require_main_guard(f"training on {self.workers} processes")

        with ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"),
                                 initializer=_threads, initargs=(1,)) as pool:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            for future in as_completed(futures):
                error = future.exception()
                if isinstance(error, BrokenProcessPool):  # no run can finish: say why, once
                    raise WorkersDied(f"training on {self.workers} processes") from None
                yield (futures[future], None if error else future.result(),
                       _one_line(error) if error else None)


class DaskExecutor(Executor):
    """One Dask task per run on a ``distributed`` cluster.

    ``scheduler``: an address (``tcp://HOST:8786``), a ``distributed.Client``, or a cluster
    object (``LocalCluster``). ``threads``: torch threads per run (one per worker thread).
    """

    def __init__(self, scheduler: Any, threads: int = 1) -> None:
        from distributed import Client

        self.threads = int(threads)
        if isinstance(scheduler, Client):
            self.client, self._own = scheduler, False
        else:
            self.client, self._own = Client(scheduler), True

    def map(self, fn, items):
        from distributed import as_completed

        task = _dask_task if fn is _train_one else fn
        args = (self.threads,) if task is _dask_task else ()
        futures = {self.client.submit(task, item, *args, retries=DASK_RETRIES, pure=False,
                                      key=task_key(item)): i
                   for i, item in enumerate(items)}
        for future in as_completed(futures):
            i = futures[future]
            if future.status == "finished":
                yield i, future.result(), None
            else:
                yield i, None, _one_line(future.exception())

    def close(self) -> None:
        if self._own:
            self.client.close()


def executor(workers: int | None = None, scheduler: Any = None) -> Executor:
    """The executor of a grid: Dask when ``scheduler`` is given (or ``$GEOLOSS_SCHEDULER``),
    else ``workers`` local processes (default ``$GEOLOSS_WORKERS`` or 1)."""
    scheduler = scheduler if scheduler is not None else os.environ.get("GEOLOSS_SCHEDULER") or None
    if scheduler is not None:
        return DaskExecutor(scheduler)
    return LocalProcesses(int(workers or os.environ.get("GEOLOSS_WORKERS") or 1))


def task_key(config: RunConfig) -> str:
    """The Dask key of a run: readable (scene, loss, seed) and unique (a hash of the config)."""
    import hashlib

    digest = hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:12]
    return f"run-{Path(str(config.dataset)).name}-{config.loss_id}-seed{config.seed}-{digest}"


def _one_line(error: BaseException | None) -> str:
    text = f"{type(error).__name__}: {error}" if error is not None else "unknown error"
    return text.splitlines()[0] if text else text


def run_grid(configs: Iterable[RunConfig], workers: int | None = None, scheduler: Any = None,
             progress: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every run of ``configs`` (cached ones read, the rest trained by :func:`executor`).

    Returns ``(runs, failures)``: ``runs`` has one row per run that finished, in the order of
    ``configs`` (the summary statistics, loss_id, seed, options, ``position`` — the index in
    ``configs`` —, ``scene``, ``cell`` — the loss and options, seeds pooled — and ``folder``);
    ``failures`` one row per failed run (``position``, ``scene``, ``cell``, ``seed``, ``error``).
    """
    from tqdm.auto import tqdm

    from geoloss.cache import is_cached

    configs = list(configs)
    tables = {str(c.dataset): read_table(c.dataset) for c in configs}
    rows: dict[int, dict] = {}
    failed: list[dict] = []
    todo = []
    for i, c in enumerate(configs):
        key, name = run_key(c, tables[str(c.dataset)])
        if is_cached("loss-runs", key, name=name):
            rows[i] = _train_one(c)
        else:
            todo.append(i)
    bar = tqdm(total=len(configs), desc="runs", unit="run", disable=not progress)
    bar.update(len(rows))
    bar.set_postfix(cached=len(rows), failed=0)
    if todo:
        for c in {(c.dataset, c.regime, c.backbone, c.head, c.short_side, c.crop, c.n_crops): c
                  for c in (configs[i] for i in todo)}.values():
            prepare_features(c, tables[str(c.dataset)])
        # longest first, so that no long run starts last while the other workers idle
        order = sorted(todo, key=lambda i: -configs[i].iterations)
        pool = executor(workers, scheduler)
        try:
            for position, row, error in pool.map(_train_one, [configs[i] for i in order]):
                config = configs[order[position]]
                if error is None:
                    rows[order[position]] = row
                else:
                    failed.append({"position": order[position],
                                   "scene": Path(str(config.dataset)).name, "cell": config.label(),
                                   "seed": config.seed, "error": error})
                bar.update(1)
                bar.set_postfix(cached=len(configs) - len(todo), failed=len(failed))
        finally:
            pool.close()
    bar.close()
    out = []
    for i in sorted(rows):
        row = dict(rows[i])
        row["position"] = i
        row["scene"] = Path(str(configs[i].dataset)).name
        row["cell"] = configs[i].label()
        out.append(row)
    return (pd.DataFrame(out),
            pd.DataFrame(failed, columns=["position", "scene", "cell", "seed", "error"]))
