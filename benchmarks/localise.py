"""Does the CPU regime localise? Median errors of ID 0 and ID 6 beside the baselines, per regime.

    python benchmarks/localise.py [--scene chess] [--frame-scale 0.5] [--seeds 0 1 2]
                                  [--iterations 1500] [--regimes thesis-heads pooled spatial shared]
                                  [--ids 0 6] [--beta-scales 1 0.03 0.003] [--n-crops 1 3]
                                  [--curve 190 375 750 1500] [--workers 2] [--json]

Renders (or reads from the cache) the synthetic stand-in for a 7Scenes scene at ``--frame-scale``
of the thesis' image counts, extracts the frozen EfficientNet-Lite0 features once, then trains
``--ids`` (default ID 0, PoseNet's default loss, and ID 6, the proposed loss) for every seed under
each regime, each ``--n-crops`` (training crops per frame: 1 the centre crop, more PoseNet's
random 224 crops besides) and each ``--beta-scales`` factor k of PoseNet's β (β_i → k·β_i; 1 = the thesis';
default: the regime's own, the ``cpu-shared`` preset's 0.003 for ``shared``, else 1):

* ``thesis-heads``: PoseNet's pooled-feature final head, Adam 1e-4, constant rate (the thesis'
  optimiser on a frozen backbone — what the book ran before);
* ``pooled``: the same head with the CPU regime's optimiser (Adam 1e-3, cosine decay, weight
  decay 1e-4, regressors started at the mean training pose);
* ``spatial`` (the ``cpu`` preset): that optimiser and a final head on the unpooled 7×7 map with
  separate position and rotation branches (β cannot act: each term trains its own branch, and
  Adam divides a constant gradient scale out);
* ``shared`` (the ``cpu-shared`` preset, the book's): that optimiser and the unpooled map under one trunk both outputs read
  (:class:`~geoloss.models.heads.SharedSpatialPoseHead`), where β trades position for rotation.

Baselines on the same splits: mean training pose, retrieval by the backbone's pooled descriptor
(nearest, top-5 weighted) and the pose oracle. ``--curve``: ID 0, seed 0, of the last regime at
each training budget (a run per budget, since the cosine schedule depends on it; at the last
β scale) — error against training seconds, to show where the learning curve flattens. Runs are
the book's cached runs (``geoloss.experiments.regression.run``): a budget and regime that match a
chapter's profile are shared with it. ``--json`` prints ``{"id0_m", "id0_deg", "id6_m",
"id6_deg", "mean_pose_m", "mean_pose_deg", "retrieval_m", "retrieval_deg", "oracle_m",
"oracle_deg", "train_seconds", "novel": {...}, "regimes": {...}, "curve": [...]}`` for the last
regime and β scale (``regimes`` keys: the regime, ``"<regime> beta×<k>"`` for a k not the regime's).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from geoloss.config import RunConfig, preset
from geoloss.experiments import data, regression


def _preset(name: str) -> dict:
    """A training preset's regime fields, without its budget (``--iterations`` sets that)."""
    fields = preset(name)
    fields.pop("iterations")
    return fields


REGIMES = {
    "thesis-heads": dict(head="posenet", lr=1e-4, lr_schedule="constant", weight_decay=0.0,
                         start_at_mean=False),
    "pooled": dict(head="posenet", lr=1e-3, lr_schedule="cosine", weight_decay=1e-4,
                   start_at_mean=True),
    "spatial": _preset("cpu"),        # the two-branch head
    "shared": _preset("cpu-shared"),  # one trunk; its β scale is the preset's unless --beta-scales
}
_BASE = {"mean_pose": "mean training pose", "retrieval": "retrieval (nearest image)",
         "retrieval_top5": "retrieval (top-5 weighted)", "oracle": "pose oracle (nearest training pose)"}


def _figures(results, config: RunConfig, split: str, ids: list[str]) -> dict:
    prefix = "" if split == "test" else f"{split}_"
    out = {}
    for loss_id in ids:
        group = results[results.loss_id == loss_id]
        out[f"id{loss_id}_m"] = float(group[f"{prefix}median_position_m"].mean())
        out[f"id{loss_id}_deg"] = float(group[f"{prefix}median_rotation_deg"].mean())
        out[f"id{loss_id}_m_per_seed"] = [round(float(v), 4) for v in group[f"{prefix}median_position_m"]]
        out[f"id{loss_id}_deg_per_seed"] = [round(float(v), 3) for v in group[f"{prefix}median_rotation_deg"]]
    base = regression.baseline_table(config, split)
    for key, name in _BASE.items():
        out[f"{key}_m"] = float(base.loc[name, "median_position_m"])
        out[f"{key}_deg"] = float(base.loc[name, "median_rotation_deg"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="chess")
    ap.add_argument("--frame-scale", type=float, default=0.5)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=1500)
    ap.add_argument("--batch-size", type=int, default=75)
    ap.add_argument("--n-crops", type=int, nargs="+", default=[1],
                    help="training crops per frame in the feature cache (1: the centre crop; "
                         "more: PoseNet's random 224 crops besides), one study per value")
    ap.add_argument("--regimes", nargs="+", choices=list(REGIMES), default=list(REGIMES))
    ap.add_argument("--ids", nargs="+", default=["0", "6"], help="loss IDs to train")
    ap.add_argument("--beta-scales", type=float, nargs="+", default=None,
                    help="factors k of PoseNet's β (β_i → k·β_i) to train every ID at "
                         "(default: each regime's own, 0.003 for shared, else 1)")
    ap.add_argument("--curve", type=int, nargs="*", default=[])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = ap.parse_args()

    t0 = time.perf_counter()
    dataset = data.resolve_dataset(args.scene, "book", frame_scale=args.frame_scale)
    prepared_s = time.perf_counter() - t0
    report: dict = {"scene": args.scene, "frame_scale": args.frame_scale, "seeds": args.seeds,
                    "iterations": args.iterations, "dataset_seconds": round(prepared_s, 1),
                    "regimes": {}}
    last = None
    for name, crops in ((n, c) for n in args.regimes for c in args.n_crops):
        base = RunConfig(**{**REGIMES[name], "dataset": str(dataset), "n_crops": crops,
                            "iterations": args.iterations, "batch_size": args.batch_size})
        t = time.perf_counter()
        regression.prepare_features(base, progress=not args.json)
        features_s = time.perf_counter() - t
        for scale in args.beta_scales or [base.beta_scale]:
            key = name if scale == base.beta_scale else f"{name} beta×{scale:g}"
            key += f" crops×{crops}" if len(args.n_crops) > 1 or crops != 1 else ""
            t = time.perf_counter()
            results = regression.run_study(regression.study(base, args.ids, args.seeds,
                                                            beta_scale=scale),
                                           progress=not args.json, workers=args.workers)
            figures = _figures(results, base, "test", args.ids)
            figures["beta_scale"] = scale
            figures["features_seconds"] = round(features_s, 1)
            figures["study_seconds"] = round(time.perf_counter() - t, 1)
            figures["train_seconds"] = round(float(np.mean(results["train_seconds"])), 1)
            figures["train_seconds_per_run"] = [round(float(v), 1) for v in results["train_seconds"]]
            if data.has_split(dataset, "novel"):
                figures["novel"] = _figures(results, base, "novel", args.ids)
            report["regimes"][key] = last = figures
            if not args.json:
                losses_ = ", ".join(
                    f"ID {i} {figures[f'id{i}_m']:.3f} m / {figures[f'id{i}_deg']:.2f}° (seeds "
                    + " ; ".join(f"{m:.3f}/{d:.2f}" for m, d in zip(figures[f"id{i}_m_per_seed"],
                                                                  figures[f"id{i}_deg_per_seed"],
                                                                  strict=True)) + ")"
                    for i in args.ids)
                print(f"{key}: {losses_}, retrieval "
                      f"{figures['retrieval_m']:.3f} m / {figures['retrieval_deg']:.2f}°, mean pose "
                      f"{figures['mean_pose_m']:.3f} m / {figures['mean_pose_deg']:.1f}°, oracle "
                      f"{figures['oracle_m']:.3f} m / {figures['oracle_deg']:.2f}° "
                      f"({figures['train_seconds']:.0f} s a run)", flush=True)
    curve = []
    for budget in args.curve:
        base = RunConfig(**{**REGIMES[args.regimes[-1]], "dataset": str(dataset),
                            "iterations": budget, "batch_size": args.batch_size})
        scale = (args.beta_scales or [base.beta_scale])[-1]
        run = regression.run_study([regression.loss_run(base, "0", 0, beta_scale=scale)],
                                   progress=False).iloc[0]
        point = {"iterations": budget, "train_seconds": round(float(run["train_seconds"]), 1),
                 "id0_m": float(run["median_position_m"]), "id0_deg": float(run["median_rotation_deg"])}
        curve.append(point)
        if not args.json:
            print(f"curve: {budget} iterations, {point['train_seconds']:.0f} s: "
                  f"{point['id0_m']:.3f} m / {point['id0_deg']:.2f}°", flush=True)
    report["curve"] = curve
    report.update({k: v for k, v in last.items() if k != "novel"})
    if "novel" in last:
        report["novel"] = last["novel"]
    report["total_seconds"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
