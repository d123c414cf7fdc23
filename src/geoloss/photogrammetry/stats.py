"""The statistics of an SfM run: the columns of the thesis' ``tab:sfmresults`` and more."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MIN_INLIERS", "SfmStats", "database_statistics", "model_statistics"]

#: verified image pairs need at least this many inlier matches (COLMAP's ``min_num_inliers``)
MIN_INLIERS = 15


@dataclass(frozen=True)
class SfmStats:
    """Statistics of one SfM run: the columns of the thesis' ``tab:sfmresults`` and more.

    From the database: ``n_images``; ``mean_keypoints`` (SIFT features per image);
    ``n_matched_pairs`` (image pairs whose verified two-view geometry has ≥ ``min_inliers``
    inlier matches); ``mean_matches_per_pair`` (inlier matches per such pair); ``n_raw_pairs``
    (pairs with at least one raw descriptor match, probably what the thesis counted);
    ``n_tried_pairs`` (pairs the matcher compared: N(N−1)/2 under exhaustive matching). From the
    largest model:
    ``n_registered``, ``n_points3D``, ``mean_track_length`` (observations per point),
    ``mean_reprojection_error`` (pixels). ``n_models``: models COLMAP split the scene into;
    ``model_sizes``: registered images per model, largest first. ``registered_per_sequence``:
    registered frames of each input sequence. ``seconds``: wall time per stage.
    ``failure``: why there is no model (``""`` when there is one).
    """

    n_images: int
    n_registered: int
    n_models: int
    n_points3D: int
    mean_keypoints: float
    n_matched_pairs: int
    mean_matches_per_pair: float
    n_raw_pairs: int
    mean_track_length: float
    mean_reprojection_error: float
    n_tried_pairs: int = 0
    model_sizes: tuple[int, ...] = ()
    registered_per_sequence: Mapping[str, tuple[int, int]] = field(default_factory=dict)
    seconds: Mapping[str, float] = field(default_factory=dict)
    matcher: str = ""
    failure: str = ""

    @property
    def registered_fraction(self) -> float:
        """Registered images / images (0..1)."""
        return self.n_registered / max(self.n_images, 1)

    @property
    def n_keypoints(self) -> int:
        """All SIFT features of all images."""
        return round(self.mean_keypoints * self.n_images)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model_sizes"] = list(self.model_sizes)
        d["registered_per_sequence"] = {k: list(v) for k, v in self.registered_per_sequence.items()}
        return d | {"registered_fraction": self.registered_fraction}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SfmStats:
        names = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in names}
        kw["model_sizes"] = tuple(kw.get("model_sizes", ()))
        kw["registered_per_sequence"] = {k: tuple(v) for k, v in kw.get("registered_per_sequence", {}).items()}
        return cls(**kw)

    @classmethod
    def read(cls, folder: str | Path) -> SfmStats:
        """The statistics of a finished :func:`run_sfm` folder (``stats.json``)."""
        return cls.from_dict(json.loads((Path(folder) / "stats.json").read_text()))


def database_statistics(database: str | Path, min_inliers: int = MIN_INLIERS) -> dict[str, Any]:
    """Counts from a COLMAP database: images, keypoints per image, verified, raw and tried pairs.

    A pair counts as matched when its two-view geometry has at least ``min_inliers`` inlier
    matches (``num_verified_image_pairs`` would also count pairs that failed verification); as
    raw-matched when it has at least one descriptor match; as tried when the matcher wrote a
    row for it (``num_matched_image_pairs``, which counts empty rows too).
    """
    import pycolmap

    db = pycolmap.Database.open(str(database))
    try:
        n_images = int(db.num_images())
        n_kp = int(db.num_keypoints())
        n_tried = int(db.num_matched_image_pairs())
        _, raw_counts = db.read_num_matches()
        _, inliers = db.read_two_view_geometry_num_inliers()
    finally:
        db.close()
    inl = np.asarray(inliers, dtype=float)
    good = inl[inl >= min_inliers]
    return {
        "n_images": n_images,
        "mean_keypoints": n_kp / max(n_images, 1),
        "n_matched_pairs": int(len(good)),
        "mean_matches_per_pair": float(good.mean()) if len(good) else 0.0,
        "n_raw_pairs": int(np.count_nonzero(np.asarray(raw_counts) > 0)),
        "n_tried_pairs": n_tried,
    }


def model_statistics(rec: Any) -> dict[str, Any]:
    """Registered images, points, mean track length and reprojection error (px) of a model."""
    n_points = int(rec.num_points3D())
    return {
        "n_registered": int(rec.num_reg_images()),
        "n_points3D": n_points,
        "mean_track_length": float(rec.compute_mean_track_length()) if n_points else math.nan,
        "mean_reprojection_error": float(rec.compute_mean_reprojection_error()) if n_points else math.nan,
    }
