"""Chapters 0.2, 0.3 and 1.1: photogrammetry experiments on rendered captures of the suite.

Each experiment renders a capture (:func:`~geoloss.scenes.capture.render_capture`), reconstructs
it (:func:`~geoloss.photogrammetry.reconstruct`, cached; a failed reconstruction is a result, not
an error) and measures the SfM labels against the renderer's exact poses. The chapters' tables
put our statistics beside the thesis' ``tab:sfmresults`` and ``tab:featurerichcomp``.
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import pandas as pd

from geoloss import datasets, photogrammetry, thesis
from geoloss.config import RunConfig
from geoloss.errors import SfmError
from geoloss.experiments import regression
from geoloss.experiments.stats import aggregate
from geoloss.geometry import Sim3
from geoloss.parallel import side_by_side
from geoloss.photogrammetry import (
    CONFS,
    MATCHERS,
    SfmOptions,
    SfmStats,
    StructureLocalizer,
    accuracy_summary,
    align_to_ground_truth,
    dense_reconstruction,
    export_7scenes,
    export_point_cloud,
    image_names,
    label_accuracy,
    load_model,
    reconstruct,
    sequence_of,
)
from geoloss.scenes.capture import capture_camera, merge_captures, read_ground_truth, render_capture
from geoloss.verdicts import Verdict

__all__ = ["BUILDING_ROWS", "Experiment", "building_experiments", "building_verdict", "experiments_table",
           "feature_rich_comparison", "feature_rich_verdict", "localizer_summary", "options", "photos_experiment", "photos_summary",
           "point_cloud", "reconstructed", "rich_sfm_verdict", "run_experiment", "sfm_results_table", "timing_study",
           "training_set", "video_experiment", "video_pipeline_verdict", "video_summary"]


def options(preset: str = "small-frames", **overrides: Any) -> SfmOptions:
    """The SfM settings of a chapter: the named preset (:data:`geoloss.photogrammetry.CONFS`;
    the chapters render frames of a few hundred pixels, hence ``small-frames``) with the
    notebook's parameters as overrides."""
    return photogrammetry.preset(preset, **overrides)


@dataclass
class Experiment:
    """One SfM experiment on a synthetic capture: its folders, statistics and label accuracy."""

    images: Path
    sfm_dir: Path
    stats: SfmStats
    accuracy: dict[str, float] | None
    sim: Sim3 | None

    @property
    def ok(self) -> bool:
        return self.stats.n_models > 0

    def row(self) -> dict[str, Any]:
        """Statistics and label accuracy as one flat dict (a table row)."""
        d = {k: v for k, v in self.stats.as_dict().items() if k not in ("registered_per_sequence", "seconds")}
        d["seconds"] = sum(self.stats.seconds.values())
        d.update(self.accuracy or {})
        return d


def run_experiment(images: str | Path, options: SfmOptions, known_camera: bool = True,
                   name: str | None = None, progress: bool = False) -> Experiment:
    """Reconstruct a capture (:func:`~geoloss.scenes.capture.render_capture`; cached, a failure
    is recorded, not raised) and measure its labels against the ground truth after a Sim(3)
    alignment (:func:`~geoloss.photogrammetry.label_accuracy`)."""
    images = Path(images)
    if known_camera:
        options = replace(options, camera=capture_camera(images).colmap_params())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the chapters report the fraction
        folder = reconstruct(images, options, name=name, on_failure="record", progress=progress)
    stats = SfmStats.read(folder)
    accuracy, sim = None, None
    if stats.n_models and stats.n_registered >= 3:
        rec = load_model(folder)
        gt = read_ground_truth(images)
        sim = align_to_ground_truth(rec, gt)
        accuracy = accuracy_summary(label_accuracy(rec, gt, sim))
    return Experiment(images, folder, stats, accuracy, sim)


def training_set(exp: Experiment, out_dir: str | Path | None = None, test_sequences: int = 1) -> Path | None:
    """The 7Scenes training set of an experiment: SfM labels (moved into the ground truth's frame
    by the Sim(3)) for the training sequences, true poses for every frame of the last
    ``test_sequences`` sequences (cached beside the SfM run). ``None`` without a usable model."""
    if not exp.ok or exp.sim is None:
        return None
    out = Path(out_dir) if out_dir is not None else exp.sfm_dir / f"7scenes-test{test_sequences}"
    if (out / "export.json").is_file():
        return out
    seqs = sorted({sequence_of(n) for n in image_names(exp.images)})
    try:
        tmp = out.with_name(f".{out.name}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        export_7scenes(exp.sfm_dir, tmp, sim=exp.sim, test_sequences=seqs[-test_sequences:],
                       image_root=exp.images, test_ground_truth=read_ground_truth(exp.images))
        os.replace(tmp, out)
    except SfmError:
        return None
    return out


def feature_rich_comparison(datasets_by_scene: Mapping[str, Path | None], seeds: Sequence[int],
                            base: RunConfig) -> pd.DataFrame:
    """``tab:featurerichcomp``: default PoseNet (ID 0) and the proposed loss (ID 6) trained on the
    SfM labels of each room (:func:`training_set`), median test errors against the *true*
    poses (mean over seeds ± the half-width of its 95 % t-interval), beside the thesis'; below
    each room its baselines (mean training pose, retrieval: they show whether anything was
    learned, :func:`geoloss.experiments.regression.baseline_table`). ``base``: the chapter's run
    config (its dataset is replaced by each room's)."""
    rows = []
    for scene, dataset in datasets_by_scene.items():
        for t in thesis.THESIS_FEATURE_RICH:
            if t["scene"] != scene:
                continue
            row = {"scene": scene, "method": t["network"], "loss ID": t["loss_id"]}
            if dataset is not None:
                room = replace(base, dataset=str(dataset))
                res = regression.run_study(regression.study(room, [t["loss_id"]], seeds),
                                           progress=False)
                agg = aggregate(res, "loss_id").iloc[0]
                row.update({"median position m": agg["median_position_m_mean"],
                            "± m": agg["median_position_m_ci95"],
                            "median rotation °": agg["median_rotation_deg_mean"],
                            "± °": agg["median_rotation_deg_ci95"],
                            "seeds": int(agg["n_seeds"])})
            else:
                row.update({"median position m": math.nan, "median rotation °": math.nan, "seeds": 0})
            row.update({"thesis position m": t["position_m"], "thesis rotation °": t["rotation_deg"]})
            rows.append(row)
        if dataset is not None:
            table = regression.baseline_table(replace(base, dataset=str(dataset)))
            for name in ("mean training pose", "retrieval (nearest image)"):
                rows.append({"scene": scene, "method": name, "loss ID": "",
                             "median position m": table.loc[name, "median_position_m"],
                             "median rotation °": table.loc[name, "median_rotation_deg"]})
    return pd.DataFrame(rows)


def feature_rich_verdict(datasets_by_scene: Mapping[str, Path | None], seeds: Sequence[int],
                         base: RunConfig, rich: str = "UWA-lab (rich)",
                         plain: str = "UWA-lab (plain)") -> list[Verdict]:
    """The thesis' claims of ``tab:featurerichcomp`` judged from the runs: ``rich-network`` (the
    rich room's labels train a far better network: per loss ID, rich − plain per seed with its
    95 % interval, beside whether each room's network beats its baselines,
    :func:`baseline_verdict`) and ``lab-accuracy`` (ID 6 on the rich room against the thesis'
    0.11 m / 0.89°). ``rich-network`` is **confirmed** when the rich room is better in both errors
    for both losses, **refuted** when it is worse somewhere and better nowhere, else
    **inconclusive** — also when a comparison cannot be judged (one seed). ``base``: the
    chapter's run config (its dataset is replaced by each room's)."""
    from geoloss.experiments.stats import against_baselines, baseline_verdict, t_interval

    if datasets_by_scene.get(rich) is None or datasets_by_scene.get(plain) is None:
        missing = [s for s in (rich, plain) if datasets_by_scene.get(s) is None]
        why = f"no training set for {', '.join(missing)} (its reconstruction failed) at this profile"
        return [Verdict.of("rich-network", "not tested here", "The thesis' comparison cannot be made.", why=why),
                Verdict.of("lab-accuracy", "not tested here", why=why) if rich in missing else
                _lab_accuracy(None, seeds)]
    sentences = []
    runs = {}
    beats_mean = None
    for scene in (rich, plain):
        room = replace(base, dataset=str(datasets_by_scene[scene]))
        runs[scene] = regression.run_study(regression.study(room, ["0", "6"], seeds), progress=False)
        table = regression.baseline_table(room).loc[["mean training pose", "retrieval (nearest image)"]]
        comparison = against_baselines(runs[scene], table, ["0", "6"])
        sentences.append(f"*{scene}*: " + baseline_verdict(comparison).replace("\n\n", " "))
        if scene == rich:
            mine = comparison[(comparison["loss_id"] == "6") & (comparison["baseline"] == "mean training pose")]
            beats_mean = bool(((mine["mean_difference"] + mine["ci95"].fillna(math.inf)) < 0).all())
    judged = []
    for loss_id in ("0", "6"):
        parts = []
        for metric, unit, what in (("median_position_m", "m", "position"),
                                   ("median_rotation_deg", "°", "rotation")):
            r = runs[rich][runs[rich].loss_id == loss_id].set_index("seed")[metric]
            p = runs[plain][runs[plain].loss_id == loss_id].set_index("seed")[metric]
            mean, half = t_interval((r - p).dropna())
            judgement = ("cannot be judged (one seed)" if not math.isfinite(half) else
                         "the rich room is better" if mean + half < 0 else
                         "the rich room is worse" if mean - half > 0 else "no significant difference")
            judged.append(judgement)
            parts.append(f"{what} {mean:+.3g} {unit} (± {half:.2g}): {judgement}")
        sentences.append(f"**ID {loss_id}, rich − plain** over {len(seeds)} seed(s): " + "; ".join(parts) + ".")
    better = judged.count("the rich room is better")
    worse = judged.count("the rich room is worse")
    if any(j.startswith("cannot") for j in judged):
        word, why = "inconclusive", "fewer than two seeds: no comparison can be judged"
    elif better == len(judged):
        word, why = "confirmed", "the rich room is better in both errors for both losses"
    elif worse and not better:
        word, why = "refuted", "the rich room is worse in an error and better in none"
    else:
        word, why = "inconclusive", f"the rich room is better in {better} of {len(judged)} comparisons, worse in {worse}"
    return [Verdict.of("rich-network", word, "\n\n".join(sentences), why=why,
                       extra={"rich_id6_beats_mean_pose": beats_mean}),
            _lab_accuracy(runs[rich][runs[rich].loss_id == "6"], seeds)]


def _lab_accuracy(runs: pd.DataFrame | None, seeds: Sequence[int]) -> Verdict:
    """Claim ``lab-accuracy``: ID 6 on the rich room's labels against the thesis' 0.11 m / 0.89°
    (``tab:featurerichcomp``): **confirmed** when both upper 95 % bounds over seeds are at or
    below the thesis', **refuted** when a lower bound is above it, else **inconclusive**."""
    from geoloss.experiments.stats import t_interval

    t = next(r for r in thesis.THESIS_FEATURE_RICH if r["scene"] == "UWA-lab (rich)" and r["loss_id"] == "6")
    if runs is None or not len(runs):
        return Verdict.of("lab-accuracy", "not tested here", why="no network was trained on the rich room")
    (pm, ph), (rm, rh) = t_interval(runs["median_position_m"]), t_interval(runs["median_rotation_deg"])
    evidence = (f"ID 6 trained on the rich room's SfM labels and tested against the true poses: "
                f"{pm:.3f} ± {ph:.3f} m and {rm:.2f} ± {rh:.2f}° (mean of the medians over {len(runs)} seed(s), 95 %); "
                f"the thesis: {t['position_m']} m and {t['rotation_deg']}°.")
    if not (math.isfinite(ph) and math.isfinite(rh)):
        word, why = "inconclusive", "fewer than two seeds"
    elif pm + ph <= t["position_m"] and rm + rh <= t["rotation_deg"]:
        word, why = "confirmed", "both intervals lie at or below the thesis' figures"
    elif pm - ph > t["position_m"] or rm - rh > t["rotation_deg"]:
        word, why = "refuted", "an interval lies above the thesis' figure"
    else:
        word, why = "inconclusive", "an interval includes the thesis' figure"
    return Verdict.of("lab-accuracy", word, evidence, why=why,
                      extra={"position_m": pm, "position_ci95_m": ph, "rotation_deg": rm, "rotation_ci95_deg": rh})


def reconstructed(exp: Experiment, within_cm: float = 5.0) -> bool:
    """Whether an SfM run is usable: at least 80 % of its frames registered and their labels a
    median ``within_cm`` of the truth (after the consensus Sim(3))."""
    cm = (exp.accuracy or {}).get("median_position_cm_registered", math.inf)
    return exp.stats.n_models > 0 and exp.stats.registered_fraction >= 0.8 and cm <= within_cm


def building_verdict(runs: Mapping[str, tuple[str, Experiment]], within_cm: float = 5.0) -> Verdict:
    """Claim ``westwing-symmetry`` from :func:`building_experiments`' runs (:func:`reconstructed`):
    **confirmed** when the whole survey (row 0) and the hallway alone (1b) fail while the lobby
    (1a) and the lab (1c) reconstruct; **refuted** when the hallway reconstructs; else
    **inconclusive** (e.g. everything fails: the capture, not the symmetry, is then to blame)."""
    ok = {rid: reconstructed(exp, within_cm) for rid, (_, exp) in runs.items()}

    def says(rid: str) -> str:
        label, exp = runs[rid]
        st, acc = exp.stats, exp.accuracy or {}
        cm = acc.get("median_position_cm_registered", math.nan)
        labels = f", labels {cm:.3g} cm from the truth" if math.isfinite(cm) else ", no labels"
        return (f"{label} (row {rid}) registered {st.n_registered} of {st.n_images} frames in {st.n_models} "
                f"model(s){labels}: {'usable' if ok[rid] else 'failed'}")

    evidence = "; ".join(says(rid) for rid in runs) + "."
    others = [rid for rid in ("1a", "1c") if rid in ok]
    if "1b" not in ok:
        return Verdict.of("westwing-symmetry", "not tested here", evidence, why="the hallway was not surveyed")
    if ok["1b"]:
        word, why = "refuted", "the symmetric hallway reconstructs on its own"
    elif all(ok[r] for r in others) and not ok.get("0", False):
        word, why = "confirmed", ("the hallway and the whole survey fail while the lobby and the lab reconstruct "
                                  f"(usable: ≥ 80 % registered, labels within {within_cm:g} cm)")
    else:
        word, why = "inconclusive", ("the other regions fail too, so the symmetry is not singled out"
                                     if not all(ok[r] for r in others) else "the whole survey reconstructs")
    return Verdict.of("westwing-symmetry", word, evidence, why=why, extra={"usable": ok})


def rich_sfm_verdict(rich: Experiment, plain: Experiment, within_cm: float = 5.0) -> Verdict:
    """Claim ``rich-sfm`` (the rich room, filmed, reconstructs where the plain one did not):
    **confirmed** when the rich room is :func:`reconstructed` and the plain room, filmed the same
    way, registers fewer frames or verifies at most half the pairs; **refuted** when the rich
    room fails; else **inconclusive** (both reconstruct alike)."""
    r, p = rich.stats, plain.stats
    evidence = (f"Filmed the same way, the rich room registered {r.n_registered} of {r.n_images} frames "
                f"({r.n_matched_pairs} verified pairs), the plain room {p.n_registered} of {p.n_images} "
                f"({p.n_matched_pairs} pairs).")
    if not reconstructed(rich, within_cm):
        return Verdict.of("rich-sfm", "refuted", evidence, why="the rich room's reconstruction is not usable")
    contrast = p.n_registered < r.n_registered or p.n_matched_pairs <= 0.5 * r.n_matched_pairs
    return Verdict.of("rich-sfm", "confirmed" if contrast else "inconclusive", evidence,
                      why="the rich room reconstructs" + (" and the plain room registers fewer frames or half the pairs"
                                                           if contrast else ", but so does the plain room"))


def video_pipeline_verdict(rich: Experiment, seconds: float, beats_mean_pose: bool | None,
                           thesis_seconds: float = 330.0, within_cm: float = 5.0) -> Verdict:
    """Claim ``video-pipeline``: from ``seconds`` of (simulated) video the rich room
    reconstructs (:func:`reconstructed`) and ID 6 trained on its labels beats the mean training
    pose in both errors (``beats_mean_pose``, from :func:`feature_rich_verdict`'s record).
    **confirmed** when both hold with at most ``thesis_seconds`` of video; **refuted** when
    either fails with at least that much; else **inconclusive**."""
    ok = reconstructed(rich, within_cm)
    evidence = (f"{seconds:.0f} s of video (every kept frame of the sequences at 50 fps; the thesis: about "
                f"{thesis_seconds:.0f} s): the reconstruction is {'usable' if ok else 'not usable'}, and the network "
                + ("beats" if beats_mean_pose else "does not beat" if beats_mean_pose is not None else "was not tested against")
                + " the mean training pose in both errors.")
    if ok and beats_mean_pose:
        word = "confirmed" if seconds <= thesis_seconds else "inconclusive"
        why = "a localiser from this much video" + ("" if seconds <= thesis_seconds else ", more than the thesis'")
    elif beats_mean_pose is None and ok:
        word, why = "inconclusive", "no network was trained"
    else:
        word = "refuted" if seconds >= thesis_seconds else "inconclusive"
        why = "no working localiser" + ("" if seconds >= thesis_seconds else " from less video than the thesis'")
    return Verdict.of("video-pipeline", word, evidence, why=why)


def video_summary(rich: Experiment, plain: Experiment, incremental: Experiment | None = None,
                  localizer: pd.DataFrame | None = None) -> str:
    """Chapter 1.1's reconstruction findings in words, from the runs: how much of each room
    registered and in how many models, how good the registered labels are, and how well the
    structure-based localiser places the test frames."""

    def registered(exp: Experiment) -> str:
        st = exp.stats
        sizes = sorted(st.model_sizes, reverse=True) if st.model_sizes else []
        largest = f", the largest holding {sizes[0]}" if len(sizes) > 1 else ""
        return f"{st.n_registered} of {st.n_images} frames in {st.n_models} model(s){largest}"

    def labels(exp: Experiment) -> str:
        acc = exp.accuracy or {}
        cm = acc.get("median_position_cm_registered", math.nan)
        deg = acc.get("median_rotation_deg_registered", math.nan)
        return f"{cm:.2g} cm / {deg:.2g}°" if math.isfinite(cm) else "no labels"

    out = [f"The rich room registered {registered(rich)}; the plain room {registered(plain)}."]
    if rich.stats.n_models > 1 or rich.stats.registered_fraction < 0.95:
        out.append("Short video sequences that film different walls share no view, so no matcher "
                   "joins them into one model: more or longer sequences are the cure (the "
                   "thesis filmed 15 overlapping sequences of about 22 s).")
    text = f"The registered rich-room frames' labels are a median {labels(rich)} from the truth"
    if incremental is not None:
        text += f" (COLMAP's incremental mapper on the same frames: {labels(incremental)})"
    out.append(text + ".")
    if localizer is not None and len(localizer) and localizer["test frames"].iloc[0] > 0:
        row = localizer.iloc[0]
        out.append(f"The structure-based localiser places the {int(row['test frames'])} held-out "
                   f"test frames a median {row['median cm']:.2g} cm / {row['median °']:.2g}° from "
                   f"the truth ({100 * row['failed']:.0f} % failed).")
    return " ".join(out)


def experiments_table(experiments_by_label: Mapping[str, Experiment]) -> pd.DataFrame:
    """One row per experiment: registered, models, points, pairs, seconds and label accuracy."""
    rows = []
    for label, exp in experiments_by_label.items():
        r = exp.row()
        rows.append({"run": label, "registered": f"{r['n_registered']}/{r['n_images']}",
                     "models": r["n_models"], "model sizes": str(list(r["model_sizes"])[:5]),
                     "points": r["n_points3D"], "verified pairs": r["n_matched_pairs"],
                     "labels: median cm": r.get("median_position_cm_registered", math.nan),
                     "labels: median °": r.get("median_rotation_deg_registered", math.nan),
                     "labels ≤ 5 cm, 2°": r.get("within", math.nan),
                     "SfM s": r["seconds"], "failure": r["failure"]})
    return pd.DataFrame(rows)


#: the thesis' West Wing regions of Experiment 0.2 and their rows of ``tab:sfmresults``
BUILDING_ROWS = {"1a": ("WW, lobby", "lobby"), "1b": ("WW, hallway", "hallway"), "1c": ("WW, lab", "lab")}


def building_experiments(frames: int = 15, camera_scale: float = 1 / 6, stride: int = 15,
                         options: SfmOptions = CONFS["thesis"], seed: int = 0,
                         progress: bool = False, workers: int | None = None) -> dict[str, tuple[str, Experiment]]:
    """Experiment 0.2: the synthetic West Wing surveyed region by region (rows 1a-1c: one
    hand-held sequence of ``frames`` frames per region) and as a whole (row 0: the three
    sequences in one SfM run). The four SfM runs go side by side on ``workers`` processes
    (:func:`geoloss.parallel.side_by_side`: deterministic SfM runs SIFT and the mapper on one
    thread). Returns ``{row id: (label, Experiment)}``."""
    caps = {rid: render_capture("westwing", 1, frames, "handheld", camera_scale, seed, region=region,
                         stride=stride, progress=progress)
            for rid, (_, region) in BUILDING_ROWS.items()}
    # the full survey first: it is the longest run, so the regions fill the other process
    steps = [partial(run_experiment, merge_captures(list(caps.values())), options, name="westwing-full", progress=progress)]
    steps += [partial(run_experiment, caps[rid], options, name=f"westwing-{region}", progress=progress)
              for rid, (_, region) in BUILDING_ROWS.items()]
    results = side_by_side(*steps, workers=workers, what="SfM of the building")
    out = {"0": ("WW, full", results[0])}
    for (rid, (label, _)), exp in zip(BUILDING_ROWS.items(), results[1:], strict=True):
        out[rid] = (label, exp)
    return out


def photos_experiment(scene: str = "uwa_lab_plain", frames: int = 60, camera_scale: float = 1 / 6,
                      options: SfmOptions = CONFS["thesis"], seed: int = 0, progress: bool = False) -> Experiment:
    """Experiment 0.3: individually taken photos of a room (random independent poses)."""
    images = render_capture(scene, 1, frames, "photos", camera_scale, seed, progress=progress)
    return run_experiment(images, options, name=f"{scene}-photos", progress=progress)


def video_experiment(scene: str = "uwa_lab_rich", n_sequences: int = 15, frames: int = 20,
                     camera_scale: float = 1 / 6, stride: int = 5, options: SfmOptions = CONFS["thesis"],
                     seed: int = 0, progress: bool = False) -> Experiment:
    """Experiment 1.1: ``n_sequences`` hand-held video sequences of a room (the thesis: 15)."""
    images = render_capture(scene, n_sequences, frames, "handheld", camera_scale, seed, stride=stride,
                     progress=progress)
    return run_experiment(images, options, name=f"{scene}-video", progress=progress)


def timing_study(scene: str = "uwa_lab_rich", frame_counts: Sequence[int] = (20, 40, 80),
                 matchers: Sequence[str] = MATCHERS, n_sequences: int = 2, camera_scale: float = 1 / 6,
                 stride: int = 5, options: SfmOptions = CONFS["thesis"], seed: int = 0,
                 mappers: Sequence[str] | None = None, exhaustive_max: int | None = None,
                 progress: bool = False) -> pd.DataFrame:
    """SfM wall time against the number of frames for each matcher and mapper (cached runs keep
    the wall times they were built with). Frames: the first ``n / n_sequences`` of each of
    ``n_sequences`` hand-held sequences. ``mappers`` default to ``options.mapper``; exhaustive
    matching is skipped above ``exhaustive_max`` frames. Columns: ``matcher, mapper, frames,
    seconds, extract_s, match_s, map_s, registered_fraction, models, verified_pairs, label_cm,
    label_deg`` (medians over all frames, unregistered = infinite). The runs are threaded
    (``deterministic=False``), as a user would run COLMAP to time it."""
    longest = max(frame_counts)
    per_seq = math.ceil(longest / n_sequences)
    base = render_capture(scene, n_sequences, per_seq, "handheld", camera_scale, seed, stride=stride,
                   progress=progress)
    rows = []
    for n in frame_counts:
        images = merge_captures([base], first_frames=math.ceil(n / n_sequences))
        for mapper in mappers or [options.mapper]:
            for m in matchers:
                if m == "exhaustive" and exhaustive_max is not None and n > exhaustive_max:
                    continue
                # every stage on every core: the study times what a user's machine does (its
                # seconds vary from run to run whatever the threads; no verdict reads its models)
                opts = replace(options, matcher=m, mapper=mapper, deterministic=False)
                exp = run_experiment(images, opts, name=f"{scene}-timing-{n}-{m}-{mapper}", progress=progress)
                st = exp.stats
                rows.append({"matcher": m, "mapper": mapper, "frames": st.n_images,
                             "seconds": sum(st.seconds.values()), "extract_s": st.seconds.get("extract"),
                             "match_s": st.seconds.get("match"), "map_s": st.seconds.get("map"),
                             "registered_fraction": st.registered_fraction, "models": st.n_models,
                             "verified_pairs": st.n_matched_pairs,
                             "label_cm": (exp.accuracy or {}).get("median_position_cm", math.inf),
                             "label_deg": (exp.accuracy or {}).get("median_rotation_deg", math.inf)})
    return pd.DataFrame(rows)


def sfm_results_table(runs: Mapping[str, tuple[str, SfmStats | None]]) -> pd.DataFrame:
    """``tab:sfmresults``: our statistics beside the thesis' for each run ``id -> (scene, stats)``.

    ``id`` is the thesis' row (``"0"``, ``"1a"``, ..., ``"3"``); a missing run (``None``) shows as
    NaN. Columns: ``ID, scene, reg. img., avg. SIFT, matched pairs, avg. matches, points``
    (ours), the same with ``(thesis)``, plus ``of``, ``models``, ``verified pairs``, ``track
    length`` and ``reproj. px`` of ours. *matched pairs* is what the thesis' counts most likely
    are (its row 3 is nearly every pair of 3288 images): pairs with any raw match
    (:attr:`SfmStats.n_raw_pairs`); *verified pairs* have a two-view geometry with at least 15
    inliers, and *avg. matches* is the inlier matches per verified pair.
    """
    published = {r["id"]: r for r in thesis.THESIS_SFM_RESULTS}
    rows = []
    for rid, (scene, st) in runs.items():
        t = published.get(rid, {})
        ok = st is not None
        rows.append({
            "ID": rid, "scene": scene,
            "reg. img.": st.n_registered if ok else math.nan,
            "of": st.n_images if ok else math.nan,
            "models": st.n_models if ok else math.nan,
            "avg. SIFT": st.mean_keypoints if ok else math.nan,
            "matched pairs": st.n_raw_pairs if ok else math.nan,
            "verified pairs": st.n_matched_pairs if ok else math.nan,
            "avg. matches": st.mean_matches_per_pair if ok else math.nan,
            "points": st.n_points3D if ok else math.nan,
            "track length": st.mean_track_length if ok else math.nan,
            "reproj. px": st.mean_reprojection_error if ok else math.nan,
            "reg. img. (thesis)": t.get("registered", math.nan),
            "avg. SIFT (thesis)": t.get("avg_sift", math.nan),
            "matched pairs (thesis)": t.get("matched_pairs", math.nan),
            "avg. matches (thesis)": t.get("avg_matches", math.nan),
            "points (thesis)": t.get("points", math.nan),
        })
    return pd.DataFrame(rows)


def photos_summary(plain: Experiment, rich: Experiment, within_cm: float = 5.0) -> Verdict:
    """Claim ``plain-photos-fail`` (chapter 0.3) from the runs: how many photos of each room
    registered, in how many models, and how far their labels are from the truth (median over the
    registered photos, after the consensus Sim(3)); a reconstruction that is not
    :func:`reconstructed` counts as failed: **confirmed** when the plain room's fails, else
    **refuted**."""

    def part(exp: Experiment) -> tuple[str, bool]:
        st, acc = exp.stats, exp.accuracy or {}
        cm = acc.get("median_position_cm_registered", math.inf)
        deg = acc.get("median_rotation_deg_registered", math.inf)
        labels = f"labels {cm:.3g} cm / {deg:.2g}° from the truth" if math.isfinite(cm) else "no labels"
        return (f"registered {st.n_registered} of {st.n_images} photos in {st.n_models} model(s), "
                f"{labels}"), not reconstructed(exp, within_cm)

    p_text, p_failed = part(plain)
    r_text, r_failed = part(rich)
    reading = ("a failed reconstruction, as in the thesis" if p_failed else
               "a usable reconstruction — the thesis' plain room failed, ours did **not**")
    evidence = (f"At this profile the plain room {p_text}: {reading}. The rich room photographed the "
                f"same way {r_text}" + (" (it failed too)." if r_failed else "."))
    return Verdict.of("plain-photos-fail", "confirmed" if p_failed else "refuted", evidence,
                      why=f"usable: at least 80 % of the photos registered, labels within {within_cm:g} cm")


def point_cloud(exp: Experiment) -> Path | None:
    """The experiment's dense point cloud (PatchMatch, needs CUDA) or, without CUDA, its sparse
    cloud moved into the ground truth's frame (``sparse-world.ply``); ``None`` without a model."""
    if not exp.ok:
        return None
    dense = dense_reconstruction(exp.sfm_dir)
    return dense or export_point_cloud(exp.sfm_dir, exp.sfm_dir / "sparse-world.ply", exp.sim)


def localizer_summary(exp: Experiment, dataset: str | Path | None) -> pd.DataFrame:
    """The structure-based localiser (SIFT → 2D–3D → PnP against the experiment's model, the
    thesis' "Active Search" column) on the test split of ``dataset`` (a :func:`training_set`):
    one row with the test frames, median position (cm) and rotation (°) errors and the share of
    failed queries (failures count as infinite error)."""
    if dataset is None or not exp.ok:
        return pd.DataFrame([{"test frames": 0, "median cm": math.nan, "median °": math.nan,
                              "failed": math.nan}])
    test = datasets.read_dataset(dataset).query("split == 'test'")
    located = StructureLocalizer(exp.sfm_dir, sim=exp.sim).evaluate(test)
    return pd.DataFrame([{"test frames": len(test),
                          "median cm": 100 * float(located.position_error_m.median()),
                          "median °": float(located.rotation_error_deg.median()),
                          "failed": float(located.failed.mean())}])
