"""Chapter 4.1: the network's estimates refined by rendering (:mod:`geoloss.refinement`).

The estimates are a chapter-2.1 run's (``errors.csv`` keeps each test frame's p̂, q̂), so the
book trains nothing new here; each refinement of a set of queries is a step of the cache
(``"refinements"``) keyed by the options and the estimates, holding every query's pose after
every round (the speed / accuracy curves come from the same runs as the table).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss import evaluate
from geoloss.cache import cached_dir, file_fingerprint
from geoloss.config import RunConfig
from geoloss.experiments import runs
from geoloss.refinement import RefineOptions, Refiner
from geoloss.verdicts import Verdict

__all__ = ["GOAL_FACTOR", "GOAL_SECONDS", "final_round", "goal_verdict", "network_estimates", "reconstruction_sentence",
           "refine", "refinement_table", "refinement_verdict", "round_curves", "scanned_model", "search_verdict", "sweep",
           "truth_scores", "views"]

_VERSION = 1
#: the issue's goal: medians cut ≥ 5× at ≤ 1 s a query on this 2-core machine
GOAL_FACTOR, GOAL_SECONDS = 5.0, 1.0
_POSE = ["px", "py", "pz", "qw", "qx", "qy", "qz"]
_HAT = [f"{c}_hat" for c in _POSE]


def network_estimates(config: RunConfig, max_queries: int | None = None) -> pd.DataFrame:
    """The test-split estimates of the run ``config`` (trained, or read from the cache): one row
    per query with ``image``, ``px_hat … qz_hat``, the ground truth ``px … qz`` and the errors;
    ``max_queries`` evenly spaced along the split (all: None)."""
    folder = runs.run(config)
    est = pd.read_csv(folder / "errors.csv")
    missing = [c for c in ["image", *_HAT] if c not in est.columns]
    if missing:
        raise ValueError(f"{folder / 'errors.csv'}: no {missing[0]} column (a run cached by an older geoloss)")
    table = runs.read_table(config.dataset)
    truth = table.loc[table["split"] == "test", ["image", *_POSE]]
    frames = est.merge(truth.assign(image=truth["image"].astype(str)), on="image", how="left")
    if max_queries is not None and len(frames) > max_queries:
        frames = frames.iloc[np.unique(np.linspace(0, len(frames) - 1, max_queries).round().astype(int))]
    frames = frames.reset_index(drop=True)
    frames.attrs["run"] = folder.name
    return frames


_WORKER: dict[str, Refiner] = {}


def _init(refiner: Refiner) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER["refiner"] = refiner.prepare()  # a query's seconds exclude the set-up


def _refine_one(job: tuple) -> list[dict[str, Any]]:
    index, image, p_hat, q_hat = job
    out = []
    for k, state in enumerate(_WORKER["refiner"].rounds(image, p_hat, q_hat, index)):
        out.append({"query": index, "round": k, **dict(zip(_POSE, [*state["p"], *state["q"]], strict=True)),
                    "score": state["score"], "score_initial": state["score_initial"],
                    "accepted": bool(state["accepted"]), "renders": state["renders"], "seconds": state["seconds"]})
    return out


def _estimates_key(frames: pd.DataFrame) -> str:
    blob = frames[["image", *_HAT]].round(6).to_csv(index=False).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def scanned_model(stations: int = 6, face_px: int = 160, photo_px: int = 480, depth: int = 8) -> Any:
    """The reconstruction a robot could have instead of the true scene: the Poisson mesh (octree
    ``depth``) of a laser scan from ``stations`` stations with the scan's colours — chapter 0.1's
    pipeline (:class:`geoloss.experiments.lidar.Source`), for :func:`refine`'s ``model``."""
    from geoloss.experiments.lidar import Source
    from geoloss.scenes.lidar import ScanOptions

    return Source(surface="poisson", colour="points", depth=depth,
                  scan=ScanOptions(stations=stations, face_px=face_px, photo_px=photo_px))


def _refiner(dataset: str | Path, options: RefineOptions, model: Any | None) -> Refiner:
    refiner = Refiner.from_dataset(dataset, options)
    if model is None:
        return refiner
    from geoloss.experiments.lidar import reconstruction_mesh

    scene_name = json.loads((Path(dataset) / "scene.json").read_text())["scene"]
    return Refiner(reconstruction_mesh(scene_name, model.scan, model.depth), refiner.camera, options)


def refine(dataset: str | Path, frames: pd.DataFrame, options: RefineOptions | None = None,
           workers: int = 2, progress: bool = True, model: Any | None = None) -> pd.DataFrame:
    """Refine every query of ``frames`` (:func:`network_estimates`) against the scene of the suite
    dataset ``dataset`` (cached) — or, with ``model`` (:func:`scanned_model`), against a
    reconstruction of it. One row per query and round (round 0: the network's estimate): the
    pose kept, ``score``, ``accepted``, ``renders``, ``seconds`` (cumulative, one core), and the
    errors against the ground truth. ``workers`` processes share the queries."""
    from tqdm.auto import tqdm

    options = options or RefineOptions()
    key = {"options": asdict(options), "estimates": _estimates_key(frames), "version": _VERSION,
           "scene": file_fingerprint(Path(dataset) / "scene.json") if (Path(dataset) / "scene.json").is_file() else None}
    if model is not None:  # the true scene's runs keep their old keys
        key["model"] = asdict(model)

    def build(folder: Path) -> None:
        refiner = _refiner(dataset, options, model)
        jobs = [(i, r.image, np.array([r.px_hat, r.py_hat, r.pz_hat]),
                 np.array([r.qw_hat, r.qx_hat, r.qy_hat, r.qz_hat])) for i, r in enumerate(frames.itertuples())]
        bar = tqdm(total=len(jobs), desc=f"refine ({options.method})", unit="query", disable=not progress)
        rows: list[dict] = []
        if workers <= 1 or len(jobs) < 8 * workers:  # a few queries: not worth two processes' start-up
            _init(refiner)
            for job in jobs:
                rows += _refine_one(job)
                bar.update()
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init,
                                     initargs=(refiner,)) as pool:
                for out in pool.map(_refine_one, jobs, chunksize=2):
                    rows += out
                    bar.update()
        bar.close()
        pd.DataFrame(rows).to_csv(folder / "rounds.csv", index=False)
        (folder / "options.json").write_text(json.dumps(asdict(options), indent=1))

    name = f"{Path(str(dataset)).name}-{options.method}" + ("" if model is None else f"-{model.surface}")
    out = pd.read_csv(cached_dir("refinements", key, build, name=name) / "rounds.csv")
    # a query whose matching stopped early keeps its pose in the later rounds
    full = pd.MultiIndex.from_product([range(len(frames)), range(options.iterations + 1)], names=["query", "round"])
    out = out.set_index(["query", "round"]).reindex(full).groupby(level="query").ffill().reset_index()
    out["accepted"] = out["accepted"].astype(bool)
    truth = frames[_POSE].to_numpy()[out["query"].to_numpy()]
    err = evaluate.errors(out[_POSE[:3]].to_numpy(), out[_POSE[3:]].to_numpy(), truth[:, :3], truth[:, 3:])
    return pd.concat([out, err[["position_error_m", "rotation_error_deg"]]], axis=1)


def final_round(rounds: pd.DataFrame) -> pd.DataFrame:
    """Each query's last round (its refined pose)."""
    return rounds.sort_values(["query", "round"]).groupby("query", as_index=False).last()


def _summary(errors: pd.DataFrame) -> dict[str, float]:
    pe, re = errors["position_error_m"].to_numpy(), errors["rotation_error_deg"].to_numpy()
    return {"median position (m)": float(np.median(pe)), "median rotation (°)": float(np.median(re)),
            "within 5 cm, 5° (%)": 100 * float(np.mean((pe <= 0.05) & (re <= 5))),
            "within 2 cm, 2° (%)": 100 * float(np.mean((pe <= 0.02) & (re <= 2)))}


def refinement_table(frames: pd.DataFrame, refined: Mapping[str, pd.DataFrame],
                     network: str = "network") -> pd.DataFrame:
    """One row for the network's estimates and one per refinement (label → :func:`refine`'s
    rounds): medians, shares within thresholds, the factor by which each median fell, seconds
    and renders a query, the share of queries whose pose changed, and the share left *worse*
    (larger position and rotation error than the network's)."""
    rows = [{"method": network, **_summary(frames), "seconds / query": 0.0, "renders / query": 0.0}]
    base = _summary(frames)
    pe0, re0 = frames["position_error_m"].to_numpy(), frames["rotation_error_deg"].to_numpy()
    for label, rounds in refined.items():
        last = final_round(rounds)
        s = _summary(last)
        rows.append({"method": label, **s,
                     "position cut (×)": base["median position (m)"] / max(s["median position (m)"], 1e-9),
                     "rotation cut (×)": base["median rotation (°)"] / max(s["median rotation (°)"], 1e-9),
                     "seconds / query": float(last["seconds"].mean()),
                     "renders / query": float(last["renders"].mean()),
                     "changed (%)": 100 * float(last["accepted"].mean()),
                     # worse by more than a rounding of the stored estimate (0.1 mm, 0.001°)
                     "worse (%)": 100 * float(np.mean((last["position_error_m"].to_numpy() > pe0 + 1e-4)
                                                      & (last["rotation_error_deg"].to_numpy() > re0 + 1e-3)))})
    return pd.DataFrame(rows).set_index("method")


def reconstruction_sentence(table: pd.DataFrame, true_label: str, mesh_label: str) -> str:
    """The reconstruction's cost in one generated sentence: per network of ``table`` (rows
    ``network (ID i)``, ``{true_label} (ID i)``, ``{mesh_label} (ID i)``), the share of queries
    within 5 cm and 5° and the median position error after refining against each model."""
    parts = []
    for network in [ix for ix in table.index if ix.startswith("network")]:
        tag = network[len("network"):].strip()
        true_row, mesh_row = table.loc[f"{true_label} {tag}"], table.loc[f"{mesh_label} {tag}"]
        parts.append(f"from {network}'s estimates matching brings {mesh_row['within 5 cm, 5° (%)']:.0f} % of the "
                     f"queries within 5 cm and 5° against the reconstruction and {true_row['within 5 cm, 5° (%)']:.0f} % "
                     f"against the true scene (median position {mesh_row['median position (m)']:.3f} m against "
                     f"{true_row['median position (m)']:.3f} m)")
    return ("Refining against what a scanner made instead of the scene itself: " + "; ".join(parts) + ".")


def round_curves(refined: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Per refinement and round: median errors and mean seconds a query so far (the speed /
    accuracy curve; round 0 is the network)."""
    rows = []
    for label, rounds in refined.items():
        for k, g in rounds.groupby("round"):
            rows.append({"refinement": label, "round": int(k), **_summary(g),
                         "seconds / query": float(g["seconds"].mean())})
    return pd.DataFrame(rows)


def sweep(dataset: str | Path, frames: pd.DataFrame, candidates: Iterable[int], widths: Iterable[int],
          sample_rounds: int = 6, match_rounds: int = 3, workers: int = 2,
          base: RefineOptions | None = None, progress: bool = True) -> dict[str, pd.DataFrame]:
    """The speed / accuracy sweep: sampling with each K of ``candidates`` for ``sample_rounds``
    rounds, matching at each of ``widths`` for ``match_rounds``; label → rounds."""
    base = base or RefineOptions()
    out = {}
    for k in candidates:
        opts = replace(base, method="sample", candidates=int(k), iterations=sample_rounds)
        out[f"sample, K = {k}"] = refine(dataset, frames, opts, workers, progress)
    for w in widths:
        opts = replace(base, method="match", width=int(w), iterations=match_rounds)
        out[f"match, {w} px"] = refine(dataset, frames, opts, workers, progress)
    return out


def goal_verdict(table: pd.DataFrame, factor: float = GOAL_FACTOR, seconds: float = GOAL_SECONDS) -> str:
    """The issue's goal for each refinement of :func:`refinement_table`: medians cut ≥ ``factor``×
    at ≤ ``seconds`` a query, as a sentence."""
    parts = []
    for label, r in table.drop(index=table.index[0]).iterrows():
        met = (r["position cut (×)"] >= factor and r["rotation cut (×)"] >= factor
               and r["seconds / query"] <= seconds)
        parts.append(f"**{label}** cuts the median position error {r['position cut (×)']:.1f}× "
                     f"({table.iloc[0]['median position (m)']:.3f} → {r['median position (m)']:.3f} m) and the "
                     f"rotation error {r['rotation cut (×)']:.1f}× ({table.iloc[0]['median rotation (°)']:.2f} → "
                     f"{r['median rotation (°)']:.2f}°) at {r['seconds / query']:.2f} s a query on one core; "
                     f"it leaves {r['worse (%)']:.0f} % of the queries worse in both: the goal "
                     f"(≥ {factor:g}×, ≤ {seconds:g} s) is **{'met' if met else 'not met'}**")
    return "; ".join(parts) + "."


def refinement_verdict(table: pd.DataFrame) -> Verdict:
    """The thesis' future-work proposal (claim ``render-compare``) on :func:`refinement_table`:
    the best refinement (the largest smaller cut of the two medians) **confirms** it when it cuts
    both median errors and leaves fewer than half the queries worse in both; it is **refuted**
    when no refinement cuts either median; else **inconclusive**."""
    rows = table.drop(index=table.index[0])
    if rows.empty:
        return Verdict.of("render-compare", "not tested here", why="no refinement ran")
    cuts = rows[["position cut (×)", "rotation cut (×)"]]
    best = cuts.min(axis=1).idxmax()
    r = rows.loc[best]
    evidence = (f"The best refinement, **{best}**, cuts the median position error {r['position cut (×)']:.2f}× and the "
                f"rotation error {r['rotation cut (×)']:.2f}× over {len(rows)} tried, leaving {r['worse (%)']:.0f} % of "
                "the queries worse in both.")
    if r["position cut (×)"] > 1 and r["rotation cut (×)"] > 1 and r["worse (%)"] < 50:
        word, why = "confirmed", "a refinement cuts both medians and leaves fewer than half the queries worse"
    elif (cuts <= 1).all().all():
        word, why = "refuted", "no refinement cuts either median"
    else:
        word, why = "inconclusive", "a refinement cuts one median, or leaves most queries worse"
    return Verdict.of("render-compare", word, evidence, why=why,
                      extra={"method": str(best), "position_cut": r["position cut (×)"], "rotation_cut": r["rotation cut (×)"]})


def truth_scores(refiner: Refiner, frames: pd.DataFrame, rounds: pd.DataFrame) -> pd.DataFrame:
    """Per query: the score of the render at the *true* pose against the score the refinement
    reached, and both errors: if the truth scores higher, the search fell short, not the score."""
    last = final_round(rounds).set_index("query")
    rows = []
    for i, f in frames.reset_index(drop=True).iterrows():
        truth = refiner.similarity(f["image"], f[_POSE[:3]].to_numpy(float), f[_POSE[3:]].to_numpy(float))
        r = last.loc[i]
        rows.append({"query": i, "score at the truth": truth, "score reached": float(r["score"]),
                     "position error (m)": float(r["position_error_m"]),
                     "rotation error (°)": float(r["rotation_error_deg"])})
    return pd.DataFrame(rows).set_index("query")


def search_verdict(scores: pd.DataFrame, label: str) -> str:
    """Whether :func:`truth_scores` blames the score or the search, as a sentence."""
    share = 100 * float((scores["score at the truth"] > scores["score reached"]).mean())
    culprit = ("the search: the score would have picked the truth had a candidate been there"
               if share >= 50 else "the score: the truth does not score above what was found")
    return (f"For **{label}**, the render at the true pose scores higher than the pose reached on "
            f"{share:.0f} % of the {len(scores)} queries (median NCC {scores['score at the truth'].median():.3f} "
            f"against {scores['score reached'].median():.3f}): what falls short is {culprit}.")


def views(refiner: Refiner, frames: pd.DataFrame, refined: pd.DataFrame, queries: Iterable[int],
          width: int = 160) -> tuple[list[np.ndarray], list[str]]:
    """For each query: the query image, the render at the network's estimate and at the refined
    pose (``width`` px), with titles (for :func:`geoloss.viz.plot_frames`)."""
    from PIL import Image

    last = final_round(refined).set_index("query")
    images, titles = [], []
    for i in queries:
        f = frames.iloc[int(i)]
        estimate = refiner.render(f[_HAT[:3]].to_numpy(float), f[_HAT[3:]].to_numpy(float), width)
        with Image.open(f["image"]) as im:
            images.append(np.asarray(im.convert("RGB").resize(estimate.shape[1::-1])))
        images.append(estimate)
        r = last.loc[int(i)]
        images.append(refiner.render(r[_POSE[:3]].to_numpy(float), r[_POSE[3:]].to_numpy(float), width))
        titles += [f"query {i}", f"network: {f['position_error_m']:.2f} m, {f['rotation_error_deg']:.1f}°",
                   f"refined: {r['position_error_m']:.3f} m, {r['rotation_error_deg']:.2f}°"]
    return images, titles
