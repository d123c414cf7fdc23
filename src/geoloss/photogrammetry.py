"""Photogrammetry: video → frames → pycolmap SfM → statistics → aligned, metric training labels.

The thesis' pipeline starts from ~330 s of video of a room (15 sequences, 50 fps, every 5th
frame kept) and ends with pose labels from COLMAP. This module is that chapter as steps that
return their output paths (the hloc habit):

* :func:`extract_frames` / :func:`prepare_images` — every ``k``-th frame of a video (PyAV),
  optionally the sharpest of each window of ``k`` and a rejection of blurred frames
  (:func:`sharpness`, variance of the Laplacian); image folders are linked in as they are.
  Every input becomes one *sequence*: a sub-folder of the image root.
* :func:`run_sfm` — SIFT (one shared camera, known or estimated intrinsics), matching
  (``exhaustive`` as in the thesis, ``sequential`` for video, ``retrieval``: the top-k
  neighbours of each frame by a global descriptor of the pretrained EfficientNet-Lite0, so that
  the number of pairs grows linearly with the frames), incremental mapping. The largest model is
  kept in ``model/``, every model under ``models/``, COLMAP's log in ``colmap.log``, the
  statistics of ``tab:sfmresults`` in ``stats.json`` (:class:`SfmStats`). Fewer than 80 %
  registered frames warns. :func:`reconstruct` is the same step through the step cache.
* :func:`gravity_alignment` (floor plane by RANSAC → y up), :func:`scale_from_camera_height`,
  :func:`scale_from_distance`, :func:`align_to_ground_truth` (Sim(3), synthetic data) and
  :func:`label_accuracy` (median cm / degrees of the SfM labels against ground truth).
* :func:`export_7scenes` — a training set in the 7Scenes layout, split by sequence.
* :func:`export_point_cloud`, :func:`dense_reconstruction` (PatchMatch needs CUDA; without it
  the sparse cloud is used).
* :class:`StructureLocalizer` — the thesis' "Active Search" column: SIFT on the query, 2D–3D
  matches against the model's points, PnP + LO-RANSAC; a failed query is an infinite error.

Pinned to pycolmap 4.2.1's API (``pycolmap.Database.open``, ``match_image_pairs`` with
``ImportedPairingOptions``, ``Image.cam_from_world()``). COLMAP's multi-threaded bundle
adjustment is not deterministic: the same input can give slightly different numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from geoloss import geometry
from geoloss.errors import DataError, GeolossError

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "IMAGE_SUFFIXES",
    "MATCHERS",
    "THESIS_FEATURE_RICH",
    "THESIS_SFM_RESULTS",
    "VIDEO_SUFFIXES",
    "BUILDING_ROWS",
    "Experiment",
    "SfmError",
    "SfmOptions",
    "SfmStats",
    "StructureLocalizer",
    "accuracy_summary",
    "add_subcommand",
    "align_to_ground_truth",
    "consensus_sim3",
    "apply_sim3_to_model",
    "building_experiments",
    "capture",
    "capture_camera",
    "database_statistics",
    "dense_reconstruction",
    "export_7scenes",
    "export_training_set",
    "export_point_cloud",
    "experiments_table",
    "extract_frames",
    "feature_rich_comparison",
    "fit_plane_ransac",
    "global_descriptors",
    "gravity_alignment",
    "gravity_from_points",
    "label_accuracy",
    "load_model",
    "merge_captures",
    "model_statistics",
    "photos_experiment",
    "prepare_images",
    "read_ground_truth",
    "reconstruct",
    "retrieval_pairs",
    "sequential_pairs",
    "run_experiment",
    "run_sfm",
    "scale_from_camera_height",
    "scale_from_distance",
    "sim3_from_poses",
    "sfm_results_table",
    "sharpness",
    "timing_study",
    "training_set",
    "video_experiment",
]

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MATCHERS = ("exhaustive", "sequential", "retrieval")
MAPPERS = ("incremental", "global")
#: verified image pairs need at least this many inlier matches (COLMAP's ``min_num_inliers``)
MIN_INLIERS = 15
#: below this share of registered frames :func:`run_sfm` warns (nerfstudio's threshold)
MIN_REGISTERED_FRACTION = 0.8
_SFM_VERSION = 2

#: The thesis' ``tab:sfmresults`` (thesis lines 731-757): SfM statistics "extracted directly from
#: SQL databases produced by COLMAP". Matched pairs of row 3 (5.21e6) are ~all 5.40e6 pairs of
#: 3288 images, so the thesis probably counted every pair with any raw match.
THESIS_SFM_RESULTS: tuple[dict[str, Any], ...] = (
    {"id": "0", "scene": "WW, full", "registered": 998, "avg_sift": 3149, "matched_pairs": 1.81e4,
     "avg_matches": 63.06, "points": 1.83e6, "line": 743},
    {"id": "1a", "scene": "WW, lobby", "registered": 202, "avg_sift": 1925, "matched_pairs": 2.03e4,
     "avg_matches": 18.91, "points": 1.64e6, "line": 747},
    {"id": "1b", "scene": "WW, hallway", "registered": 201, "avg_sift": 1459, "matched_pairs": 2.01e4,
     "avg_matches": 12.60, "points": 2.86e6, "line": 748},
    {"id": "1c", "scene": "WW, lab", "registered": 283, "avg_sift": 4019, "matched_pairs": 3.99e4,
     "avg_matches": 16.82, "points": 5.18e6, "line": 749},
    {"id": "2", "scene": "UWA-lab (plain)", "registered": 3042, "avg_sift": 4524,
     "matched_pairs": 5.01e6, "avg_matches": 11.27, "points": 3.31e7, "line": 753},
    {"id": "3", "scene": "UWA-lab (rich)", "registered": 3228, "avg_sift": 1339,
     "matched_pairs": 5.21e6, "avg_matches": 8.85, "points": 4.51e7, "line": 757},
)

#: The thesis' ``tab:featurerichcomp`` (thesis lines 776-789): median errors of networks trained
#: on the SfM labels of the plain and the rich room.
THESIS_FEATURE_RICH: tuple[dict[str, Any], ...] = (
    {"scene": "UWA-lab (plain)", "network": "PoseNet (default)", "loss_id": "0",
     "position_m": 1.27, "rotation_deg": 7.87, "line": 783},
    {"scene": "UWA-lab (plain)", "network": "Proposed", "loss_id": "6",
     "position_m": 1.14, "rotation_deg": 7.90, "line": 784},
    {"scene": "UWA-lab (rich)", "network": "PoseNet (default)", "loss_id": "0",
     "position_m": 0.15, "rotation_deg": 1.17, "line": 788},
    {"scene": "UWA-lab (rich)", "network": "Proposed", "loss_id": "6",
     "position_m": 0.11, "rotation_deg": 0.89, "line": 789},
)


class SfmError(GeolossError):
    """A failed photogrammetry stage; the message names the input and the stage."""

    def __init__(self, message: str, path: str | Path | None = None, stage: str = "sfm"):
        self.path = None if path is None else Path(path)
        self.stage = stage
        where = f"{path}: " if path is not None else ""
        super().__init__(f"{where}[{stage}] {message}")


def _say(progress: bool, message: str) -> None:
    if progress:
        print(f"[photogrammetry] {message}", flush=True)


# --- frames from video ---------------------------------------------------------------------------


def sharpness(rgb: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (0..255 units²); low means blurred."""
    from scipy import ndimage

    img = np.asarray(rgb, dtype=np.float32)
    grey = img @ np.array([0.299, 0.587, 0.114], np.float32) if img.ndim == 3 else img
    return float(ndimage.laplace(grey).var())


def _decode(video: Path) -> Iterator[tuple[int, float, np.ndarray]]:
    """``(index, time_s, rgb)`` of every frame; DataError naming the video on a decoding error."""
    import av

    try:
        container = av.open(str(video))
    except (av.error.FFmpegError, OSError, ValueError) as err:
        raise DataError(f"[frames] cannot open the video ({err.__class__.__name__}: {err})",
                        path=video) from None
    with container:
        if not container.streams.video:
            raise DataError("[frames] the video has no frames (no video stream)", path=video)
        stream = container.streams.video[0]
        try:
            for i, frame in enumerate(container.decode(stream)):
                t = float(frame.time) if frame.time is not None else math.nan
                yield i, t, frame.to_ndarray(format="rgb24")
        except av.error.FFmpegError as err:
            raise DataError(f"[frames] decoding failed ({err})", path=video) from None


def extract_frames(video: str | Path, out_dir: str | Path, every: int = 5, sharpest: bool = False,
                   min_sharpness_ratio: float | None = None, max_frames: int | None = None,
                   overwrite: bool = False) -> Path:
    """Write every ``every``-th frame of ``video`` as ``out_dir/frame-XXXXXX.png``; returns ``out_dir``.

    The thesis kept every 5th frame of 50 fps video (10 frames per second). ``sharpest``: keep the
    sharpest frame of each window of ``every`` frames instead of the first. With
    ``min_sharpness_ratio = r`` a kept frame whose :func:`sharpness` is below ``r`` × the median of
    the kept frames is rejected as blurred. ``frames.csv`` lists every kept frame (source index,
    time in seconds, sharpness, whether it was rejected). Finished output (``frames.csv`` present)
    is reused unless ``overwrite``. Raises :class:`~geoloss.errors.DataError` naming the video for
    an unreadable file, a video without frames or frames of different sizes.
    """
    video, out_dir = Path(video), Path(out_dir)
    if every < 1:
        raise ValueError("every must be >= 1")
    if (out_dir / "frames.csv").is_file() and not overwrite:
        return out_dir
    if not video.is_file():
        raise DataError("[frames] the video does not exist", path=video)
    from PIL import Image

    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    rows: list[dict[str, Any]] = []
    size = None
    window: list[tuple[int, float, np.ndarray, float]] = []

    def flush() -> None:
        if not window:
            return
        best = max(window, key=lambda w: w[3]) if sharpest else window[0]
        i, t, rgb, s = best
        name = f"frame-{len(rows):06d}.png"
        Image.fromarray(rgb).save(tmp / name)
        rows.append({"image": name, "source_frame": i, "time_s": t, "sharpness": s})
        window.clear()

    try:
        for i, t, rgb in _decode(video):
            if size is None:
                size = rgb.shape[:2]
            elif rgb.shape[:2] != size:
                raise DataError(f"[frames] frame {i} is {rgb.shape[1]}x{rgb.shape[0]}, the first was "
                                f"{size[1]}x{size[0]}: frames of different sizes", path=video)
            if not sharpest and i % every:
                continue
            window.append((i, t, rgb, sharpness(rgb)))
            if not sharpest or len(window) == every:
                flush()
            if max_frames is not None and len(rows) >= max_frames:
                break
        flush()
        if not rows:
            raise DataError("[frames] the video has no frames", path=video)
        if min_sharpness_ratio is not None:
            median = float(np.median([r["sharpness"] for r in rows]))
            for r in rows:
                r["rejected"] = r["sharpness"] < min_sharpness_ratio * median
                if r["rejected"]:
                    (tmp / r["image"]).unlink()
            if all(r["rejected"] for r in rows):
                raise DataError("[frames] every frame was rejected as blurred", path=video)
        import pandas as pd

        pd.DataFrame(rows).to_csv(tmp / "frames.csv", index=False)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _check_same_size(images: Sequence[Path], stage: str = "images") -> tuple[int, int]:
    """``(width, height)`` shared by all ``images``; DataError naming the first that differs."""
    from PIL import Image, UnidentifiedImageError

    size = None
    for img in images:
        try:
            with Image.open(img) as im:
                s = im.size
        except (UnidentifiedImageError, OSError) as err:
            raise DataError(f"[{stage}] cannot read the image ({err})", path=img) from None
        if size is None:
            size = s
        elif s != size:
            raise DataError(f"[{stage}] image is {s[0]}x{s[1]} but {images[0].name} is "
                            f"{size[0]}x{size[1]}: one shared camera needs frames of one size",
                            path=img)
    if size is None:
        raise DataError(f"[{stage}] no images")
    return size


def prepare_images(inputs: Sequence[str | Path], out_dir: str | Path, every: int = 5,
                   sharpest: bool = False, min_sharpness_ratio: float | None = None,
                   max_frames: int | None = None, progress: bool = False) -> Path:
    """Gather videos and image folders as one image root: one sub-folder (= sequence) per input.

    A video ``a/b/room1.mp4`` becomes ``out_dir/room1/frame-XXXXXX.png`` (:func:`extract_frames`);
    an image folder is linked as ``out_dir/<folder name>``; a folder whose sub-folders hold the
    images (e.g. ``seq-01/``, ``seq-02/``) contributes each sub-folder. All images must have one
    size (one shared camera). Returns ``out_dir``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not inputs:
        raise DataError("[images] no input videos or image folders")
    all_images: list[Path] = []
    for item in map(Path, inputs):
        if item.is_file() and item.suffix.lower() in VIDEO_SUFFIXES:
            _say(progress, f"frames from {item} (every {every}th)")
            folder = extract_frames(item, out_dir / item.stem, every, sharpest, min_sharpness_ratio,
                                    max_frames)
            all_images += _image_files(folder)
        elif item.is_dir():
            subs = [d for d in sorted(item.iterdir()) if d.is_dir() and _image_files(d)]
            sources = [item] if _image_files(item) else subs
            if not sources:
                raise DataError("[images] the folder has no images (.png/.jpg) and no image "
                                "sub-folders", path=item)
            for src in sources:
                link = out_dir / src.name
                if link.is_symlink() or link.exists():
                    if link.resolve() != src.resolve():
                        raise DataError(f"[images] two inputs are both called {src.name!r}", path=src)
                else:
                    link.symlink_to(src.resolve(), target_is_directory=True)
                all_images += _image_files(link)
        elif item.is_file():
            raise DataError(f"[frames] not a video ({', '.join(VIDEO_SUFFIXES)}) or an image folder",
                            path=item)
        else:
            raise DataError("[images] does not exist", path=item)
    if not all_images:
        raise DataError("[images] the inputs hold no frames", path=out_dir)
    _check_same_size(all_images)
    return out_dir


# --- SfM -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SfmOptions:
    """Settings of one SfM run (every field goes into the cache key of :func:`reconstruct`).

    ``camera``: ``(model, params)`` of COLMAP, e.g. ``("PINHOLE", [fx, fy, cx, cy])`` with
    COLMAP pixel centres, shared by all images and kept fixed; ``None`` lets COLMAP estimate one
    ``SIMPLE_RADIAL`` camera (focal guess 1.2 × the larger side) and refine it.
    ``overlap``: sequential matching pairs each frame with the next ``overlap`` frames of its
    sequence; ``loop_k`` adds each frame's ``loop_k`` nearest frames of *other* sequences by
    global descriptor (COLMAP's loop detection, with the retrieval descriptor: without it the
    sequences of a multi-sequence capture never meet). ``retrieval_k``: retrieval matching pairs
    each frame with its ``k`` nearest frames by global descriptor (cosine). ``max_features``:
    SIFT features per image. ``mapper``: ``incremental`` (COLMAP's, as in the thesis) or
    ``global`` (GLOMAP's rotation averaging + global positioning, faster on many frames).
    ``num_threads``: -1 = all cores. ``seed``: COLMAP's PRNG (BA stays nondeterministic).
    ``init_min_inliers`` / ``abs_pose_min_inliers``: inliers COLMAP needs for its initial pair
    and to register a further image (its defaults 100 / 30 suit megapixel photos; small frames
    with a few hundred features need about half).
    """

    matcher: str = "exhaustive"
    max_features: int = 4096
    camera: tuple[str, tuple[float, ...]] | None = None
    overlap: int = 10
    retrieval_k: int = 20
    loop_k: int = 5
    mapper: str = "incremental"
    min_inliers: int = MIN_INLIERS
    num_threads: int = -1
    seed: int = 0
    init_min_inliers: int = 100
    abs_pose_min_inliers: int = 30

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise ValueError(f"unknown matcher {self.matcher!r}; choose one of {', '.join(MATCHERS)}")
        if self.mapper not in MAPPERS:
            raise ValueError(f"unknown mapper {self.mapper!r}; choose one of {', '.join(MAPPERS)}")
        if self.camera is not None:
            object.__setattr__(self, "camera", (str(self.camera[0]), tuple(float(v) for v in self.camera[1])))


@dataclass(frozen=True)
class SfmStats:
    """Statistics of one SfM run: the columns of the thesis' ``tab:sfmresults`` and more.

    From the database: ``n_images``; ``mean_keypoints`` (SIFT features per image);
    ``n_matched_pairs`` (image pairs whose verified two-view geometry has ≥ ``min_inliers``
    inlier matches); ``mean_matches_per_pair`` (inlier matches per such pair); ``n_raw_pairs``
    (pairs with any raw match, probably what the thesis counted). From the largest model:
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


@contextlib.contextmanager
def _stderr_to(path: Path) -> Iterator[None]:
    """Append everything written to file descriptor 2 (COLMAP's glog) to ``path``."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "ab") as log:
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def database_statistics(database: str | Path, min_inliers: int = MIN_INLIERS) -> dict[str, Any]:
    """Counts from a COLMAP database: images, keypoints per image, verified and raw pairs.

    A pair counts as matched when its two-view geometry has at least ``min_inliers`` inlier
    matches (``num_verified_image_pairs`` would also count pairs that failed verification).
    """
    import pycolmap

    db = pycolmap.Database.open(str(database))
    try:
        n_images = int(db.num_images())
        n_kp = int(db.num_keypoints())
        n_raw = int(db.num_matched_image_pairs())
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
        "n_raw_pairs": n_raw,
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


def _sequence_of(name: str) -> str:
    parts = Path(name).parts
    return parts[0] if len(parts) > 1 else ""


def _image_names(image_dir: Path) -> list[str]:
    names = []
    for folder, dirs, files in os.walk(image_dir, followlinks=True):  # sequences may be links
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        rel = Path(folder).relative_to(image_dir)
        names += [str(rel / f) for f in files if Path(f).suffix.lower() in IMAGE_SUFFIXES]
    return sorted(names)


def global_descriptors(image_dir: str | Path, names: Sequence[str], short_side: int = 160,
                       batch_size: int = 16) -> np.ndarray:
    """L2-normalised global descriptors (N×1280) of images: the pretrained EfficientNet-Lite0's
    average-pooled head features at ``short_side`` pixels (retrieval matching)."""
    import torch
    from PIL import Image

    from geoloss.models.efficientnet import EfficientNetLite0, preprocess

    net = EfficientNetLite0(pretrained=True).eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(names), batch_size):
            batch = []
            for nm in names[start:start + batch_size]:
                with Image.open(Path(image_dir) / nm) as im:
                    im = im.convert("RGB")
                    s = short_side / min(im.size)
                    im = im.resize((max(32, round(im.size[0] * s)), max(32, round(im.size[1] * s))),
                                   Image.BILINEAR)
                    batch.append(torch.from_numpy(np.asarray(im).copy()).permute(2, 0, 1))
            x = preprocess(torch.stack(batch).float())
            out.append(net.features(x).numpy())
    desc = np.concatenate(out).astype(np.float32)
    return desc / np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)


def retrieval_pairs(descriptors: np.ndarray, k: int) -> list[tuple[int, int]]:
    """Unique pairs ``(i, j)``, ``i < j``: each image with its ``k`` most similar (cosine) others."""
    n = len(descriptors)
    if n < 2:
        return []
    sim = descriptors @ descriptors.T
    np.fill_diagonal(sim, -np.inf)
    k = min(k, n - 1)
    nn = np.argpartition(-sim, k - 1, axis=1)[:, :k]
    pairs = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nn[i]}
    return sorted(pairs)


def sequential_pairs(names: Sequence[str], overlap: int, descriptors: np.ndarray | None = None,
                     loop_k: int = 0) -> list[tuple[int, int]]:
    """Unique pairs ``(i, j)``, ``i < j``, of sequential matching: each frame with the next
    ``overlap`` frames of its own sequence (``names`` sorted, ``seq/frame`` names), plus, with
    ``descriptors``, each frame's ``loop_k`` most similar frames of other sequences (loop
    closures that join the sequences into one model)."""
    seq = [_sequence_of(nm) for nm in names]
    n = len(names)
    pairs = {(i, j) for i in range(n) for j in range(i + 1, min(i + 1 + overlap, n)) if seq[i] == seq[j]}
    if descriptors is not None and loop_k > 0 and n > 1:
        sim = descriptors @ descriptors.T
        sim[np.equal.outer(seq, seq)] = -np.inf  # other sequences only
        k = min(loop_k, n - 1)
        nn = np.argpartition(-sim, k - 1, axis=1)[:, :k]
        pairs |= {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nn[i] if np.isfinite(sim[i, j])}
    return sorted(pairs)


def _match(db: Path, image_dir: Path, work_dir: Path, opts: SfmOptions, names: list[str]) -> None:
    import pycolmap

    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = opts.num_threads
    verification = pycolmap.TwoViewGeometryOptions()
    verification.min_num_inliers = opts.min_inliers
    cpu = pycolmap.Device.cpu
    if opts.matcher == "exhaustive":
        pycolmap.match_exhaustive(db, matching_options=matching, verification_options=verification,
                                  device=cpu)
        return
    if opts.matcher == "sequential":
        # COLMAP's sequential matcher orders by image name and pairs across sequence borders
        # too; pair within each sequence ourselves (the next `overlap` frames)
        several = len({_sequence_of(nm) for nm in names}) > 1
        desc = global_descriptors(image_dir, names) if opts.loop_k > 0 and several else None
        pairs = [(names[i], names[j]) for i, j in sequential_pairs(names, opts.overlap, desc, opts.loop_k)]
    else:
        desc = global_descriptors(image_dir, names)
        pairs = [(names[i], names[j]) for i, j in retrieval_pairs(desc, opts.retrieval_k)]
    pairs_file = work_dir / "pairs.txt"
    pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = pairs_file
    pycolmap.match_image_pairs(db, matching_options=matching, pairing_options=pairing,
                               verification_options=verification, device=cpu)


def _map(db: Path, image_dir: Path, out: Path, opts: SfmOptions, progress: bool) -> dict:
    import pycolmap

    fixed_camera = opts.camera is not None
    if opts.mapper == "global":
        options = pycolmap.GlobalPipelineOptions()
        options.num_threads = opts.num_threads
        options.random_seed = opts.seed
        options.min_num_matches = opts.min_inliers
        mapper = options.mapper
        mapper.num_threads = opts.num_threads
        mapper.random_seed = opts.seed
        mapper.global_positioning.use_gpu = False
        mapper.bundle_adjustment.ceres.use_gpu = False
        if fixed_camera:
            mapper.bundle_adjustment.refine_focal_length = False
            mapper.bundle_adjustment.refine_principal_point = False
            mapper.bundle_adjustment.refine_extra_params = False
        return pycolmap.global_mapping(db, image_dir, out, options=options)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = opts.num_threads
    mapping.random_seed = opts.seed
    mapping.min_num_matches = opts.min_inliers
    mapping.mapper.init_min_num_inliers = opts.init_min_inliers
    mapping.mapper.abs_pose_min_num_inliers = opts.abs_pose_min_inliers
    if fixed_camera:
        mapping.ba_refine_focal_length = False
        mapping.ba_refine_principal_point = False
        mapping.ba_refine_extra_params = False
    n_reg = [0]

    def on_image() -> None:
        n_reg[0] += 1
        if progress and n_reg[0] % 50 == 0:
            _say(progress, f"  {n_reg[0]} images registered")

    return pycolmap.incremental_mapping(db, image_dir, out, options=mapping, next_image_callback=on_image)


def run_sfm(image_dir: str | Path, work_dir: str | Path,
            camera: tuple[str, Sequence[float]] | None = None, matcher: str = "exhaustive",
            num_threads: int = -1, max_features: int = 4096, *, options: SfmOptions | None = None,
            on_failure: str = "raise", progress: bool = False) -> SfmStats:
    """SIFT → matching → incremental mapping of the images under ``image_dir``, into ``work_dir``.

    ``options`` (an :class:`SfmOptions`) overrides ``camera``, ``matcher``, ``num_threads`` and
    ``max_features``. Sub-folders of ``image_dir`` are sequences. Writes ``database.db``,
    ``models/<k>/`` (every model), ``model/`` (the largest), ``colmap.log``, ``pairs.txt``
    (sequential/retrieval) and ``stats.json``; returns the :class:`SfmStats`.

    With ``on_failure="raise"`` a run without any model, or with a sequence none of whose frames
    registered, raises :class:`SfmError` naming the input and the stage; ``"record"`` writes the
    outcome to ``stats.json`` (``failure``) and returns it. Fewer than 80 % registered frames
    warns (``UserWarning``) either way.
    """
    import pycolmap

    opts = options or SfmOptions(matcher=matcher, max_features=max_features,
                                 camera=None if camera is None else (camera[0], tuple(camera[1])),
                                 num_threads=num_threads)
    if on_failure not in ("raise", "record"):
        raise ValueError("on_failure must be 'raise' or 'record'")
    image_dir, work_dir = Path(image_dir), Path(work_dir)
    if not image_dir.is_dir():
        raise DataError("[sfm/extract] the image folder does not exist", path=image_dir)
    names = _image_names(image_dir)
    if not names:
        raise DataError("[sfm/extract] no images (.png/.jpg) in the folder", path=image_dir)
    _check_same_size([image_dir / n for n in names], stage="sfm/extract")
    work_dir.mkdir(parents=True, exist_ok=True)
    db = work_dir / "database.db"
    for stale in (db, work_dir / "model", work_dir / "models"):
        if stale.is_dir():
            shutil.rmtree(stale)
        elif stale.exists():
            stale.unlink()
    log = work_dir / "colmap.log"
    log.write_text(f"# COLMAP log of geoloss.photogrammetry.run_sfm, pycolmap {pycolmap.__version__}\n"
                   f"# images: {image_dir} ({len(names)}), options: {asdict(opts)}\n")
    pycolmap.set_random_seed(opts.seed)
    seconds: dict[str, float] = {}

    reader = pycolmap.ImageReaderOptions()
    if opts.camera is not None:
        reader.camera_model = opts.camera[0]
        reader.camera_params = ",".join(f"{v:.9g}" for v in opts.camera[1])
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = opts.num_threads
    extraction.sift.max_num_features = opts.max_features
    _say(progress, f"SIFT on {len(names)} images of {image_dir}")
    t0 = time.perf_counter()
    with _stderr_to(log):
        pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction,
                                  device=pycolmap.Device.cpu)
    seconds["extract"] = time.perf_counter() - t0
    _say(progress, f"{opts.matcher} matching ({seconds['extract']:.1f} s for SIFT)")
    t0 = time.perf_counter()
    with _stderr_to(log):
        _match(db, image_dir, work_dir, opts, names)
    seconds["match"] = time.perf_counter() - t0
    db_stats = database_statistics(db, opts.min_inliers)
    _say(progress, f"{db_stats['n_matched_pairs']} verified pairs ({seconds['match']:.1f} s); mapping")

    t0 = time.perf_counter()
    (work_dir / "models").mkdir()
    with _stderr_to(log):
        models = _map(db, image_dir, work_dir / "models", opts, progress)
    seconds["map"] = time.perf_counter() - t0
    ranked = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)
    failure = ""
    per_seq: dict[str, tuple[int, int]] = {}
    for nm in names:
        reg, tot = per_seq.get(_sequence_of(nm), (0, 0))
        per_seq[_sequence_of(nm)] = (reg, tot + 1)
    if ranked:
        best = ranked[0]
        best.write(_mkdir(work_dir / "model"))
        m_stats = model_statistics(best)
        for image in best.images.values():
            if image.has_pose:
                reg, tot = per_seq[_sequence_of(image.name)]
                per_seq[_sequence_of(image.name)] = (reg + 1, tot)
        empty = [s or "." for s, (reg, _) in per_seq.items() if reg == 0]
        if empty:
            failure = (f"no frame of sequence {', '.join(empty)} registered in the largest model "
                       f"({m_stats['n_registered']} of {len(names)} images)")
    else:
        m_stats = {"n_registered": 0, "n_points3D": 0, "mean_track_length": math.nan,
                   "mean_reprojection_error": math.nan}
        failure = (f"COLMAP reconstructed no model ({db_stats['n_matched_pairs']} verified image "
                   f"pairs of {len(names)} images; too little texture or overlap?)")
    stats = SfmStats(**db_stats, **m_stats, n_models=len(models),
                     model_sizes=tuple(int(r.num_reg_images()) for r in ranked),
                     registered_per_sequence=per_seq, seconds=seconds, matcher=opts.matcher,
                     failure=failure)
    (work_dir / "stats.json").write_text(json.dumps(stats.as_dict(), indent=1))
    _say(progress, f"{stats.n_registered}/{stats.n_images} registered in the largest of "
                   f"{stats.n_models} model(s), {stats.n_points3D} points ({seconds['map']:.1f} s)")
    if stats.registered_fraction < MIN_REGISTERED_FRACTION:
        warnings.warn(f"{image_dir}: only {stats.n_registered} of {stats.n_images} frames "
                      f"({100 * stats.registered_fraction:.0f} %) registered; COLMAP split the scene "
                      f"into {stats.n_models} model(s) of {list(stats.model_sizes)} images",
                      UserWarning, stacklevel=2)
    if failure and on_failure == "raise":
        stage = "sfm/mapping"
        raise SfmError(failure + f"; see {log}", path=image_dir, stage=stage)
    return stats


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def _images_fingerprint(image_dir: Path) -> list[list[Any]]:
    rows = []
    for nm in _image_names(image_dir):
        st = (image_dir / nm).stat()
        rows.append([nm, st.st_size, int(st.st_mtime_ns)])
    return rows


def reconstruct(image_dir: str | Path, options: SfmOptions = SfmOptions(), name: str | None = None,
                on_failure: str = "raise", progress: bool = False, overwrite: bool = False) -> Path:
    """:func:`run_sfm` through the step cache (step ``"sfm"``); returns the run's folder.

    The key holds the images (names, sizes, modification times) and every option. A run that
    raises leaves nothing in the cache, so a half-finished model is never reused; with
    ``on_failure="record"`` a finished run without a model is kept with its ``failure``.
    """
    from geoloss.cache import cached_dir

    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise DataError("[sfm] the image folder does not exist", path=image_dir)
    config = {"images": _images_fingerprint(image_dir), "options": asdict(options),
              "on_failure": on_failure, "version": _SFM_VERSION}

    def build(folder: Path) -> None:
        run_sfm(image_dir, folder, options=options, on_failure=on_failure, progress=progress)
        (folder / "images").symlink_to(image_dir.resolve(), target_is_directory=True)

    return cached_dir("sfm", config, build, name=name or f"{image_dir.name}-{options.matcher}",
                      overwrite=overwrite)


def load_model(sfm_dir: str | Path) -> Any:
    """The largest model (a ``pycolmap.Reconstruction``) of a :func:`run_sfm` folder."""
    import pycolmap

    path = Path(sfm_dir)
    model = path / "model" if (path / "model").is_dir() else path
    if not (model / "images.bin").is_file() and not (model / "images.txt").is_file():
        raise SfmError("no reconstruction here (the SfM run produced no model)", path=path,
                       stage="model")
    return pycolmap.Reconstruction(str(model))


# --- alignment and scale ---------------------------------------------------------------------------


def _camera_centres(rec: Any) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Names, centres (N×3) and camera-to-world quaternions (N×4 wxyz) of registered images."""
    names, ps, qs = [], [], []
    for image_id in sorted(rec.images):
        image = rec.images[image_id]
        if not image.has_pose:
            continue
        T = image.cam_from_world()
        xyzw = np.asarray(T.rotation.quat, dtype=float)
        p, q = geometry.from_colmap(np.r_[xyzw[3], xyzw[:3]], np.asarray(T.translation, dtype=float))
        names.append(image.name)
        ps.append(p)
        qs.append(q)
    return names, np.array(ps).reshape(-1, 3), np.array(qs).reshape(-1, 4)


def _points(rec: Any) -> tuple[np.ndarray, np.ndarray]:
    pts = rec.points3D
    if not len(pts):
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    xyz = np.array([p.xyz for p in pts.values()], dtype=float)
    rgb = np.array([p.color for p in pts.values()], dtype=np.uint8)
    return xyz, rgb


def fit_plane_ransac(points: np.ndarray, threshold: float, rng: np.random.Generator,
                     n_iterations: int = 500, normal_hint: np.ndarray | None = None,
                     max_angle_deg: float = 30.0) -> tuple[np.ndarray, float, np.ndarray]:
    """RANSAC plane ``n·x + d = 0`` (unit ``n``) with the most points within ``threshold``.

    With ``normal_hint`` only planes whose normal is within ``max_angle_deg`` of it (up to sign)
    are considered, and ``n`` is returned pointing along the hint. Refined by least squares on
    the inliers. Returns ``(n, d, inlier_mask)``.
    """
    X = np.asarray(points, dtype=float)
    if len(X) < 3:
        raise ValueError("a plane needs at least 3 points")
    best = (None, 0.0, np.zeros(len(X), bool))
    cos_max = math.cos(math.radians(max_angle_deg))
    hint = None if normal_hint is None else np.asarray(normal_hint, float) / np.linalg.norm(normal_hint)
    for _ in range(n_iterations):
        a, b, c = X[rng.choice(len(X), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        if hint is not None and abs(n @ hint) < cos_max:
            continue
        inl = np.abs(X @ n - n @ a) < threshold
        if inl.sum() > best[2].sum():
            best = (n, -float(n @ a), inl)
    n, d, inl = best
    if n is None or inl.sum() < 3:
        raise ValueError("no plane found (no sample within the allowed orientation)")
    centre = X[inl].mean(0)
    _, _, Vt = np.linalg.svd(X[inl] - centre)
    refit = Vt[2]
    if hint is None or abs(refit @ hint) >= cos_max:  # keep the refit only if it stays allowed
        n = refit
    if hint is not None and n @ hint < 0:
        n = -n
    d = -float(n @ centre)
    inl = np.abs(X @ n + d) < threshold
    return n, d, inl


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-12:  # opposite: half a turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1 + c)


def gravity_alignment(rec: Any, seed: int = 0, threshold: float | None = None) -> tuple[geometry.Sim3, dict]:
    """A rigid transform that puts the floor of a model at ``y = 0`` with ``y`` up.

    See :func:`gravity_from_points`; ``rec`` is a ``pycolmap.Reconstruction``.
    """
    _, p, q = _camera_centres(rec)
    xyz, _ = _points(rec)
    return gravity_from_points(xyz, p, q, seed=seed, threshold=threshold)


def gravity_from_points(points: np.ndarray, p: np.ndarray, q: np.ndarray, seed: int = 0,
                        threshold: float | None = None) -> tuple[geometry.Sim3, dict]:
    """Rigid transform (``s = 1``) putting the floor plane at ``y = 0``, ``y`` up, cameras above.

    The direction perpendicular to every camera's x axis (level cameras: no roll; poses ``p, q``,
    signed like their mean −y) is the first guess of gravity; the floor is the RANSAC plane
    (:func:`fit_plane_ransac`) within 3° of it fitted to
    the lowest dense layer of the points below the cameras (the floor rather than a table top,
    and not the few stray points below it).
    ``threshold`` (model units) defaults to 1 % of the points' extent. The cameras' median x, z
    go to 0. Returns the :class:`~geoloss.geometry.Sim3` and ``{"floor_points", "camera_height",
    "tilt_deg"}`` (inliers of the floor, the cameras' median height above it in model units, the
    angle between the floor normal and the cameras' up).
    """
    xyz = np.asarray(points, float).reshape(-1, 3)
    p = np.asarray(p, float).reshape(-1, 3)
    if len(p) < 2 or len(xyz) < 10:
        raise SfmError(f"too few cameras ({len(p)}) or points ({len(xyz)}) to find the floor",
                       stage="align/gravity")
    R_c2w = geometry.quat_to_matrix(q)
    up_guess = -np.mean(R_c2w[:, :, 1], axis=0)
    # a hand-held or robot camera barely rolls: its x axis (right) is level, so "up" is the
    # direction most perpendicular to every camera's x axis (the mean "up" above is biased by
    # the cameras' pitch; this is not)
    x_axes = R_c2w[:, :, 0]
    rng = np.random.default_rng(seed)
    best = np.zeros(len(x_axes), bool)
    for _ in range(200 if len(x_axes) >= 3 else 0):  # RANSAC: two x axes span the level plane
        i, j = rng.choice(len(x_axes), 2, replace=False)
        normal = np.cross(x_axes[i], x_axes[j])
        if np.linalg.norm(normal) < math.sin(math.radians(10.0)):
            continue  # nearly parallel x axes: the plane they span is ill-defined
        normal /= np.linalg.norm(normal)
        level = np.abs(x_axes @ normal) <= math.sin(math.radians(2.0))
        if level.sum() > best.sum():
            best = level
    if best.sum() >= max(3, 0.3 * len(x_axes)):  # wrongly registered frames do not tilt it
        _, sv, Vt = np.linalg.svd(x_axes[best], full_matrices=False)
        if sv[-1] < 0.5 * sv[-2]:
            up_guess = Vt[-1] * np.sign(Vt[-1] @ up_guess)
    up_guess /= np.linalg.norm(up_guess)
    below = xyz[xyz @ up_guess < np.median(p @ up_guess)]
    if len(below) < 10:
        raise SfmError("no points below the cameras: the floor is not in the model", stage="align/gravity")
    lo, hi = np.percentile(xyz, [5, 95], axis=0)
    thr = threshold if threshold is not None else 0.01 * float(np.linalg.norm(hi - lo))
    # the floor: the lowest layer (along the cameras' up) that holds a fair share of the points
    # below the cameras -- not the lowest 30 % of them, which a sparse floor does not fill
    h = below @ up_guess
    edges = np.arange(np.percentile(h, 0.5), h.max() + 2 * thr, 2 * thr)
    counts, _ = np.histogram(h, edges)
    dense = np.flatnonzero(counts >= max(5, 0.002 * len(h)))
    if len(dense):
        floor_h = 0.5 * (edges[dense[0]] + edges[dense[0] + 1])
        low = below[np.abs(h - floor_h) <= 3 * thr]
    else:
        low = below[h <= np.percentile(h, 30)]
    n, d, _ = fit_plane_ransac(low if len(low) >= 10 else below, thr, np.random.default_rng(seed),
                               normal_hint=up_guess, max_angle_deg=3.0)
    inliers = np.abs(xyz @ n + d) < thr
    R = _rotation_between(n, np.array([0.0, 1.0, 0.0]))
    # after rotating, the floor is y = -d: lift it to 0, centre the cameras in x and z
    t = np.array([0.0, d, 0.0])
    moved = p @ R.T + t
    t[[0, 2]] = -np.median(moved[:, [0, 2]], axis=0)
    sim = geometry.Sim3(1.0, R, t)
    height = float(np.median(sim.apply_points(p)[:, 1]))
    if height <= 0:
        raise SfmError("the floor plane found lies above the cameras", stage="align/gravity")
    tilt = float(np.degrees(np.arccos(np.clip(n @ up_guess, -1, 1))))
    return sim, {"floor_points": int(inliers.sum()), "camera_height": height, "tilt_deg": tilt}


def scale_from_camera_height(rec: Any, height_m: float, gravity: geometry.Sim3 | None = None) -> geometry.Sim3:
    """Scale a gravity-aligned model so that the cameras' median height is ``height_m`` metres.

    ``rec``: a ``pycolmap.Reconstruction`` or the camera centres (N×3, model frame); ``gravity``
    (default :func:`gravity_alignment` of ``rec``) is applied first. Returns the full similarity
    (gravity alignment, then scale). Like the thesis' hand-held video, this assumes the camera
    was carried at a roughly constant, known height.
    """
    if isinstance(rec, np.ndarray):
        p = rec.reshape(-1, 3)
        if gravity is None:
            raise ValueError("with camera centres, pass the gravity alignment too")
    else:
        _, p, _ = _camera_centres(rec)
    sim = gravity if gravity is not None else gravity_alignment(rec)[0]
    h = float(np.median(sim.apply_points(p)[:, 1]))
    if h <= 0:
        raise SfmError("the cameras are not above the floor plane", stage="align/scale")
    k = height_m / h
    return geometry.Sim3(sim.s * k, sim.R, sim.t * k)


def scale_from_distance(rec: Any, image_a: str, image_b: str, distance_m: float,
                        base: geometry.Sim3 | None = None) -> geometry.Sim3:
    """Scale so that the camera centres of images ``image_a`` and ``image_b`` are ``distance_m``
    metres apart (e.g. two photos taken at the ends of a tape measure); ``base`` is applied first."""
    names, p, _ = _camera_centres(rec)
    idx = {nm: i for i, nm in enumerate(names)}
    for nm in (image_a, image_b):
        if nm not in idx:
            raise SfmError(f"image {nm!r} is not registered", stage="align/scale")
    base = base or geometry.Sim3(1.0, np.eye(3), np.zeros(3))
    dist = float(np.linalg.norm(base.apply_points(p[idx[image_a]]) - base.apply_points(p[idx[image_b]])))
    if dist <= 0:
        raise SfmError("the two images have the same camera centre", stage="align/scale")
    k = distance_m / dist
    return geometry.Sim3(base.s * k, base.R, base.t * k)


def read_ground_truth(folder: str | Path) -> pd.DataFrame:
    """Ground-truth poses of rendered frames, indexed by image name relative to the image root.

    ``folder``: an image root of :func:`prepare_images` whose sequence folders hold
    ``poses.csv`` (as written by :func:`geoloss.scenes.suite.render_sequence`), or one such folder.
    """
    import pandas as pd

    folder = Path(folder)
    frames = []

    def add(csv: Path, prefix: str) -> None:
        df = pd.read_csv(csv)
        df["image"] = [prefix + nm for nm in df["image"]]
        frames.append(df)

    own = folder / "poses.csv" if (folder / "poses.csv").is_file() else folder.parent / "poses.csv"
    if own.is_file() and _image_files(folder if folder.name == "images" else folder / "images"):
        add(own, "")
    else:
        for d in sorted(folder.iterdir()):
            src = d.resolve()
            csv = src / "poses.csv" if (src / "poses.csv").is_file() else src.parent / "poses.csv"
            if d.is_dir() and csv.is_file():
                add(csv, f"{d.name}/")
    if not frames:
        raise DataError("[align/ground-truth] no poses.csv found", path=folder)
    return pd.concat(frames, ignore_index=True).drop_duplicates("image").set_index("image")


def sim3_from_poses(p_src: np.ndarray, q_src: np.ndarray, p_dst: np.ndarray, q_dst: np.ndarray,
                    use_rotations: bool = True) -> geometry.Sim3:
    """Similarity with ``p_dst ≈ s R p_src + t`` and ``R(q_dst) ≈ R R(q_src)``.

    With ``use_rotations`` ``R`` is the chordal mean of ``R(q_dst_i) R(q_src_i)^T`` (well posed
    even for a short, nearly straight camera path), then ``s`` and ``t`` by least squares on the
    centres; otherwise Umeyama on the centres alone.
    """
    if not use_rotations:
        return geometry.umeyama(p_src, p_dst)
    M = np.einsum("nij,nkj->ik", geometry.quat_to_matrix(q_dst), geometry.quat_to_matrix(q_src))
    U, _, Vt = np.linalg.svd(M)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    x = np.asarray(p_src, float) @ R.T
    y = np.asarray(p_dst, float)
    xc, yc = x - x.mean(0), y - y.mean(0)
    scale = float(np.sum(xc * yc) / max(np.sum(xc * xc), 1e-300))
    return geometry.Sim3(scale, R, y.mean(0) - scale * x.mean(0))


def consensus_sim3(p_src: np.ndarray, q_src: np.ndarray, p_dst: np.ndarray, q_dst: np.ndarray,
                   max_rotation_deg: float = 5.0, max_position_rel: float = 0.05,
                   n_rounds: int = 3) -> tuple[geometry.Sim3, np.ndarray]:
    """Sim(3) fitted to the largest group of cameras that agree, and that group (a mask).

    Each camera alone proposes the rotation ``R_i = R(q_dst_i) R(q_src_i)^T``; the proposal shared
    (within ``max_rotation_deg``) by the most cameras wins and :func:`sim3_from_poses` is fitted
    to them. Then ``n_rounds`` times: keep the cameras within ``max_position_rel`` × the extent
    of ``p_dst`` (90th-percentile spread) and ``max_rotation_deg`` after the fit, refit. Frames
    that SfM registered in a wrong place (flipped, or stitched at the wrong scale) then show up
    as large errors instead of dragging every other label off.
    """
    p_src, p_dst = np.asarray(p_src, float), np.asarray(p_dst, float)
    R_i = np.einsum("nij,nkj->nik", geometry.quat_to_matrix(q_dst), geometry.quat_to_matrix(q_src))
    n = len(R_i)
    cos_max = math.cos(math.radians(max_rotation_deg))
    candidates = np.arange(n) if n <= 400 else np.random.default_rng(0).choice(n, 400, replace=False)
    # angle(R_i, R_j) <= t  <=>  trace(R_i^T R_j) >= 1 + 2 cos t
    traces = np.einsum("cji,nji->cn", R_i[candidates], R_i)
    agree = traces >= 1 + 2 * cos_max
    mask = agree[int(np.argmax(agree.sum(1)))]
    if mask.sum() < 3:
        mask = np.ones(n, bool)
    lo, hi = np.percentile(p_dst, [5, 95], axis=0)
    tol = max_position_rel * max(float(np.linalg.norm(hi - lo)), 1e-9)
    sim = sim3_from_poses(p_src[mask], np.asarray(q_src)[mask], p_dst[mask], np.asarray(q_dst)[mask])
    for _ in range(n_rounds):
        p2, q2 = sim.apply_poses(p_src, q_src)
        ok = (np.linalg.norm(p2 - p_dst, axis=1) <= tol) & \
             (geometry.rotation_error_deg(q2, q_dst) <= max_rotation_deg)
        if ok.sum() < 3 or (ok == mask).all():
            break
        mask = ok
        sim = sim3_from_poses(p_src[mask], np.asarray(q_src)[mask], p_dst[mask], np.asarray(q_dst)[mask])
    return sim, mask


def align_to_ground_truth(rec: Any, ground_truth: pd.DataFrame, robust: bool = True,
                          use_rotations: bool = True) -> geometry.Sim3:
    """Sim(3) from the model's frame to the ground truth's.

    ``ground_truth``: indexed by image name with ``px..pz, qw..qz``. With ``robust`` (default)
    the fit is :func:`consensus_sim3`: the largest group of cameras that agree decides, so that
    wrongly registered frames (COLMAP sometimes registers a run of low-parallax frames flipped)
    count as wrong labels rather than pulling every label off. Otherwise one least-squares fit
    to all cameras (:func:`sim3_from_poses`).
    """
    names, p, q = _camera_centres(rec)
    keep = [i for i, nm in enumerate(names) if nm in ground_truth.index]
    if len(keep) < 3:
        raise SfmError(f"only {len(keep)} registered images have ground truth", stage="align/sim3")
    gt = ground_truth.loc[[names[i] for i in keep]]
    src_p, src_q = p[keep], q[keep]
    dst_p = gt[["px", "py", "pz"]].to_numpy(float)
    dst_q = gt[["qw", "qx", "qy", "qz"]].to_numpy(float)
    if robust and use_rotations:
        return consensus_sim3(src_p, src_q, dst_p, dst_q)[0]
    return sim3_from_poses(src_p, src_q, dst_p, dst_q, use_rotations)


def label_accuracy(rec: Any, ground_truth: pd.DataFrame, sim: geometry.Sim3 | None = None) -> pd.DataFrame:
    """Per image: the SfM label's error against ground truth after ``sim`` (default: the Sim(3)
    of :func:`align_to_ground_truth`). Frames COLMAP did not register have infinite error.

    Columns: ``image, registered, position_error_m, rotation_error_deg``.
    """
    import pandas as pd

    sim = sim if sim is not None else align_to_ground_truth(rec, ground_truth)
    names, p, q = _camera_centres(rec)
    p2, q2 = sim.apply_poses(p, q) if len(p) else (p, q)
    est = {nm: (p2[i], q2[i]) for i, nm in enumerate(names)}
    rows = []
    for nm, gt in ground_truth.iterrows():
        if nm in est:
            pe = float(geometry.position_error(est[nm][0], gt[["px", "py", "pz"]].to_numpy(float)))
            re = float(geometry.rotation_error_deg(est[nm][1], gt[["qw", "qx", "qy", "qz"]].to_numpy(float)))
            rows.append({"image": nm, "registered": True, "position_error_m": pe, "rotation_error_deg": re})
        else:
            rows.append({"image": nm, "registered": False, "position_error_m": math.inf,
                         "rotation_error_deg": math.inf})
    return pd.DataFrame(rows)


def accuracy_summary(errors: pd.DataFrame, within_m: float = 0.05, within_deg: float = 2.0) -> dict[str, float]:
    """Median position (cm) and rotation (°) errors of all frames (unregistered = infinite),
    and of the registered frames only; ``within``: the fraction of all frames whose label is
    within ``within_m`` and ``within_deg`` of the truth (5 cm / 2°: usable training labels)."""
    reg = errors[errors["registered"]]
    good = (errors["position_error_m"] <= within_m) & (errors["rotation_error_deg"] <= within_deg)
    return {
        "within": float(good.mean()) if len(errors) else 0.0,
        "median_position_cm": 100 * float(np.median(errors["position_error_m"])),
        "median_rotation_deg": float(np.median(errors["rotation_error_deg"])),
        "median_position_cm_registered": 100 * float(np.median(reg["position_error_m"])) if len(reg) else math.inf,
        "median_rotation_deg_registered": float(np.median(reg["rotation_error_deg"])) if len(reg) else math.inf,
        "registered_fraction": float(errors["registered"].mean()) if len(errors) else 0.0,
    }


def apply_sim3_to_model(sfm_dir: str | Path, sim: geometry.Sim3, out_dir: str | Path) -> Path:
    """Write the largest model of ``sfm_dir`` moved by ``sim`` (``x -> s R x + t``) to ``out_dir``."""
    import pycolmap

    rec = load_model(sfm_dir)
    rec.transform(pycolmap.Sim3d(float(sim.s), pycolmap.Rotation3d(np.asarray(sim.R, float)),
                                 np.asarray(sim.t, float).reshape(3, 1)))
    rec.write(_mkdir(Path(out_dir)))
    return Path(out_dir)


# --- export ----------------------------------------------------------------------------------------


def export_7scenes(sfm_dir: str | Path, out_dir: str | Path, sim: geometry.Sim3 | None = None,
                   test_sequences: Sequence[str] | int = 1, image_root: str | Path | None = None,
                   test_ground_truth: pd.DataFrame | None = None) -> Path:
    """Export the largest model's registered frames as a 7Scenes-layout training set.

    Poses are moved by ``sim`` (gravity + metric scale, or the Sim(3) to ground truth). Each input
    sequence becomes ``seq-XX`` (numbered in name order; ``export.json`` maps them); the
    ``test_sequences`` (names, or a count of the last sequences) form ``TestSplit.txt``, the rest
    ``TrainSplit.txt``. With ``test_ground_truth`` (synthetic data, indexed by image name) the
    test sequences get *every* frame with its true pose instead of the SfM labels, so a network
    trained on SfM labels is judged against the truth. Returns ``out_dir``, readable by
    :func:`geoloss.datasets.read_dataset`.
    """
    from PIL import Image

    from geoloss.datasets import write_7scenes_frame, write_7scenes_splits

    sfm_dir, out_dir = Path(sfm_dir), Path(out_dir)
    image_root = Path(image_root) if image_root is not None else sfm_dir / "images"
    rec = load_model(sfm_dir)
    names, p, q = _camera_centres(rec)
    if sim is not None:
        p, q = sim.apply_poses(p, q)
    seqs = sorted({_sequence_of(nm) for nm in names})
    if len(seqs) < 2:
        raise SfmError(f"a split by sequence needs at least 2 registered sequences, got {len(seqs)}",
                       path=sfm_dir, stage="export")
    if isinstance(test_sequences, int):
        test = seqs[-test_sequences:]
    else:
        test = [s for s in test_sequences if s in seqs]
    if not test or len(test) == len(seqs):
        raise SfmError(f"test sequences {list(test)} leave no train or no test split of {seqs}",
                       path=sfm_dir, stage="export")
    number = {s: k + 1 for k, s in enumerate(seqs)}
    counters = dict.fromkeys(seqs, 0)
    labels = {nm: (p[i], q[i]) for i, nm in enumerate(names)}
    if test_ground_truth is not None:
        labels = {nm: pq for nm, pq in labels.items() if _sequence_of(nm) not in test}
        for nm, row in test_ground_truth.iterrows():
            if _sequence_of(nm) in test:
                labels[nm] = (row[["px", "py", "pz"]].to_numpy(float), row[["qw", "qx", "qy", "qz"]].to_numpy(float))
    for nm in sorted(labels):
        s = _sequence_of(nm)
        with Image.open(image_root / nm) as im:
            rgb = np.asarray(im.convert("RGB"))
        write_7scenes_frame(out_dir, number[s], counters[s], rgb, *labels[nm])
        counters[s] += 1
    write_7scenes_splits(out_dir, [number[s] for s in seqs if s not in test], [number[s] for s in test])
    meta = {"sequences": {s: f"seq-{number[s]:02d}" for s in seqs}, "test": list(test),
            "frames": counters,
            "sim3": None if sim is None else {"s": sim.s, "R": np.asarray(sim.R).tolist(),
                                              "t": np.asarray(sim.t).tolist()}}
    (out_dir / "export.json").write_text(json.dumps(meta, indent=1))
    return out_dir


def export_training_set(sfm_dir: str | Path, out_dir: str | Path, camera_height_m: float | None = None,
                        test_sequences: int = 1, seed: int = 0) -> Path:
    """Your own footage → a training set: the largest model gravity-aligned (floor at ``y = 0``,
    ``y`` up, :func:`gravity_alignment`), in metres when ``camera_height_m`` is given
    (:func:`scale_from_camera_height`), exported with :func:`export_7scenes`. Written atomically
    (a temporary folder renamed into place); an existing ``out_dir`` is refused."""
    out_dir = Path(out_dir)
    if out_dir.exists():
        raise DataError("[export] the output folder exists; remove it or choose another", path=out_dir)
    rec = load_model(sfm_dir)
    sim, info = gravity_alignment(rec, seed=seed)
    if camera_height_m is not None:
        sim = scale_from_camera_height(rec, camera_height_m, sim)
        _say(True, f"floor: {info['floor_points']} points, tilt {info['tilt_deg']:.1f}° from the "
                   f"cameras' up; scale {sim.s:.4g} m per model unit")
    else:
        _say(True, "no camera height given: poses are gravity-aligned but in model units, not metres")
    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        export_7scenes(sfm_dir, tmp, sim=sim, test_sequences=test_sequences)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _say(True, f"training set: {out_dir}")
    return out_dir


def export_point_cloud(sfm_dir: str | Path, path: str | Path, sim: geometry.Sim3 | None = None) -> Path:
    """The largest model's 3D points (moved by ``sim``) with their colours as a binary PLY."""
    from geoloss.scenes.writers import write_points_ply

    rec = load_model(sfm_dir)
    xyz, rgb = _points(rec)
    if sim is not None and len(xyz):
        xyz = sim.apply_points(xyz)
    return write_points_ply(path, xyz, rgb)


def dense_reconstruction(sfm_dir: str | Path, out_dir: str | Path | None = None,
                         max_image_size: int = 1000, progress: bool = False) -> Path | None:
    """COLMAP PatchMatch stereo + fusion of the largest model → ``dense/fused.ply``.

    PatchMatch needs a CUDA build of pycolmap; without one this says so and returns ``None``
    (use the sparse cloud of :func:`export_point_cloud` instead).
    """
    import pycolmap

    if not getattr(pycolmap, "has_cuda", False):
        msg = "pycolmap has no CUDA: dense PatchMatch stereo is skipped, the sparse cloud is used"
        _say(True, msg)
        return None
    sfm_dir = Path(sfm_dir)
    out = Path(out_dir) if out_dir is not None else sfm_dir / "dense"
    opts = pycolmap.UndistortCameraOptions()
    opts.max_image_size = max_image_size
    with _stderr_to(sfm_dir / "colmap.log"):
        pycolmap.undistort_images(out, sfm_dir / "model", sfm_dir / "images", undistort_options=opts)
        pycolmap.patch_match_stereo(out)
        rec = pycolmap.stereo_fusion(out / "fused.ply", out)
    _say(progress, f"dense: {rec.num_points3D()} fused points")
    return out / "fused.ply"


# --- structure-based localiser ----------------------------------------------------------------------


class StructureLocalizer:
    """Localise query images against an SfM model (the thesis' "Active Search" column, simplified).

    Each 3D point gets the mean of its observations' SIFT descriptors (read from the run's
    database); a query's SIFT features are matched to the points (nearest neighbour with Lowe's
    ratio test), and ``pycolmap.estimate_and_refine_absolute_pose`` (P3P in LO-RANSAC, then
    refinement) gives the pose. Fewer than ``min_inliers`` inliers is a failure: the pose is NaN
    and :meth:`evaluate` counts its error as infinite. Poses are in the model's frame moved by
    ``sim`` (e.g. the alignment to ground truth).
    """

    def __init__(self, sfm_dir: str | Path, sim: geometry.Sim3 | None = None, ratio: float = 0.85,
                 min_inliers: int = 12, max_error_px: float = 8.0, max_features: int = 4096):
        import pycolmap

        self.sfm_dir = Path(sfm_dir)
        self.rec = load_model(self.sfm_dir)
        self.sim = sim
        self.ratio, self.min_inliers, self.max_error_px = ratio, min_inliers, max_error_px
        self.camera = next(iter(self.rec.cameras.values()))
        db = pycolmap.Database.open(str(self.sfm_dir / "database.db"))
        try:
            by_image: dict[int, np.ndarray] = {}
            ids, desc = [], []
            for pid, point in self.rec.points3D.items():
                acc = None
                for el in point.track.elements:
                    if el.image_id not in by_image:
                        by_image[el.image_id] = np.asarray(db.read_descriptors(el.image_id).data,
                                                           dtype=np.float32)
                    d = by_image[el.image_id][el.point2D_idx]
                    acc = d.copy() if acc is None else acc + d
                ids.append(pid)
                desc.append(acc)
        finally:
            db.close()
        D = np.array(desc, dtype=np.float32).reshape(-1, 128)
        self.point_desc = D / np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
        self.point_xyz = np.array([self.rec.points3D[i].xyz for i in ids], dtype=float).reshape(-1, 3)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = max_features
        extraction.num_threads = 1
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # FeatureExtractor wants a Bitmap
            self.sift = pycolmap.Sift(extraction, device=pycolmap.Device.cpu)

    def _match(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = desc / np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        qi, pi = [], []
        for start in range(0, len(q), 512):
            sim = q[start:start + 512] @ self.point_desc.T
            top2 = np.argpartition(-sim, 1, axis=1)[:, :2] if sim.shape[1] > 1 else np.zeros((len(sim), 1), int)
            s = np.take_along_axis(sim, top2, 1)
            order = np.argsort(-s, axis=1)
            top2, s = np.take_along_axis(top2, order, 1), np.take_along_axis(s, order, 1)
            d1 = np.sqrt(np.maximum(2 - 2 * s[:, 0], 0))
            d2 = np.sqrt(np.maximum(2 - 2 * s[:, 1], 0)) if s.shape[1] > 1 else np.full(len(s), np.inf)
            ok = d1 < self.ratio * d2
            qi.append(np.nonzero(ok)[0] + start)
            pi.append(top2[ok, 0])
        return (np.concatenate(qi) if qi else np.zeros(0, int)), (np.concatenate(pi) if pi else np.zeros(0, int))

    def localize(self, image: str | Path | np.ndarray) -> dict[str, Any]:
        """``{"p", "q", "success", "num_matches", "num_inliers"}`` for one query image
        (a path or an H×W×3 uint8 array of the model's camera size)."""
        import pycolmap
        from PIL import Image

        if isinstance(image, (str, Path)):
            with Image.open(image) as im:
                grey = np.asarray(im.convert("L"))
        else:
            arr = np.asarray(image)
            grey = arr if arr.ndim == 2 else np.asarray(Image.fromarray(arr).convert("L"))
        kp, desc = self.sift.extract(np.ascontiguousarray(grey, dtype=np.uint8))
        fail = {"p": np.full(3, np.nan), "q": np.full(4, np.nan), "success": False,
                "num_matches": 0, "num_inliers": 0}
        if len(kp) < 4 or len(self.point_desc) < 4:
            return fail
        qi, pi = self._match(np.asarray(desc, dtype=np.float32))
        fail["num_matches"] = int(len(qi))
        if len(qi) < max(4, self.min_inliers):
            return fail
        est = pycolmap.AbsolutePoseEstimationOptions()
        est.ransac.max_error = self.max_error_px
        est.ransac.random_seed = 0
        ans = pycolmap.estimate_and_refine_absolute_pose(
            np.asarray(kp[qi, :2], dtype=np.float64), self.point_xyz[pi], self.camera, est)
        if ans is None or int(ans["num_inliers"]) < self.min_inliers:
            fail["num_inliers"] = 0 if ans is None else int(ans["num_inliers"])
            return fail
        T = ans["cam_from_world"]
        xyzw = np.asarray(T.rotation.quat, dtype=float)
        p, q = geometry.from_colmap(np.r_[xyzw[3], xyzw[:3]], np.asarray(T.translation, dtype=float))
        if self.sim is not None:
            p, q = self.sim.apply_poses(p, q)
        return {"p": p, "q": q, "success": True, "num_matches": int(len(qi)),
                "num_inliers": int(ans["num_inliers"])}

    def evaluate(self, table: pd.DataFrame, progress: bool = False) -> pd.DataFrame:
        """Localise every row of a pose table (``image``, ``px..qz``): position/rotation errors,
        infinite for a failed query (the column ``failed`` says which)."""
        import pandas as pd

        rows = []
        for k, row in enumerate(table.itertuples(index=False)):
            r = self.localize(row.image)
            if r["success"]:
                pe = float(geometry.position_error(r["p"], [row.px, row.py, row.pz]))
                re = float(geometry.rotation_error_deg(r["q"], [row.qw, row.qx, row.qy, row.qz]))
            else:
                pe = re = math.inf
            rows.append({"image": row.image, "position_error_m": pe, "rotation_error_deg": re,
                         "failed": not r["success"], "num_inliers": r["num_inliers"]})
            if progress and (k + 1) % 25 == 0:
                _say(True, f"localised {k + 1}/{len(table)}")
        return pd.DataFrame(rows)


# --- the chapters: synthetic captures and experiments -------------------------------------------------


@dataclass(frozen=True)
class _PngWriter:
    folder: str

    def __call__(self, frame: Any) -> str:
        from PIL import Image

        name = f"frame-{frame.index:06d}.png"
        Image.fromarray(frame.rgb).save(Path(self.folder) / name)
        return name


def _photos(region: Any, n: int, rng: np.random.Generator, targets: np.ndarray | None) -> Any:
    """Individually taken photos: independent random positions, each looking at a random target."""
    from geoloss.scenes.trajectories import Trajectory, look_at

    lo, hi = (np.asarray(a, float) for a in region)
    p = lo + rng.random((n, 3)) * (hi - lo)
    if targets is None or len(targets) == 0:
        targets = (lo + hi) / 2 + (rng.random((16, 3)) * 2 - 1) * ((hi - lo) / 2 + 2.0)
    tgt = targets[rng.integers(0, len(targets), n)] + rng.normal(0, 0.3, (n, 3))
    far = np.linalg.norm(tgt - p, axis=1) < 0.6
    tgt[far] = p[far] + [0.0, 0.0, 1.0]
    q = look_at(p, tgt)
    return Trajectory(p, q, np.arange(n, dtype=float), "photos", None, None)


def capture(scene: str, n_sequences: int = 1, frames: int = 40, kind: str = "handheld",
            camera_scale: float = 1 / 6, seed: int = 0, region: str | None = None, stride: int = 5,
            workers: int | None = None, progress: bool = False) -> Path:
    """Render a synthetic capture of suite scene ``scene`` as an SfM image root (cached).

    ``n_sequences`` sequences ``seq-XX/`` of ``frames`` frames each, ``kind`` ``handheld`` (video
    walked through the room, every 5th frame of 50 fps), ``survey`` (turning on the spot along an
    ellipse), ``orbit`` (an arc round the room's middle looking at it, the sequences one after
    the other: the capture with the most SfM margin) or ``photos`` (individually taken,
    independent random poses). ``region``: one of the
    scene's regions (e.g. ``lobby``, ``hallway``, ``lab`` of ``westwing``); default the whole
    camera region. ``stride``: a hand-held video keeps every ``stride``-th frame of 50 fps (the
    thesis: 5); a larger stride covers more of the room with fewer frames (small profiles).
    Each sequence folder has ``poses.csv`` (ground truth); the root has
    ``camera.json`` with the camera and its COLMAP parameters.
    """
    from geoloss.cache import cached_dir
    from geoloss.scenes import suite
    from geoloss.scenes.render import RenderOptions, render_frames
    from geoloss.scenes.trajectories import handheld, orbit, survey

    spec = suite.SCENES[scene] if scene in suite.SCENES else suite._spec(scene)
    config = {"scene": scene, "spec": asdict(spec), "n": n_sequences, "frames": frames, "kind": kind,
              "scale": camera_scale, "seed": seed, "region": region, "stride": stride,
              "version": getattr(suite, "SCENES_VERSION", 1)}

    def build(folder: Path) -> None:
        from geoloss.scenes.cameras import get_camera

        sc = suite.build_scene(scene, seed)
        camera = get_camera(spec.camera).scaled(camera_scale)
        reg = sc.regions[region] if region is not None else sc.camera_region
        for k in range(n_sequences):
            rng = np.random.default_rng([seed, 2000 + k])
            targets = suite._targets_in(sc, reg)
            if kind == "handheld":
                traj = handheld(reg, frames, rng, targets=targets, speed=spec.speed, stride=stride)
            elif kind == "survey":
                traj = survey(reg, frames, rng, turns=1.0)
            elif kind == "photos":
                traj = _photos(reg, frames, rng, targets)
            elif kind == "orbit":  # the sequences walk consecutive stretches of one 150° arc
                arc = 150.0 / n_sequences
                traj = orbit(reg, frames, arc_deg=arc * (frames - 1) / frames, start_deg=k * arc,
                             stride=stride)
            else:
                raise ValueError(f"unknown capture kind {kind!r}")
            d = _mkdir(folder / f"seq-{k + 1:02d}")
            it = render_frames(sc, camera, traj.jobs(), options=RenderOptions(), seed=seed + k,
                               workers=workers, sink=_PngWriter(str(d)))
            _say(progress, f"render {scene} {region or ''} seq-{k + 1:02d}: {frames} {kind} frames")
            rows = ["image,px,py,pz,qw,qx,qy,qz"]
            for i, fname in enumerate(it):
                rows.append(",".join([fname] + [f"{v:.9g}" for v in (*traj.p[i], *traj.q[i])]))
            (d / "poses.csv").write_text("\n".join(rows) + "\n")
        (folder / "camera.json").write_text(json.dumps(
            {"camera": asdict(camera), "colmap": list(camera.colmap_params())}, indent=1))

    name = f"{scene}-{region or 'all'}-{kind}-{n_sequences}x{frames}"
    return cached_dir("photogrammetry-capture", config, build, name=name)


def capture_camera(images: str | Path) -> tuple[str, tuple[float, ...]]:
    """The COLMAP camera ``(model, params)`` of a :func:`capture`."""
    model, params = json.loads((Path(images) / "camera.json").read_text())["colmap"]
    return str(model), tuple(params)


@dataclass
class Experiment:
    """One SfM experiment on a synthetic capture: its folders, statistics and label accuracy."""

    images: Path
    sfm_dir: Path
    stats: SfmStats
    accuracy: dict[str, float] | None
    sim: geometry.Sim3 | None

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
    """Reconstruct a :func:`capture` (cached; a failure is recorded, not raised) and measure its
    labels against the ground truth after a Sim(3) alignment (:func:`label_accuracy`)."""
    images = Path(images)
    if known_camera:
        options = SfmOptions(**{**asdict(options), "camera": capture_camera(images)})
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
    seqs = sorted({_sequence_of(n) for n in _image_names(exp.images)})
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
                            settings: Any) -> pd.DataFrame:
    """``tab:featurerichcomp``: default PoseNet (ID 0) and the proposed loss (ID 6) trained on the
    SfM labels of each room (:func:`training_set`), median test errors against the *true*
    poses (mean over seeds), beside the thesis'."""
    import pandas as pd

    from geoloss import experiments

    rows = []
    for scene, dataset in datasets_by_scene.items():
        for t in THESIS_FEATURE_RICH:
            if t["scene"] != scene:
                continue
            row = {"scene": scene, "network": t["network"], "loss ID": t["loss_id"]}
            if dataset is not None:
                res = experiments.run_study(dataset, [experiments.RunSpec(t["loss_id"], s) for s in seeds],
                                            settings, progress=False)
                agg = experiments.aggregate(res, "loss_id").iloc[0]
                row.update({"median position m": agg["median_position_m_mean"],
                            "median rotation °": agg["median_rotation_deg_mean"],
                            "seeds": int(agg["n_seeds"])})
            else:
                row.update({"median position m": math.nan, "median rotation °": math.nan, "seeds": 0})
            row.update({"thesis position m": t["position_m"], "thesis rotation °": t["rotation_deg"]})
            rows.append(row)
    return pd.DataFrame(rows)


def experiments_table(experiments_by_label: Mapping[str, Experiment]) -> pd.DataFrame:
    """One row per experiment: registered, models, points, pairs, seconds and label accuracy."""
    import pandas as pd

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


def merge_captures(captures: Sequence[str | Path], first_frames: int | None = None) -> Path:
    """One image root whose sequences are those of several :func:`capture` folders, renumbered
    ``seq-01, seq-02, ...`` in order (links, cached); ``first_frames`` keeps only the first
    frames of each sequence (subsets for the timing study)."""
    from geoloss.cache import cached_dir

    captures = [Path(c).resolve() for c in captures]
    seqs = [d for c in captures for d in sorted(c.iterdir()) if d.is_dir() and d.name.startswith("seq-")]

    def build(folder: Path) -> None:
        for k, d in enumerate(seqs):
            out = _mkdir(folder / f"seq-{k + 1:02d}")
            files = _image_files(d)[:first_frames] if first_frames else _image_files(d)
            for f in files:
                (out / f.name).symlink_to(f)
            if (d / "poses.csv").is_file():
                import pandas as pd

                df = pd.read_csv(d / "poses.csv")
                df[df["image"].isin([f.name for f in files])].to_csv(out / "poses.csv", index=False)
        shutil.copy(captures[0] / "camera.json", folder / "camera.json")

    config = {"captures": [str(c) for c in captures], "first_frames": first_frames}
    return cached_dir("photogrammetry-capture", config, build, name=f"merged-{len(seqs)}seq")


#: the thesis' West Wing regions of Experiment 0.2 and their rows of ``tab:sfmresults``
BUILDING_ROWS = {"1a": ("WW, lobby", "lobby"), "1b": ("WW, hallway", "hallway"), "1c": ("WW, lab", "lab")}


def building_experiments(frames: int = 15, camera_scale: float = 1 / 6, stride: int = 15,
                         options: SfmOptions = SfmOptions(), seed: int = 0,
                         progress: bool = False) -> dict[str, tuple[str, Experiment]]:
    """Experiment 0.2: the synthetic West Wing surveyed region by region (rows 1a-1c: one
    hand-held sequence of ``frames`` frames per region) and as a whole (row 0: the three
    sequences in one SfM run). Returns ``{row id: (label, Experiment)}``."""
    caps = {rid: capture("westwing", 1, frames, "handheld", camera_scale, seed, region=region,
                         stride=stride, progress=progress)
            for rid, (_, region) in BUILDING_ROWS.items()}
    out = {"0": ("WW, full", run_experiment(merge_captures(list(caps.values())), options,
                                            name="westwing-full", progress=progress))}
    for rid, (label, region) in BUILDING_ROWS.items():
        out[rid] = (label, run_experiment(caps[rid], options, name=f"westwing-{region}", progress=progress))
    return out


def photos_experiment(scene: str = "uwa_lab_plain", frames: int = 60, camera_scale: float = 1 / 6,
                      options: SfmOptions = SfmOptions(), seed: int = 0, progress: bool = False) -> Experiment:
    """Experiment 0.3: individually taken photos of a room (random independent poses)."""
    images = capture(scene, 1, frames, "photos", camera_scale, seed, progress=progress)
    return run_experiment(images, options, name=f"{scene}-photos", progress=progress)


def video_experiment(scene: str = "uwa_lab_rich", n_sequences: int = 15, frames: int = 20,
                     camera_scale: float = 1 / 6, stride: int = 5, options: SfmOptions = SfmOptions(),
                     seed: int = 0, progress: bool = False) -> Experiment:
    """Experiment 1.1: ``n_sequences`` hand-held video sequences of a room (the thesis: 15)."""
    images = capture(scene, n_sequences, frames, "handheld", camera_scale, seed, stride=stride,
                     progress=progress)
    return run_experiment(images, options, name=f"{scene}-video", progress=progress)


def timing_study(scene: str = "uwa_lab_rich", frame_counts: Sequence[int] = (20, 40, 80),
                 matchers: Sequence[str] = MATCHERS, n_sequences: int = 2, camera_scale: float = 1 / 6,
                 stride: int = 5, options: SfmOptions = SfmOptions(), seed: int = 0,
                 mappers: Sequence[str] | None = None, exhaustive_max: int | None = None,
                 progress: bool = False) -> pd.DataFrame:
    """SfM wall time against the number of frames for each matcher and mapper (cached runs keep
    the wall times they were built with). Frames: the first ``n / n_sequences`` of each of
    ``n_sequences`` hand-held sequences. ``mappers`` default to ``options.mapper``; exhaustive
    matching is skipped above ``exhaustive_max`` frames. Columns: ``matcher, mapper, frames,
    seconds, extract_s, match_s, map_s, registered_fraction, models, verified_pairs, label_cm,
    label_deg`` (medians over all frames, unregistered = infinite)."""
    import pandas as pd

    longest = max(frame_counts)
    per_seq = math.ceil(longest / n_sequences)
    base = capture(scene, n_sequences, per_seq, "handheld", camera_scale, seed, stride=stride,
                   progress=progress)
    rows = []
    for n in frame_counts:
        images = merge_captures([base], first_frames=math.ceil(n / n_sequences))
        for mapper in mappers or [options.mapper]:
            for m in matchers:
                if m == "exhaustive" and exhaustive_max is not None and n > exhaustive_max:
                    continue
                opts = SfmOptions(**{**asdict(options), "matcher": m, "mapper": mapper})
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


# --- the chapters' tables ------------------------------------------------------------------------------


def sfm_results_table(runs: Mapping[str, tuple[str, SfmStats | None]]) -> pd.DataFrame:
    """``tab:sfmresults``: our statistics beside the thesis' for each run ``id -> (scene, stats)``.

    ``id`` is the thesis' row (``"0"``, ``"1a"``, ..., ``"3"``); a missing run (``None``) shows as
    NaN. Columns: ``ID, scene, reg. img., avg. SIFT, matched pairs, avg. matches, points``
    (ours), the same with ``(thesis)``, plus ``models``, ``registered %``, ``track length`` and
    ``reproj. px`` of ours.
    """
    import pandas as pd

    thesis = {r["id"]: r for r in THESIS_SFM_RESULTS}
    rows = []
    for rid, (scene, st) in runs.items():
        t = thesis.get(rid, {})
        ok = st is not None
        rows.append({
            "ID": rid, "scene": scene,
            "reg. img.": st.n_registered if ok else math.nan,
            "of": st.n_images if ok else math.nan,
            "models": st.n_models if ok else math.nan,
            "avg. SIFT": st.mean_keypoints if ok else math.nan,
            "matched pairs": st.n_matched_pairs if ok else math.nan,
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


# --- command line ------------------------------------------------------------------------------------


def _parse_camera(text: str | None) -> tuple[str, tuple[float, ...]] | None:
    if not text:
        return None
    model, _, params = text.partition(":")
    try:
        values = tuple(float(v) for v in params.split(","))
    except ValueError:
        raise GeolossError(f"--camera {text!r}: expected MODEL:p1,p2,... e.g. PINHOLE:500,500,320,240") from None
    return model.upper(), values


def _cmd_sfm(args: argparse.Namespace) -> int:
    out = Path(args.out)
    images = prepare_images(args.inputs, out / "images", every=args.every, sharpest=args.sharpest,
                            min_sharpness_ratio=args.min_sharpness, max_frames=args.max_frames,
                            progress=True)
    opts = SfmOptions(matcher=args.matcher, max_features=args.max_features,
                      camera=_parse_camera(args.camera), overlap=args.overlap,
                      retrieval_k=args.retrieval_k, loop_k=args.loop_k, mapper=args.mapper,
                      num_threads=args.threads)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        stats = run_sfm(images, out, options=opts, progress=True)
    if args.ply:
        export_point_cloud(out, out / "sparse.ply")
    dense_reconstruction(out) if args.dense else None
    if args.export:
        export_training_set(out, args.export, camera_height_m=args.camera_height,
                            test_sequences=args.test_sequences)
    print(json.dumps({k: v for k, v in stats.as_dict().items() if k != "registered_per_sequence"}, indent=1))
    print(f"model: {out / 'model'}   log: {out / 'colmap.log'}")
    return 0


def add_subcommand(subparsers: Any) -> None:
    """``geoloss sfm INPUT... --out DIR``: videos and/or image folders → a COLMAP model."""
    p = subparsers.add_parser(
        "sfm", help="structure from motion (pycolmap) on videos or image folders",
        description="Frames from videos (every k-th), SIFT, matching and mapping. "
                    "Writes DIR/images/<input>/, DIR/database.db, DIR/model/ (the largest model), "
                    "DIR/models/, DIR/colmap.log and DIR/stats.json.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="video files and/or image folders")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--matcher", choices=MATCHERS, default="sequential",
                   help="exhaustive (the thesis; N² pairs), sequential (video) or retrieval "
                        "(top-k by a global descriptor); default sequential")
    p.add_argument("--every", type=int, default=5, help="keep every k-th video frame (default 5)")
    p.add_argument("--sharpest", action="store_true", help="keep the sharpest frame of each window of k")
    p.add_argument("--min-sharpness", type=float, default=None,
                   help="reject frames sharper than less than this × the median sharpness (e.g. 0.5)")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames per video")
    p.add_argument("--camera", default=None,
                   help="known intrinsics MODEL:params in COLMAP's convention, e.g. PINHOLE:fx,fy,cx,cy "
                        "(default: estimated)")
    p.add_argument("--max-features", type=int, default=4096, help="SIFT features per image")
    p.add_argument("--overlap", type=int, default=10, help="sequential: frames paired ahead")
    p.add_argument("--retrieval-k", type=int, default=20, help="retrieval: neighbours per frame")
    p.add_argument("--loop-k", type=int, default=5,
                   help="sequential: loop-closure pairs per frame with other sequences (0: none)")
    p.add_argument("--mapper", choices=MAPPERS, default="incremental",
                   help="incremental (COLMAP, as in the thesis) or global (GLOMAP; faster on many frames)")
    p.add_argument("--export", default=None, metavar="DATASET",
                   help="also write a 7Scenes-layout training set here (gravity-aligned: floor y = 0, y up)")
    p.add_argument("--camera-height", type=float, default=None, metavar="M",
                   help="--export: the camera's height above the floor in metres (metric scale); "
                        "without it the poses stay in model units")
    p.add_argument("--test-sequences", type=int, default=1,
                   help="--export: the last N inputs form the test split (default 1)")
    p.add_argument("--threads", type=int, default=-1, help="threads (-1: all cores)")
    p.add_argument("--ply", action="store_true", help="also write DIR/sparse.ply")
    p.add_argument("--dense", action="store_true", help="PatchMatch stereo + fusion (needs CUDA)")
    p.set_defaults(func=_cmd_sfm)

