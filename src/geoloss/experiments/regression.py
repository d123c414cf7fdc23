"""Chapters 2.1 and 2.2: many training runs of the loss formulations, cached, and their tables.

A *run* trains PoseNet-style heads (the CPU regime, :func:`geoloss.features.train_heads`) with
one loss configuration and one seed, then evaluates on the test split. Each run is a step of the
cache (``"loss-runs"``) keyed by the dataset's images, the loss, the seed and the training
settings, so a chapter re-executed after a prose change trains nothing, and a changed cell of a
grid trains only that cell. A cached run keeps its per-frame test errors, its training log and
its summary; the checkpoint (~80 MB of weights and Adam state) is not kept.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss import datasets, evaluate, features, losses
from geoloss.cache import cached_dir, stat_fingerprint
from geoloss.experiments.stats import aggregate
from geoloss.losses import BETA, OMEGA, formulation_table
from geoloss.train import TrainConfig

__all__ = ["HeadsSettings", "RunSpec", "compare_option", "formulation_table", "hyperparameter_grid", "iterations",
           "mean_pose_baseline", "pooled_errors", "run_errors", "run_heads", "run_study", "with_thesis"]


@dataclass(frozen=True)
class HeadsSettings:
    """Training settings shared by every run of a study.

    ``regime``: ``"heads"`` trains PoseNet's regressor heads on cached frozen-backbone features
    (the CPU regime of the ``smoke`` and ``book`` profiles); ``"finetune"`` trains the whole
    network end to end on images (the thesis' setting, the ``paper`` profile; CUDA when there).
    """

    regime: str = "heads"
    iterations: int = 300
    batch_size: int = 75
    lr: float = 1e-4
    backbone: str = "efficientnet-lite0"
    short_side: int = 256
    crop: int = 224
    n_crops: int = 1


@dataclass(frozen=True)
class RunSpec:
    """One training run: a loss ID, its options, a seed."""

    loss_id: str
    seed: int = 0
    options: Mapping[str, Any] = field(default_factory=dict)

    def label(self) -> str:
        opts = ", ".join(f"{k}={v}" for k, v in sorted(self.options.items()))
        return f"ID {self.loss_id}" + (f" ({opts})" if opts else "")


def _table(dataset: str | Path) -> pd.DataFrame:
    return datasets.read_dataset(dataset)


def _images_fingerprint(table: pd.DataFrame) -> list:
    """Each image's ``[path, split, size, mtime]`` (a re-split dataset is a new one)."""
    return [[path, split, size, mtime] for (path, size, mtime), split in
            zip(stat_fingerprint(table["image"]), table["split"], strict=True)]


def iterations(spec: RunSpec, settings: HeadsSettings) -> int:
    """Steps of a run: ``settings.iterations`` scaled like the thesis' (ID 6* trains 45 000
    instead of 30 000 iterations, so 1.5× as long)."""
    return round(settings.iterations * losses.IDS[spec.loss_id].iterations / 30_000)


def run_heads(dataset: str | Path, spec: RunSpec, settings: HeadsSettings = HeadsSettings(),
              progress: bool = False) -> Path:
    """Train and evaluate one run (cached); returns its folder.

    The folder holds ``errors.csv`` (per test frame: position_error_m, rotation_error_deg,
    failed), ``summary.json`` (:func:`geoloss.evaluate.summary` plus the run's spec) and the
    trainer's ``log.jsonl``.
    """
    table = _table(dataset)
    config = {"images": _images_fingerprint(table), "spec": asdict(spec),
              "settings": asdict(settings), "version": 1}

    def build(folder: Path) -> None:
        import torch

        train_config = TrainConfig(
            loss_id=spec.loss_id, loss_options=dict(spec.options), iterations=iterations(spec, settings),
            batch_size=settings.batch_size, lr=settings.lr, seed=spec.seed,
            checkpoint_every=iterations(spec, settings), device="cpu")
        if settings.regime == "finetune":
            train_config = replace(train_config, device="auto")
            checkpoint = features.train_finetune(settings.backbone, table, None, train_config, folder,
                                        short_side=settings.short_side, crop=settings.crop,
                                        progress=progress)
            model, _ = features.load_run(checkpoint)
            test = features.pose_dataset(table, settings.backbone, False, settings.short_side,
                                         settings.crop)
            with torch.no_grad():
                predictions = evaluate.predict(model.eval(), test)
        elif settings.regime == "heads":
            model = features.build_model(settings.backbone, seed=spec.seed)
            checkpoint = features.train_heads(
                model, table, None, train_config, folder, short_side=settings.short_side,
                crop=settings.crop, n_crops=settings.n_crops, progress=progress)
            test = features.extract_features(model, table, "test", settings.short_side,
                                             settings.crop, progress=progress)
            with torch.no_grad():
                predictions = evaluate.predict(features.HeadModel(model).eval(), test)
        else:
            raise ValueError(f"regime must be 'heads' or 'finetune', got {settings.regime!r}")
        predictions[["position_error_m", "rotation_error_deg", "failed"]].to_csv(
            folder / "errors.csv", index=False)
        summary = evaluate.summary(predictions).to_dict()
        summary.update({"loss_id": spec.loss_id, "seed": spec.seed, **dict(spec.options)})
        (folder / "summary.json").write_text(json.dumps(summary, indent=1))
        Path(checkpoint).unlink(missing_ok=True)  # the weights are not needed again

    name = f"{Path(dataset).name}-loss{spec.loss_id.replace('*', 'star')}-seed{spec.seed}"
    return cached_dir("loss-runs", config, build, name=name)


def run_study(dataset: str | Path, specs: Iterable[RunSpec],
              settings: HeadsSettings = HeadsSettings(), progress: bool = True) -> pd.DataFrame:
    """Every run of ``specs`` (cached ones are read, not retrained) → one row per run.

    Columns: loss_id, seed, each option, the summary statistics, ``cell`` (the spec's label
    without the seed) and ``folder``.
    """
    from tqdm.auto import tqdm

    specs = list(specs)
    rows = []
    for spec in tqdm(specs, desc="runs", unit="run", disable=not progress):
        folder = run_heads(dataset, spec, settings)
        row = json.loads((folder / "summary.json").read_text())
        row["cell"] = spec.label()
        row["folder"] = str(folder)
        rows.append(row)
    return pd.DataFrame(rows)


def run_errors(results: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Per-frame test errors of each run, keyed by the row's index."""
    return {idx: pd.read_csv(Path(folder) / "errors.csv")
            for idx, folder in results["folder"].items()}


def pooled_errors(results: pd.DataFrame, by: str | list[str]) -> dict[str, pd.DataFrame]:
    """Per-frame errors of all seeds of each group (for cumulative histograms)."""
    errors = run_errors(results)
    out = {}
    for key, group in results.groupby(by, sort=False):
        label = key if isinstance(key, str) else ", ".join(map(str, np.atleast_1d(key)))
        out[f"ID {label}"] = pd.concat([errors[i] for i in group.index], ignore_index=True)
    return out


def with_thesis(aggregated: pd.DataFrame) -> pd.DataFrame:
    """Put the thesis' Chess medians (``tab:lossforms``) beside aggregated results per loss ID."""
    out = aggregated.copy()
    out.insert(1, "thesis_position_m", out["loss_id"].map(lambda i: losses.IDS[i].chess_median_m))
    out.insert(2, "thesis_rotation_deg",
               out["loss_id"].map(lambda i: losses.IDS[i].chess_median_deg))
    return out


def compare_option(default_runs: pd.DataFrame, other_runs: pd.DataFrame, option: str,
                   default: Any, ids: Iterable[str]) -> pd.DataFrame:
    """Aggregates of the same IDs trained with ``option`` at its ``default`` and another value,
    side by side (rows: loss ID × option value)."""
    ids = list(ids)
    left = default_runs[default_runs["loss_id"].isin(ids)].copy()
    left[option] = default if option not in left or left[option].isna().all() else left[option]
    left[option] = left[option].fillna(default)
    both = pd.concat([left, other_runs], ignore_index=True)
    both["loss_id"] = pd.Categorical(both["loss_id"], categories=ids, ordered=True)
    out = aggregate(both.sort_values(["loss_id", option], kind="stable"), ["loss_id", option])
    out["loss_id"] = out["loss_id"].astype(str)
    return out


def hyperparameter_grid(seeds: Iterable[int], factors: Iterable[float] = (1.2, 1.5, 1.8),
                        scales: Iterable[float] = (0.5, 2.0)) -> list[RunSpec]:
    """Experiment 2.2's grid around the proposed loss, one axis at a time (× every seed):

    * the rotation factor of ID 6 (1.2, 1.5, 1.8 = IDs 7, 6, 8);
    * the geometric weights γ = (γ_θ, γ_d) of ‖d‖²(1 − cos θ) and ‖d‖, each scaled by ``scales``;
    * PoseNet's default (ID 0) with its position weights ω and rotation weights β scaled.
    """
    ids = {1.2: "7", 1.5: "6", 1.8: "8"}
    specs = []
    for seed in seeds:
        for f in factors:
            specs.append(RunSpec(ids[f], seed) if f in ids
                         else RunSpec("6", seed, {"rotation_factor": f}))
        for k in scales:
            specs.append(RunSpec("6", seed, {"gamma": (k, 1.0)}))
            specs.append(RunSpec("6", seed, {"gamma": (1.0, k)}))
        specs.append(RunSpec("0", seed))
        for k in scales:
            specs.append(RunSpec("0", seed, {"omega": tuple(k * w for w in OMEGA)}))
            specs.append(RunSpec("0", seed, {"beta": tuple(k * b for b in BETA)}))
    return specs


def mean_pose_baseline(dataset: str | Path) -> pd.Series:
    """What a network that learned nothing would score: every test frame predicted as the mean
    training pose (mean position; the quaternion of the largest eigenvector of Σ q qᵀ, the
    chordal mean). Same statistics as :func:`geoloss.evaluate.summary`."""
    table = _table(dataset)
    p, q = datasets.poses_of(table)
    train = (table["split"] == "train").to_numpy()
    _, vectors = np.linalg.eigh(q[train].T @ q[train])
    n_test = int((~train).sum())
    p_hat = np.tile(p[train].mean(0), (n_test, 1))
    q_hat = np.tile(vectors[:, -1], (n_test, 1))
    return evaluate.summary(evaluate.errors(p_hat, q_hat, p[~train], q[~train]))
