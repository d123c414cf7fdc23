"""Experiment 2.3's results as the thesis shows them, and the chapter's verdicts.

* :func:`benchmark_table`: ``tab:benchresults1`` / ``tab:benchresults2`` — per scene our row
  (the mean over seeds) above the thesis' cell, averages per dataset group and Cambridge's
  ``Average¹`` (:func:`geoloss.tables.styled_benchmark` marks the best of each row);
* :func:`claim_test`, :func:`claim_verdict`: the proposed loss against the default on a dataset
  group, paired by scene and seed, judged against the abstract's claim;
* :func:`scene_errors`, :func:`cumulative_claims`: ``tab:cumhists`` and what its text reads
  from it, measured;
* :func:`uncertainty_table`: whether Bayesian PoseNet's MC-dropout spread tracks its error;
* :func:`learned_summary`, :func:`threshold_table`, :func:`flatness`, :func:`scene_table`.

Inputs are the rows of :mod:`geoloss.experiments.benchmark` (``run_benchmark``,
``structure_benchmark``, ``baseline_rows``): one per run, with ``scene``, ``method``, ``seed``
and the :func:`geoloss.evaluate.summary` statistics.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss import thesis
from geoloss.experiments.benchmark import (
    BASELINES,
    DATASET_NAMES,
    METHODS,
    THESIS_CELLS,
    THESIS_ORDER,
    thesis_scene,
)
from geoloss.experiments.runs import read_table
from geoloss.experiments.stats import t_interval
from geoloss.verdicts import Verdict

__all__ = ["bayesian_frames", "benchmark_table", "claim_test", "claim_verdict", "cumulative_claims",
           "flatness", "learned_summary", "read_log", "scene_errors", "scene_table",
           "threshold_table", "uncertainty_table"]


# --- tab:benchresults1 / tab:benchresults2 ----------------------------------------------------------


def _group_of(scene: str) -> str:
    found = thesis_scene(scene)
    return found[0] if found else "other"


def benchmark_table(results: pd.DataFrame, groups: Iterable[str] | None = None,
                    split: str = "test") -> pd.DataFrame:
    """``tab:benchresults1`` / ``tab:benchresults2`` from our results, the thesis' beside.

    ``results``: rows of :func:`run_benchmark`, :func:`structure_benchmark` and
    :func:`baseline_rows` together. Rows: per dataset group (the thesis' order), each scene as
    ``ours`` (the mean over seeds of the median errors) and ``thesis`` (its cell, where it has
    one: the thesis' Geometric PoseNet beside our ``reprojection`` column, :data:`THESIS_CELLS`;
    learned weighting, ``geometric``, has none), then ``Average`` (over the group's scenes that
    every shown method has; the thesis' row over the same scenes) and for Cambridge
    ``Average¹`` (the thesis' four scenes, when all are here). Columns: ``(method, "m")`` and ``(method, "°")`` in the thesis' order, the
    baselines last. ``groups``: the thesis datasets to show (``"7scenes"``, ``"cambridge"``:
    ``tab:benchresults1``; ``"university"``: ``tab:benchresults2``; ``"other"``: scenes the
    thesis does not have); default all. :func:`geoloss.tables.styled_benchmark` shows it with
    the best in bold.
    """
    if groups is not None:
        results = results[results["scene"].map(_group_of).isin(list(groups))]
    prefix = "" if split == "test" else f"{split}_"
    pm, rm = f"{prefix}median_position_m", f"{prefix}median_rotation_deg"
    means = results.groupby(["scene", "method"], sort=False)[[pm, rm]].mean()
    present = list(dict.fromkeys(results["method"]))
    methods = [m for m in (*THESIS_ORDER, *METHODS) if m in present]
    methods = list(dict.fromkeys(methods)) + [b for b in BASELINES if b in present]
    paper = thesis.benchmark_results().set_index(["dataset", "scene", "method"])
    scenes = list(dict.fromkeys(results["scene"]))
    groups = sorted({_group_of(s) for s in scenes},
                    key=lambda g: list(DATASET_NAMES).index(g) if g in DATASET_NAMES else 99)
    columns = pd.MultiIndex.from_product([methods, ["m", "°"]])
    rows: dict[tuple[str, str, str], list[float]] = {}

    def ours(scene: str) -> list[float]:
        return [float(means.loc[(scene, m), col]) if (scene, m) in means.index else math.nan
                for m in methods for col in (pm, rm)]

    def theirs(scene: str) -> list[float]:
        found = thesis_scene(scene)
        out = []
        for m in methods:
            cells = THESIS_CELLS.get(m, m)  # the reprojection loss stands for its "geometric"
            key = (*found, cells) if found and cells else None
            cell = paper.loc[key] if key is not None and key in paper.index else None
            out += [math.nan, math.nan] if cell is None else [float(cell.position_m),
                                                              float(cell.rotation_deg)]
        return out

    for group in groups:
        name = DATASET_NAMES.get(group, group)
        members = [s for s in scenes if _group_of(s) == group]
        for scene in members:
            rows[(name, scene, "ours")] = ours(scene)
            if thesis_scene(scene) is not None:
                rows[(name, scene, "thesis")] = theirs(scene)
        averages = [("Average", members)]
        if group == "cambridge":
            four = thesis.THESIS_BENCHMARK_AVERAGES["cambridge"]["scenes"]
            chosen = [s for s in members if thesis_scene(s)[1] in four]
            if len({thesis_scene(s)[1] for s in chosen}) == len(four):
                # the same scenes: one row, under the thesis' name for it
                averages = [("Average¹", chosen)] if len(chosen) == len(members) else \
                    [*averages, ("Average¹", chosen)]
        if len(members) < 2:
            continue
        for label, chosen in averages:
            o = np.array([ours(s) for s in chosen], dtype=float)
            t = np.array([theirs(s) for s in chosen], dtype=float)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a missing cell stays NaN
                rows[(name, label, "ours")] = list(np.mean(o, axis=0))  # NaN where a scene lacks it
                rows[(name, label, "thesis")] = list(np.mean(t, axis=0))
    table = pd.DataFrame.from_dict(rows, orient="index", columns=columns)
    table.index = pd.MultiIndex.from_tuples(table.index, names=["dataset", "scene", "source"])
    return table.dropna(how="all")


# --- the claim: proposed against default, per dataset group ---------------------------------------


def claim_test(runs: pd.DataFrame, dataset: str = "university", a: str = "proposed",
               b: str = "posenet", split: str = "test") -> pd.DataFrame:
    """Method ``a`` against ``b`` on the scenes of a thesis dataset group, paired by scene and
    seed. Per metric (median position, median rotation): the pairs and scenes, the mean
    relative change ``(a − b) / b`` over the pairs (%) with its 95 % t-interval and the paired
    t-test's p-value (on the relative changes), how many pairs ``a`` won, the change of the
    group average (``mean_s a / mean_s b − 1``, as the thesis computes it from its averages) and
    the thesis' change of the same group average (%)."""
    from scipy import stats

    prefix = "" if split == "test" else f"{split}_"
    in_group = runs[runs["scene"].map(_group_of) == dataset]
    left = in_group[in_group["method"] == a].set_index(["scene", "seed"])
    right = in_group[in_group["method"] == b].set_index(["scene", "seed"])
    pairs = left.index.intersection(right.index)
    avg = thesis.THESIS_BENCHMARK_AVERAGES.get(dataset, {})
    rows = []
    for i, metric in enumerate((f"{prefix}median_position_m", f"{prefix}median_rotation_deg")):
        x, y = left.loc[pairs, metric].to_numpy(float), right.loc[pairs, metric].to_numpy(float)
        rel = 100 * (x - y) / y
        mean, half = t_interval(rel)
        p = float(stats.ttest_1samp(rel, 0.0).pvalue) if len(rel) > 1 else math.nan
        scene_means = pd.DataFrame({"a": x, "b": y}, index=pairs).groupby(level="scene").mean()
        ka, kb = THESIS_CELLS.get(a, a), THESIS_CELLS.get(b, b)  # the thesis' keys of a, b
        paper = (100 * (avg[ka][i] / avg[kb][i] - 1)) if ka in avg and kb in avg else math.nan
        rows.append({"metric": metric, "a": a, "b": b, "dataset": dataset, "pairs": len(pairs),
                     "scenes": int(scene_means.shape[0]), "mean_change_pct": mean, "ci95_pct": half,
                     "p_value": p, "a_wins": int(np.sum(x < y)),
                     "average_change_pct": float(100 * (scene_means["a"].mean() / scene_means["b"].mean() - 1))
                     if len(scene_means) else math.nan,
                     "thesis_average_change_pct": paper})
    return pd.DataFrame(rows)


def claim_verdict(test: pd.DataFrame) -> str:
    """The paired test of :func:`claim_test` in words, one sentence per metric, with the
    verdict on the thesis' claim that ``a`` decreases the median errors: **confirmed** (the
    interval of the relative change lies below 0), **refuted** (above 0: ``a`` is worse) or
    **inconclusive**."""
    sentences = []
    for row in test.itertuples(index=False):
        what = "position" if "position" in row.metric else "rotation"
        group = DATASET_NAMES.get(row.dataset, row.dataset)
        lo, hi = row.mean_change_pct - row.ci95_pct, row.mean_change_pct + row.ci95_pct
        if row.pairs < 2 or not math.isfinite(row.ci95_pct):
            judged = "cannot be judged (fewer than two pairs)"
        elif hi < 0:
            judged = "confirmed: the proposed loss lowers it"
        elif lo > 0:
            judged = "refuted: the proposed loss raises it"
        else:
            judged = "inconclusive: no significant change"
        paper = (f"; the thesis' averages changed by {row.thesis_average_change_pct:+.2f} %"
                 if math.isfinite(row.thesis_average_change_pct) else "")
        sentences.append(
            f"**{group}, median {what} error**, {METHODS[row.a].thesis_name} against "
            f"{METHODS[row.b].thesis_name} over {row.pairs} scene × seed pairs ({row.scenes} "
            f"scenes): {row.mean_change_pct:+.1f} % (95 % CI {lo:+.1f} … {hi:+.1f} %, p = "
            f"{row.p_value:.2g}; {row.a_wins} of {row.pairs} pairs won); the group average "
            f"changed by {row.average_change_pct:+.1f} %{paper}. The claim is **{judged}**.")
    return "\n\n".join(sentences)


def indoor_verdict(test: pd.DataFrame, group: str = "university") -> Verdict:
    """The abstract's claim (``tab:benchresults2``: the proposed loss lowers the median position
    and rotation errors on the indoor University scenes) judged on ``group``'s rows of
    :func:`claim_test`: confirmed when both intervals of the relative change lie below 0,
    refuted when either lies above 0, else inconclusive; the evidence is
    :func:`claim_verdict`'s sentences for every group."""
    rows = test[test["dataset"] == group] if len(test) else test
    judged = rows[(rows["pairs"] >= 2) & np.isfinite(rows["ci95_pct"])] if len(rows) else rows
    evidence = claim_verdict(test) if len(test) else ""
    if len(judged) < 2:
        return Verdict.of("benchmark-indoor", "not tested here", evidence,
                          why=f"fewer than two {DATASET_NAMES.get(group, group)} scene × seed pairs")
    hi = judged["mean_change_pct"] + judged["ci95_pct"]
    lo = judged["mean_change_pct"] - judged["ci95_pct"]
    status = ("confirmed" if (hi < 0).all() else "refuted" if (lo > 0).any() else "inconclusive")
    return Verdict.of("benchmark-indoor", status, evidence,
                      why="paired over scene × seed pairs; confirmed needs both 95 % intervals below 0",
                      extra={m: float(v) for m, v in zip(judged["metric"], judged["mean_change_pct"],
                                                       strict=True)})


# --- tab:cumhists ------------------------------------------------------------------------------


def scene_errors(runs: pd.DataFrame, scenes: Iterable[str], methods: Iterable[str] = ("posenet", "proposed"),
                 split: str = "test") -> dict[str, dict[str, pd.DataFrame]]:
    """Per-frame errors of every seed of each method on each scene, pooled (what a cumulative
    histogram of ``tab:cumhists`` draws): ``{scene: {thesis method name: errors}}``."""
    suffix = "" if split == "test" else f"_{split}"
    out: dict[str, dict[str, pd.DataFrame]] = {}
    for scene in scenes:
        per_method = {}
        for m in methods:
            group = runs[(runs["scene"] == scene) & (runs["method"] == m)]
            if len(group):
                per_method[METHODS[m].thesis_name if m in METHODS else m] = pd.concat(
                    [pd.read_csv(Path(f) / f"errors{suffix}.csv") for f in group["folder"]],
                    ignore_index=True)
        if per_method:
            out[scene] = per_method
    return out


def cumulative_claims(errors: Mapping[str, Mapping[str, pd.DataFrame]], a: str = "Proposed (ID 6)",
                      b: str = "PoseNet (default)") -> pd.DataFrame:
    """What ``tab:cumhists``' text says, measured per scene: the share of the error
    distribution's percentiles 5…95 at which ``a``'s error is below ``b``'s (1: ``a``'s curve
    lies left of ``b``'s everywhere — the thesis' "strictly less than" for its indoor scenes),
    and each method's largest error (the thesis: the proposed model's maximum is lower on
    Meeting, Coffee Room and Kitchen), for position and rotation."""
    percentiles = np.arange(5, 96, 1)
    rows = []
    for scene, per_method in errors.items():
        if a not in per_method or b not in per_method:
            continue
        row: dict[str, Any] = {"scene": scene}
        for kind, col in (("position", "position_error_m"), ("rotation", "rotation_error_deg")):
            ea = per_method[a][col].replace(np.nan, np.inf).to_numpy(float)
            eb = per_method[b][col].replace(np.nan, np.inf).to_numpy(float)
            qa, qb = np.percentile(ea, percentiles), np.percentile(eb, percentiles)
            row[f"{kind}: share of percentiles lower"] = float(np.mean(qa < qb))
            row[f"{kind}: max {a}"] = float(ea.max())
            row[f"{kind}: max {b}"] = float(eb.max())
        rows.append(row)
    return pd.DataFrame(rows).set_index("scene") if rows else pd.DataFrame()


#: the share of percentiles above which one curve "lies left of" the other (the thesis' "strictly
#: less than"), and below which it plainly does not
_LEFT_OF, _NOT_LEFT_OF = 0.9, 0.5


def cumhists_verdict(claims: pd.DataFrame) -> Verdict:
    """``tab:cumhists``' reading — on the indoor scenes but Conference the proposed model's
    position errors lie below the default's over the whole distribution — judged on
    :func:`cumulative_claims`: per indoor scene (University's but Conference, 7Scenes'), the
    share of percentiles 5…95 at which the proposed loss' position error is the lower one.
    Confirmed when it is ≥ 0.9 on every such scene, refuted when it is < 0.5 on most of them,
    else inconclusive (seeds pooled: a reading of the curves, as the thesis', not a test)."""
    col = "position: share of percentiles lower"
    indoor = []
    for scene in claims.index if len(claims) else []:
        where = thesis_scene(scene)
        if where and where[0] in ("university", "7scenes") and "conference" not in where[1].lower():
            indoor.append(scene)
    if not indoor:
        return Verdict.of("cumhists", "not tested here",
                          why="no indoor scene of the figure (but Conference) was run")
    shares = claims.loc[indoor, col].astype(float)
    evidence = "; ".join(f"{' '.join(thesis_scene(s) or (s,))}: {v:.0%}" for s, v in shares.items())
    if (shares >= _LEFT_OF).all():
        status = "confirmed"
    elif (shares < _NOT_LEFT_OF).sum() > len(shares) / 2:
        status = "refuted"
    else:
        status = "inconclusive"
    return Verdict.of("cumhists", status,
                      f"Share of the percentiles 5…95 at which the proposed loss' position error is "
                      f"the lower one: {evidence}.",
                      why=f"confirmed at ≥ {_LEFT_OF:.0%} on every indoor scene, refuted below "
                          f"{_NOT_LEFT_OF:.0%} on most", extra={s: float(v) for s, v in shares.items()})


def cost_verdict(cost: pd.DataFrame, a: str = "proposed", b: str = "posenet",
                 tolerance: float = 0.25) -> Verdict:
    """The claim that the geometric term leaves training time, inference time and memory as
    they are (the thesis: 10:21:31 against 10:23:33 of training), judged on the one cost the loss
    changes — the mean training time of ``a``'s runs against ``b``'s in ``cost``
    (:func:`~geoloss.experiments.benchmark.cost_table`): within ``tolerance`` (relative) —
    confirmed; beyond — refuted. The tolerance is wide because single runs' times vary by ±20 %
    on this shared CPU (the mean over a chapter's runs by less). Inference and memory are quoted,
    not judged: both losses train the same network, and those figures measure the network alone.
    The thesis' figures (:data:`geoloss.thesis.THESIS_BENCHMARK_COST`) are quoted beside ours."""
    col = "training s (mean)"
    if a not in cost.index or b not in cost.index or col not in cost.columns:
        return Verdict.of("cost-unchanged", "not tested here", why=f"no cost rows for {a} and {b}")
    ta, tb = cost.loc[a, col], cost.loc[b, col]
    if not (pd.notna(ta) and pd.notna(tb) and float(tb) > 0):
        return Verdict.of("cost-unchanged", "not tested here", why=f"no training runs of {a} and {b}")
    ratio = float(ta) / float(tb)
    t = thesis.THESIS_BENCHMARK_COST
    quoted = "; ".join(f"{c} {float(cost.loc[a, c]):.1f} against {float(cost.loc[b, c]):.1f}"
                       for c in cost.columns if c not in ("thesis name", "network", col)
                       and pd.notna(cost.loc[a, c]) and pd.notna(cost.loc[b, c]))
    evidence = (f"Training time, proposed ÷ default: {ratio:.2f} ({float(ta):.1f} s against "
                f"{float(tb):.1f} s a run); the same network's {quoted}. The thesis: "
                f"{t['training_s']['proposed'] / t['training_s']['posenet']:.3f} "
                f"({t['training_s']['proposed'] / 3600:.2f} h against "
                f"{t['training_s']['posenet'] / 3600:.2f} h on its GPU), {t['inference_ms']} ms an "
                f"inference, {t['train_MiB']} MiB to train, {t['test_MiB']} MiB to test, "
                f"{t['model_MB']} MB of weights.")
    return Verdict.of("cost-unchanged", "confirmed" if abs(ratio - 1) <= tolerance else "refuted",
                      evidence, why=f"the mean training time within {tolerance:.0%} of the default's",
                      extra={"training_time_ratio": ratio})


# --- Bayesian PoseNet's uncertainty ----------------------------------------------------------


def bayesian_frames(runs: pd.DataFrame, scene: str) -> pd.DataFrame:
    """The test frames of every Bayesian PoseNet run on ``scene``, pooled: errors and
    MC-dropout uncertainties (what :func:`geoloss.viz.plot_uncertainty` draws)."""
    group = runs[(runs["method"] == "bayesian") & (runs["scene"] == scene)]
    return pd.concat([pd.read_csv(Path(f) / "errors.csv") for f in group["folder"]],
                     ignore_index=True)


def read_log(folder: str | Path) -> pd.DataFrame:
    """A run's training log, one row per step (:func:`geoloss.train.read_log`)."""
    from geoloss.train import read_log as read

    return read(folder)


def uncertainty_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Does Bayesian PoseNet's MC-dropout uncertainty tell its large errors from its small ones?
    Per scene (its Bayesian runs' test frames pooled): Spearman's ρ between the position
    uncertainty (trace of the samples' covariance) and the position error, the same for
    rotation, and the median errors of the frames above and below the median uncertainty."""
    from scipy import stats

    rows = []
    for scene in dict.fromkeys(runs.loc[runs["method"] == "bayesian", "scene"]):
        frames = bayesian_frames(runs, scene)
        if "position_uncertainty_m2" not in frames:
            continue
        row: dict[str, Any] = {"scene": scene, "frames": len(frames)}
        for kind, err, unc in (("position", "position_error_m", "position_uncertainty_m2"),
                               ("rotation", "rotation_error_deg", "rotation_uncertainty")):
            row[f"{kind} ρ"] = float(stats.spearmanr(frames[unc], frames[err]).statistic)
            high = frames[unc] > frames[unc].median()
            row[f"{kind}: median error, uncertain half"] = float(frames.loc[high, err].median())
            row[f"{kind}: median error, confident half"] = float(frames.loc[~high, err].median())
        rows.append(row)
    return pd.DataFrame(rows).set_index("scene") if rows else pd.DataFrame()


# --- what the chapter says in words --------------------------------------------------------------


def scene_table(datasets: Mapping[str, str | Path]) -> pd.DataFrame:
    """The benchmark's scenes: the thesis dataset and scene each stands for, its training and
    test frames, and its folder's name."""
    rows = []
    for scene, folder in datasets.items():
        table = read_table(folder)
        found = thesis_scene(scene)
        rows.append({"scene": scene, "thesis dataset": DATASET_NAMES.get(found[0], found[0]) if found else "—",
                     "thesis scene": found[1] if found else "—",
                     "train frames": int((table["split"] == "train").sum()),
                     "test frames": int((table["split"] == "test").sum()), "folder": Path(folder).name})
    return pd.DataFrame(rows).set_index("scene")


def learned_summary(results: pd.DataFrame, methods: Iterable[str] = ("posenet", "proposed")) -> str:
    """Whether the regressors learned, in words: for each method the scenes (of those with
    baselines) where its seed-mean median errors beat the mean training pose, and where they
    beat nearest-image retrieval, in position and in rotation."""
    means = results.groupby(["scene", "method"])[["median_position_m", "median_rotation_deg"]].mean()
    scenes = [s for s in dict.fromkeys(results["scene"])
              if (s, "mean_pose") in means.index and (s, "retrieval") in means.index]
    out = []
    for m in methods:
        have = [s for s in scenes if (s, m) in means.index]
        if not have:
            continue
        parts = []
        for baseline in ("mean_pose", "retrieval"):
            pos = sum(means.loc[(s, m)].iloc[0] < means.loc[(s, baseline)].iloc[0] for s in have)
            rot = sum(means.loc[(s, m)].iloc[1] < means.loc[(s, baseline)].iloc[1] for s in have)
            parts.append(f"the {BASELINES[baseline]} on {pos} of {len(have)} scenes in position "
                         f"and {rot} in rotation")
        out.append(f"**{METHODS[m].thesis_name}** beats " + "; ".join(parts) + ".")
    return "\n\n".join(out)


def threshold_table(results: pd.DataFrame, scenes: Iterable[str] | None = None,
                    methods: Iterable[str] = ("posenet", "proposed")) -> pd.DataFrame:
    """Shares of test frames within 10 cm / 5°, 5 cm / 5° and 2 cm / 2° (mean over seeds, %)
    per scene and method — the accuracy measures of later benchmarks (Shotton et al. 2013)."""
    cols = {"within_10cm_5deg": "≤ 10 cm, 5° (%)", "within_5cm_5deg": "≤ 5 cm, 5° (%)",
            "within_2cm_2deg": "≤ 2 cm, 2° (%)"}
    chosen = results[results["method"].isin(list(methods))]
    if scenes is not None:
        chosen = chosen[chosen["scene"].isin(list(scenes))]
    table = 100 * chosen.groupby(["scene", "method"], sort=False)[list(cols)].mean()
    return table.rename(columns=cols)


def flatness(runs: pd.DataFrame, share: float = 0.2) -> pd.DataFrame:
    """How flat each method's learning curve ends: per method, the median over its runs of the
    relative fall of the training loss from the second-to-last to the last ``share`` of the
    steps (%; 0 = flat), and the runs' count."""
    rows = []
    for method, group in runs.groupby("method", sort=False):
        falls = []
        for folder in group["folder"]:
            loss = read_log(folder)["loss"].to_numpy(float)
            k = max(int(len(loss) * share), 1)
            if len(loss) >= 2 * k:
                before, last = loss[-2 * k:-k].mean(), loss[-k:].mean()
                falls.append(100 * (before - last) / before)
        rows.append({"method": method, "runs": len(falls),
                     "loss fall over the last steps (%)": float(np.median(falls)) if falls else math.nan})
    return pd.DataFrame(rows).set_index("method")
