"""Statistics over seeds: means with t-intervals, paired comparisons and their verdicts.

The thesis reports single runs; here every cell has several seeds and the chapters report the
mean with a 95 % t-interval, and paired differences across seeds (:func:`paired_comparison`),
with a plain-language verdict computed from them (:func:`verdict`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import pandas as pd

__all__ = ["METRICS", "aggregate", "paired_comparison", "t_interval", "verdict"]

METRICS = ("median_position_m", "median_rotation_deg")


def t_interval(values: Iterable[float], confidence: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its ``confidence`` Student-t interval (NaN for n < 2)."""
    from scipy import stats

    x = np.asarray(list(values), dtype=float)
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return (float(x.mean()) if len(x) else math.nan), math.nan
    half = stats.t.ppf(0.5 + confidence / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(half)


def aggregate(results: pd.DataFrame, by: str | list[str],
              metrics: Iterable[str] = METRICS) -> pd.DataFrame:
    """Mean ± 95 % interval over seeds of each metric, per group: columns ``<metric>_mean``,
    ``<metric>_ci95`` (half-width), and ``n_seeds``."""
    rows = []
    for key, group in results.groupby(by, sort=False, dropna=False):
        row = dict(zip([by] if isinstance(by, str) else by, np.atleast_1d(key), strict=True))
        for metric in metrics:
            row[f"{metric}_mean"], row[f"{metric}_ci95"] = t_interval(group[metric])
        row["n_seeds"] = len(group)
        rows.append(row)
    return pd.DataFrame(rows)


def paired_comparison(results: pd.DataFrame, a: str, b: str, key: str = "loss_id",
                      metrics: Iterable[str] = METRICS) -> pd.DataFrame:
    """Run ``a`` minus run ``b`` of the same seed, per metric: mean difference, its 95 % interval,
    the paired t-test's p-value and how many seeds ``a`` won (smaller error)."""
    from scipy import stats

    left = results[results[key] == a].set_index("seed")
    right = results[results[key] == b].set_index("seed")
    seeds = left.index.intersection(right.index)
    rows = []
    for metric in metrics:
        diff = (left.loc[seeds, metric] - right.loc[seeds, metric]).to_numpy(float)
        mean, half = t_interval(diff)
        p = float(stats.ttest_rel(left.loc[seeds, metric], right.loc[seeds, metric]).pvalue) \
            if len(seeds) > 1 else math.nan
        rows.append({"metric": metric, "a": a, "b": b, "n_seeds": len(seeds),
                     "mean_difference": mean, "ci95": half, "p_value": p,
                     "a_wins": int(np.sum(diff < 0))})
    return pd.DataFrame(rows)


def verdict(comparison: pd.DataFrame) -> str:
    """One plain sentence per metric on whether ``a`` beats ``b`` (the interval excludes 0)."""
    sentences = []
    for row in comparison.itertuples(index=False):
        unit = "m" if row.metric.endswith("_m") else "°"
        what = "position" if "position" in row.metric else "rotation"
        lo, hi = row.mean_difference - row.ci95, row.mean_difference + row.ci95
        if not math.isfinite(row.ci95):
            judgement = "cannot be judged (fewer than two paired seeds)"
        elif hi < 0:
            judgement = f"ID {row.a} is better"
        elif lo > 0:
            judgement = f"ID {row.a} is worse"
        else:
            judgement = "no significant difference"
        sentences.append(
            f"**Median {what} error**, ID {row.a} − ID {row.b}: {row.mean_difference:+.3g} {unit} "
            f"(95 % CI {lo:+.3g} … {hi:+.3g}; {row.a_wins} of {row.n_seeds} seeds won by "
            f"ID {row.a}): **{judgement}**.")
    return "\n\n".join(sentences)
