"""The "your own room" chapter: the README's recipe, one step a cell, on rendered or real video.

videos → frames (:func:`geoloss.photogrammetry.prepare_images`) → SfM through the step cache
(:func:`geoloss.photogrammetry.sfm.reconstruct`, the ``video`` preset) → a gravity-aligned,
metric training set (:func:`geoloss.photogrammetry.export.export_training_set`, the last walk the
test split) → a network in a training preset (:func:`geoloss.experiments.regression.run`) and its
medians beside the mean pose and retrieval. Every step is cached by its inputs, so re-running the
chapter after a change recomputes only what depends on it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss.cache import cached_dir
from geoloss.config import RunConfig
from geoloss.errors import DataError
from geoloss.paths import cache_root

__all__ = ["RoomRun", "dataset_summary", "input_videos", "label_check", "label_sentence", "reconstruct",
           "train_and_evaluate", "training_set"]


def input_videos(videos: list[str] | None, scene: str = "uwa_lab_rich", n_sequences: int = 3,
                 frames: int = 15, camera_scale: float = 1 / 6, stride: int = 15) -> list[Path]:
    """The walks: the reader's ``videos`` (checked to exist), or ``n_sequences`` hand-held walks of
    ``frames`` frames through suite ``scene`` rendered as 10 fps MP4 (cached; every ``stride``-th
    frame of the 50 fps walk, so consecutive frames are far enough apart to triangulate)."""
    if videos:
        out = [Path(v).expanduser() for v in videos]
        for v in out:
            if not v.is_file():
                raise DataError("no such video", path=v)
        return out
    from geoloss.scenes.capture import render_capture

    capture = render_capture(scene, n_sequences, frames, "handheld", camera_scale, stride=stride, video=True)
    return sorted(capture.glob("seq-*/video.mp4"))


@dataclass(frozen=True)
class RoomRun:
    """A reconstruction of the walks: the frames' folder, the SfM run's folder (and the mapper
    that made it), its statistics."""

    walks: tuple[Path, ...]
    images: Path
    sfm_dir: Path
    mapper: str = "global"
    every: int = 1
    matcher: str = "sequential"

    def stats(self) -> Any:
        from geoloss.photogrammetry.stats import SfmStats

        return SfmStats.read(self.sfm_dir)

    def stats_table(self) -> pd.DataFrame:
        """The run's ``tab:sfmresults`` columns (and how many models), one row."""
        st = self.stats()
        return pd.DataFrame([{"frames": st.n_images, "registered": st.n_registered, "models": st.n_models,
                              "avg. SIFT": st.mean_keypoints, "verified pairs": st.n_matched_pairs,
                              "points": st.n_points3D, "seconds": round(sum(st.seconds.values()), 1)}])


def _fingerprint(paths: list[Path]) -> list[list[Any]]:
    return [[str(p.resolve()), p.stat().st_size, int(p.stat().st_mtime)] for p in paths]


def reconstruct(walks: list[Path], every: int = 1, matcher: str = "sequential",
                mapper: str = "global") -> RoomRun:
    """Frames of every ``every``-th video frame, one sequence per walk, then SfM (cached; the
    rendered walks' camera is given to COLMAP, a real video's is estimated)."""
    from geoloss.photogrammetry import prepare_images
    from geoloss.photogrammetry.sfm import CONFS
    from geoloss.photogrammetry.sfm import reconstruct as sfm_reconstruct

    walks = [Path(w) for w in walks]
    key = hashlib.sha256(json.dumps([_fingerprint(walks), every]).encode()).hexdigest()[:16]
    images = prepare_images(walks, cache_root() / "myroom-frames" / key, every=every)
    options = replace(CONFS["video"], matcher=matcher, mapper=mapper)
    capture = _capture_of(tuple(walks))
    if capture is not None:  # rendered walks know their camera; a phone's COLMAP calibrates itself
        from geoloss.scenes.capture import capture_camera

        options = replace(options, camera=capture_camera(capture).colmap_params())
    sfm_dir = sfm_reconstruct(images, options, name=f"myroom-{key}", on_failure="record")
    return RoomRun(tuple(walks), images, sfm_dir, mapper, every, matcher)


def _capture_of(walks: tuple[Path, ...]) -> Path | None:
    """The rendered capture the walks come from (their folders' parent), if they are rendered."""
    root = walks[0].parent.parent
    return root if (root / "camera.json").is_file() else None


def _truth_by_frame(run: RoomRun) -> pd.DataFrame | None:
    """The true pose of every extracted frame, indexed by its SfM image name
    (``seq-01-video/frame-000000.png``), for rendered walks; ``None`` for a reader's videos.

    A frames folder is matched to its walk by the video's SHA-256 (``frames.json``), a frame to
    the rendered frame it was decoded from by ``frames.csv``'s source index."""
    capture = _capture_of(run.walks)
    if capture is None:
        return None
    from geoloss.scenes.capture import read_ground_truth

    truth = read_ground_truth(capture)
    by_sha = {hashlib.sha256(w.read_bytes()).hexdigest(): w for w in run.walks}
    rows = {}
    for folder in sorted(d for d in run.images.iterdir() if (d / "frames.json").is_file()):
        walk = by_sha.get(json.loads((folder / "frames.json").read_text()).get("sha256"))
        if walk is None:
            continue
        for frame in pd.read_csv(folder / "frames.csv").itertuples():
            rows[f"{folder.name}/{frame.image}"] = truth.loc[f"{walk.parent.name}/frame-{frame.source_frame:06d}.png"]
    return pd.DataFrame.from_dict(rows, orient="index") if rows else None


def label_check(run: RoomRun, compare_with: str | None = None) -> pd.DataFrame | None:
    """For rendered walks: how far the SfM labels are from the truth after the best Sim(3)
    (:func:`~geoloss.photogrammetry.label_accuracy`: position in cm and rotation in °, medians
    over the registered frames; the share of all frames within 5 cm and 2°), per walk and over
    all walks; with ``compare_with`` (a mapper) also for the same frames mapped by it (cached).
    ``None`` for a reader's videos: there is no truth to compare with."""
    from geoloss.photogrammetry import label_accuracy
    from geoloss.photogrammetry.export import load_model

    truth = _truth_by_frame(run)
    if truth is None:
        return None
    runs = [run]
    if compare_with is not None and compare_with != run.mapper:
        runs.append(reconstruct(list(run.walks), run.every, run.matcher, compare_with))
    rows = []
    for r in runs:
        if r.stats().n_models == 0:
            continue
        errors = label_accuracy(load_model(r.sfm_dir), truth)
        errors["walk"] = errors["image"].str.split("/").str[0]
        for walk, group in [*errors.groupby("walk"), ("all walks", errors)]:
            reg = group[group["registered"]]
            good = (group["position_error_m"] <= 0.05) & (group["rotation_error_deg"] <= 2.0)
            rows.append({"mapper": r.mapper, "walk": walk, "registered": f"{len(reg)}/{len(group)}",
                         "median position cm": 100 * float(reg["position_error_m"].median()) if len(reg) else np.nan,
                         "median rotation °": float(reg["rotation_error_deg"].median()) if len(reg) else np.nan,
                         "within 5 cm & 2°": float(good.mean())})
    return pd.DataFrame(rows).set_index(["mapper", "walk"])


def label_sentence(check: pd.DataFrame | None) -> str:
    """One generated sentence on the label check (markdown)."""
    if check is None:
        return ("These are your videos: there is no true pose to check the labels against; the "
                "network's test errors below are against the SfM labels of the last walk.")
    parts = [f"{mapper} mapper: registered {row['registered']}, labels a median "
             f"{row['median position cm']:.3g} cm / {row['median rotation °']:.2g}° from the truth, "
             f"{row['within 5 cm & 2°']:.0%} within 5 cm and 2°"
             for (mapper, walk), row in check.iterrows() if walk == "all walks"]
    return ("Over all walks, after the best similarity to the true poses — " + "; ".join(parts) +
            ". A network trained on these labels cannot be more accurate than they are.")


def training_set(run: RoomRun, camera_height: float | None = None) -> Path:
    """The 7Scenes-layout training set of a reconstruction: floor at y = 0, y up, metres when
    ``camera_height`` (m) is given — for rendered walks default the walks' own median camera
    height — and the last walk as the test split (cached beside the run)."""
    from geoloss.photogrammetry.export import export_training_set

    capture = _capture_of(run.walks)
    if camera_height is None and capture is not None:
        from geoloss.scenes.capture import read_ground_truth

        camera_height = float(np.median(read_ground_truth(capture)["py"]))
    key = {"sfm": str(run.sfm_dir), "camera_height": camera_height}

    def build(folder: Path) -> None:
        folder.rmdir()  # export_training_set refuses an existing folder and writes atomically
        export_training_set(run.sfm_dir, folder, camera_height_m=camera_height, test_sequences=1)

    return cached_dir("myroom-sets", key, build, name=run.sfm_dir.name)


def dataset_summary(dataset: str | Path) -> pd.DataFrame:
    """Frames per split of a training set, and the span of its camera positions (m)."""
    from geoloss.datasets import read_dataset

    table = read_dataset(dataset)
    rows = []
    for split, group in table.groupby("split"):
        p = group[["px", "py", "pz"]].to_numpy(float)
        rows.append({"split": split, "frames": len(group),
                     "x span": float(np.ptp(p[:, 0])), "y (height) median": float(np.median(p[:, 1])),
                     "z span": float(np.ptp(p[:, 2]))})
    return pd.DataFrame(rows).set_index("split")


def train_and_evaluate(dataset: str | Path, loss_id: str = "6", training: str = "cpu-shared",
                       iterations: int = 600, training_options: dict | None = None,
                       seed: int = 0) -> pd.DataFrame:
    """The network trained on the set (a cached run) and its median test errors beside the
    mean training pose and retrieval on the same split."""
    from geoloss.experiments import regression

    base = RunConfig.preset(training, dataset=str(dataset), iterations=iterations, **(training_options or {}))
    run = regression.run_study([regression.loss_run(base, loss_id, seed)], progress=False).iloc[0]
    base_rows = regression.baseline_table(base)
    rows = [{"method": f"network (ID {loss_id}, {training})", "median position m": float(run["median_position_m"]),
             "median rotation °": float(run["median_rotation_deg"])}]
    for name in ("mean training pose", "retrieval (nearest image)"):
        rows.append({"method": name, "median position m": float(base_rows.loc[name, "median_position_m"]),
                     "median rotation °": float(base_rows.loc[name, "median_rotation_deg"])})
    return pd.DataFrame(rows).set_index("method")
