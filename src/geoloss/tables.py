"""Tables the book shows: our numbers beside the thesis' (pandas DataFrames)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from geoloss import datasets, thesis

#: the thesis' (dataset, scene) a dataset folder stands for (:func:`geoloss.thesis.scene_for`)
thesis_scene_for = thesis.scene_for


def dataset_sizes(root: str | Path | None = None,
                  extra: Mapping[str, str | Path | pd.DataFrame] | None = None) -> pd.DataFrame:
    """``tab:datasetsizes`` recomputed for the datasets present under ``root``, beside the thesis.

    Ours: the extents of the camera positions (max − min per axis, metres), the numbers of
    training and test images. One row per thesis scene (ours empty where absent) plus one per
    present dataset that the thesis does not have. ``extra`` adds datasets that live elsewhere
    (e.g. the rendered synthetic suite in the step cache): ``{"synthetic/chess": path}``, or
    their pose table (a suite scene's planned poses, not rendered).
    """
    paper = thesis.dataset_sizes().rename(
        columns={"extents_m": "thesis_extents_m", "n_train": "thesis_n_train",
                 "n_test": "thesis_n_test"}
    )
    ours = []
    found = [(r.dataset, r.scene, r.path) for r in datasets.discover(root).itertuples(index=False)]
    for source, path in (extra or {}).items():
        dataset, _, scene = source.partition("/")
        found.append((dataset, scene, path))
    for dataset, scene, path in found:
        summary = datasets.summarize(path if isinstance(path, pd.DataFrame) else datasets.read_dataset(path))
        match = thesis_scene_for(dataset, scene)
        ours.append({
            "dataset": match[0] if match else dataset,
            "scene": match[1] if match else scene,
            "source": f"{dataset}/{scene}",
            "extents_m": thesis.format_extents(tuple(round(float(v), 1) for v in summary["extent_m"])),
            "n_train": summary["n_train"],
            "n_test": summary["n_test"],
        })
    ours_df = pd.DataFrame(ours, columns=["dataset", "scene", "source", "extents_m", "n_train",
                                          "n_test"])
    # thesis order; a scene present several times (plain and rich variants) gets several rows;
    # datasets the thesis does not have come last
    paper["_order"] = range(len(paper))
    table = paper.merge(ours_df, on=["dataset", "scene"], how="outer", sort=False)
    table = table.sort_values(["_order", "source"], kind="stable", na_position="last")
    table = table.drop(columns="_order")
    for col in ("thesis_n_train", "thesis_n_test", "n_train", "n_test"):
        table[col] = table[col].astype("Int64")
    return table.reset_index(drop=True)[
        ["dataset", "scene", "thesis_extents_m", "thesis_n_train", "thesis_n_test", "source",
         "extents_m", "n_train", "n_test"]
    ]


def styled(table: pd.DataFrame, precision: int = 2):
    """A table as the book shows it: missing values as '—', fixed precision; the index is shown
    when it labels the rows ("ID 0", "mean training pose") and hidden when it only counts them
    (an unnamed 0 … n − 1)."""
    counts_rows = isinstance(table.index, pd.RangeIndex) and table.index.name is None
    style = table.style.hide(axis="index") if counts_rows else table.style
    return style.format(na_rep="—", precision=precision)


#: the benchmark's methods as the book's table heads them
METHOD_LABELS = {"active_search": "Active Search", "geometric": "Learned weighting",
                 "reprojection": "Reprojection (Geometric PoseNet)", "lstm": "LSTM",
                 "bayesian": "Bayesian", "posenet": "PoseNet", "proposed": "Proposed",
                 "retrieval": "retrieval", "mean_pose": "mean pose"}


def styled_benchmark(table: pd.DataFrame, exclude: tuple[str, ...] = ("retrieval", "mean_pose")):
    """A :func:`geoloss.experiments.benchmark.benchmark_table` as the book shows it: metres to
    2 decimals, degrees to 1 (3 and 2 under 1), missing cells '—', and in each row the smallest
    position and the smallest rotation error in bold (as the thesis marks its best), the
    ``exclude`` columns (baselines) never; methods headed by :data:`METHOD_LABELS`."""
    import numpy as np

    def bold(row: pd.Series) -> list[str]:
        out = [""] * len(row)
        for unit in ("m", "°"):
            cols = [i for i, (method, u) in enumerate(row.index) if u == unit and method not in exclude]
            values = np.array([row.iloc[i] for i in cols], dtype=float)
            if np.isfinite(values).any():
                best = np.nanmin(values)
                for i, v in zip(cols, values, strict=True):
                    if np.isfinite(v) and np.isclose(v, best):
                        out[i] = "font-weight: bold"
        return out

    def number(unit: str):
        def fmt(v: float) -> str:
            if not np.isfinite(v):
                return "—" if np.isnan(v) else "∞"
            digits = (2 if unit == "m" else 1) + (1 if abs(v) < 1 else 0)
            return f"{v:.{digits}f}"
        return fmt

    formats = {col: number(col[1]) for col in table.columns}
    return (table.style.apply(bold, axis=1).format(formats)
            .format_index(lambda m: METHOD_LABELS.get(m, m), axis=1, level=0))
