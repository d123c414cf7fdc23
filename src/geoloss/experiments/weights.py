"""Chapters 2.1 and 2.2: where the loss' weights act — the β trade-off curve and the learning curve.

In a regime where position and rotation read the same trained layers (the ``cpu-shared`` preset,
:data:`geoloss.config.PRESETS`), the rotation weight β decides how hard the rotation term pulls the
shared trunk against the position term, so the median position and rotation errors trade against
each other as β moves (PoseNet's own figure of β). :func:`beta_curve` trains the losses over a
range of β scales k (β_i → k·β_i), :func:`curve_table` aggregates the seeds, :func:`picked_scale`
reads the β the curve favours and :func:`tradeoff_summary` says in words whether β acted here.
:func:`learning_curve` trains the same losses for several budgets, to show whether a comparison
at the chapter's iterations is made where training has flattened (:func:`flattening_summary`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

import numpy as np
import pandas as pd

from geoloss.config import RunConfig
from geoloss.experiments.regression import baseline_table, loss_run
from geoloss.experiments.stats import METRICS, aggregate, paired_comparison, t_interval
from geoloss.losses import BETA

__all__ = ["beta_curve", "curve_table", "flattening_summary", "learning_curve", "picked_scale",
           "thesis_beta_note", "tradeoff_summary"]


def beta_curve(base: RunConfig, loss_ids: Iterable[str], seeds: Iterable[int],
               scales: Iterable[float]) -> list[RunConfig]:
    """Every loss ID × β scale k × seed from ``base`` (k replaces ``base.beta_scale``; a loss
    without β terms is trained once, at k = 1)."""
    seeds, scales = list(seeds), sorted({float(k) for k in scales}, reverse=True)
    runs: dict[tuple, RunConfig] = {}
    for loss_id in loss_ids:
        for k in scales:
            for seed in seeds:
                config = loss_run(base, loss_id, seed, beta_scale=k)
                runs.setdefault((config.loss_id, config.beta_scale, seed), config)
    return list(runs.values())


def curve_table(results: pd.DataFrame, by: str = "beta_scale") -> pd.DataFrame:
    """Mean ± 95 % interval over seeds of the median errors per loss ID and ``by`` (``beta_scale``
    or ``iterations``); with ``by="beta_scale"`` the column ``beta_3`` = k·β₃ (PoseNet's 500)."""
    table = aggregate(results, ["loss_id", by])
    table[by] = table[by].astype(float if by == "beta_scale" else int)  # the group keys come back as text
    table = table.sort_values(["loss_id", by]).reset_index(drop=True)
    if by == "beta_scale":
        table.insert(2, "beta_3", table["beta_scale"] * BETA[-1])
    return table


def picked_scale(results: pd.DataFrame, base: RunConfig, loss_id: str = "0") -> tuple[float, pd.DataFrame]:
    """The β scale the curve favours for ``loss_id``, and the scores it was read from.

    Score of a scale: median position error / retrieval's + median rotation error / retrieval's
    (means over seeds; retrieval by the frozen backbone's descriptor on the same split, the
    hardest fair baseline): both errors in units of what a lookup achieves, so neither unit
    (metres, degrees) decides. The lowest score wins."""
    retrieval = baseline_table(base).loc["retrieval (nearest image)"]
    rows = results[results["loss_id"] == loss_id]
    means = rows.groupby("beta_scale")[list(METRICS)].mean()
    score = (means["median_position_m"] / float(retrieval["median_position_m"])
             + means["median_rotation_deg"] / float(retrieval["median_rotation_deg"]))
    scores = means.assign(score=score).sort_index(ascending=False)
    return float(score.idxmin()), scores


def _paired(results: pd.DataFrame, loss_id: str, high: float, low: float) -> pd.DataFrame:
    rows = results[results["loss_id"] == loss_id].assign(k=lambda t: t["beta_scale"].astype(float))
    return paired_comparison(rows, high, low, key="k")


def tradeoff_summary(results: pd.DataFrame, base: RunConfig, preset_scale: float,
                     preset_name: str = "the preset") -> str:
    """In words (markdown): per loss ID, how the errors at the largest β compare with those at
    the smallest (paired over seeds, 95 % intervals: does β trade position for rotation here?),
    and the β the curve favours (:func:`picked_scale`) against ``preset_scale``."""
    out = []
    for loss_id, rows in results.groupby("loss_id", sort=False):
        scales = sorted(rows["beta_scale"].astype(float).unique())
        if len(scales) < 2:
            continue
        low, high = scales[0], scales[-1]
        comparison = _paired(results, str(loss_id), high, low).set_index("metric")
        parts = []
        for metric, what, unit in (("median_position_m", "position", "m"),
                                   ("median_rotation_deg", "rotation", "°")):
            row = comparison.loc[metric]
            lo, hi = row.mean_difference - row.ci95, row.mean_difference + row.ci95
            word = ("cannot be judged" if not np.isfinite(row.ci95) else "worse" if lo > 0
                    else "better" if hi < 0 else "not distinguishable")
            parts.append(f"{what} {word} ({row.mean_difference:+.3g} {unit} ± {row.ci95:.2g})")
        acts = all(w in " ".join(parts) for w in ("position worse", "rotation better"))
        out.append(f"**ID {loss_id}**, β × {high:g} against β × {low:g} ({int(comparison['n_seeds'].min())} "
                   f"seeds paired): {'; '.join(parts)} — "
                   + ("β trades position for rotation in this regime, as in PoseNet."
                      if acts else "not the trade-off PoseNet describes, at this profile."))
    if (results["loss_id"] == "0").any() and results["beta_scale"].nunique() > 1:
        picked, _ = picked_scale(results, base)
        agree = "the same scale" if np.isclose(picked, preset_scale) else f"not the curve's choice ({picked:g})"
        out.append(f"Scored against retrieval in both errors, ID 0's curve favours β × {picked:g} "
                   f"(β₃ = {picked * BETA[-1]:.3g}); {preset_name} trains at β × {preset_scale:g}: {agree}.")
    return "\n\n".join(out) if out else "The curve needs at least two β scales."


def thesis_beta_note(at_preset: pd.DataFrame, at_thesis: pd.DataFrame, preset_scale: float,
                     loss_id: str = "0") -> str:
    """Why the thesis' β starves position in a shared trunk, in numbers from the runs (markdown)."""
    if preset_scale == 1 or at_thesis.empty or at_preset.empty:
        return "This regime trains at the thesis' β: there is no second β to compare."
    a = at_thesis[at_thesis["loss_id"] == loss_id]
    b = at_preset[at_preset["loss_id"] == loss_id]
    (pa, _), (ra, _) = t_interval(a["median_position_m"]), t_interval(a["median_rotation_deg"])
    (pb, _), (rb, _) = t_interval(b["median_position_m"]), t_interval(b["median_rotation_deg"])
    return (f"At the thesis' β (β₃ = {BETA[-1]:g}) ID {loss_id} reaches {pa:.3g} m / {ra:.3g}°, at "
            f"β × {preset_scale:g} {pb:.3g} m / {rb:.3g}° (means of {len(a)} and {len(b)} seeds). The "
            "losses are plain norms, so each term pulls the shared trunk with a force of about its "
            "weight whatever its error: at β₃ = 500 against ω₃ = 1 the rotation term sets the "
            "trunk's direction and the position error is left where the first steps put it.")


def learning_curve(base: RunConfig, loss_ids: Iterable[str], seeds: Iterable[int],
                   budgets: Iterable[int]) -> list[RunConfig]:
    """Every loss ID × budget (training iterations of ID 0; 6* trains 1.5× as long) × seed; each
    budget is its own run, since the cosine schedule depends on it."""
    return [loss_run(replace(base, iterations=int(n)), i, s)
            for i in loss_ids for n in sorted({int(n) for n in budgets}) for s in seeds]


def flattening_summary(results: pd.DataFrame, at: int, a: str = "6", b: str = "0") -> str:
    """How far training has flattened at ``at`` iterations (markdown): per loss ID the change of
    the median errors from ``at`` to the largest budget, and ID ``a`` − ID ``b`` at both."""
    budgets = sorted(results["iterations"].astype(int).unique())
    if at not in budgets or budgets[-1] <= at:
        return f"The curve has no budget beyond {at} iterations to compare with."
    last = budgets[-1]
    means = results.groupby(["loss_id", "iterations"])[list(METRICS)].mean()
    out = []
    for loss_id in results["loss_id"].unique():
        m0, r0 = means.loc[(loss_id, at)]
        m1, r1 = means.loc[(loss_id, last)]
        out.append(f"ID {loss_id}: {m0:.3g} m / {r0:.3g}° at {at} iterations, {m1:.3g} m / {r1:.3g}° "
                   f"at {last} ({100 * (m1 - m0) / m0:+.0f} % / {100 * (r1 - r0) / r0:+.0f} %)")
    text = "From the chapter's budget to the curve's longest: " + "; ".join(out) + "."
    if {a, b} <= set(results["loss_id"]):
        gaps = []
        for n in (at, last):
            rows = results[results["iterations"].astype(int) == n]
            c = paired_comparison(rows, a, b).set_index("metric")
            gaps.append(f"{c.loc['median_position_m', 'mean_difference']:+.3g} m / "
                        f"{c.loc['median_rotation_deg', 'mean_difference']:+.3g}° at {n}")
        text += f" ID {a} − ID {b}: " + ", ".join(gaps) + "."
        first = [paired_comparison(results[results["iterations"].astype(int) == n], a, b)
                 .set_index("metric")["mean_difference"] for n in (at, last)]
        same = all(np.sign(first[0][m]) == np.sign(first[1][m]) for m in METRICS)
        text += (" The sign of the difference is the same at both budgets in both errors."
                 if same else " The sign of the difference changes with more training: the "
                 f"comparison at {at} iterations is not yet the one training would end at.")
    return text
