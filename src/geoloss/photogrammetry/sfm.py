"""SfM with pycolmap: SIFT, matching, mapping; named option presets; the cached step.

* :class:`SfmOptions` and :data:`CONFS` (named presets, the hloc ``confs`` habit): ``thesis``
  (COLMAP's defaults: 4096 SIFT features, exhaustive matching, the incremental mapper, inlier
  thresholds 100 / 30), ``small-frames`` (frames of a few hundred pixels, as the book renders
  them: 2048 features, thresholds 50 / 15), ``video`` (``small-frames`` with sequential matching
  plus loop closures and GLOMAP's global mapper: many frames of several walks).
* :func:`run_sfm` — SIFT (one shared camera, known or estimated intrinsics), matching
  (``exhaustive`` as in the thesis, ``sequential`` for video, ``retrieval``: the top-k
  neighbours of each frame by a global descriptor of the pretrained EfficientNet-Lite0, so that
  the number of pairs grows linearly with the frames), mapping. The largest model is kept in
  ``model/``, every model under ``models/``, COLMAP's log in ``colmap.log``, the statistics in
  ``stats.json`` (:class:`~geoloss.photogrammetry.stats.SfmStats`). Fewer than 80 % registered
  frames warns. :func:`reconstruct` is the same step through the step cache.

Pinned to pycolmap 4.2.1's API (``pycolmap.Database.open``, ``match_image_pairs`` with
``ImportedPairingOptions``, ``Image.cam_from_world()``, ``RANSACOptions.random_seed``).

Deterministic by default (:attr:`SfmOptions.deterministic`): the same images give the same
model, bit for bit, in every process. Multi-threaded COLMAP does not: its SIFT numbers the
images in the order their extraction finishes (so the mapper meets them in another order), an
unseeded RANSAC draws from its worker thread's generator in whatever state the thread's earlier
pairs left it, and a multi-threaded bundle adjustment sums in the order its threads finish.
``tests/test_sfm_determinism.py`` checks it across two processes.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from geoloss.cache import atomic_write_bytes, cached_dir, stat_fingerprint, temp_prefix
from geoloss.errors import DataError, SfmError, reporting_disk_full
from geoloss.photogrammetry.frames import SFM_DISK_HINT, check_same_size, image_names, sequence_of
from geoloss.photogrammetry.log import say, stderr_to
from geoloss.photogrammetry.stats import (
    MIN_INLIERS,
    SfmStats,
    database_statistics,
    model_statistics,
)

__all__ = ["CONFS", "MAPPERS", "check_camera", "descriptors_of", "MATCHERS", "MIN_REGISTERED_FRACTION", "SfmOptions", "global_descriptors",
           "load_model", "preset", "reconstruct", "retrieval_pairs", "run_sfm", "sequential_pairs",
           "sift_keypoints"]

MATCHERS = ("exhaustive", "sequential", "retrieval")
MAPPERS = ("incremental", "global")
#: below this share of registered frames :func:`run_sfm` warns (nerfstudio's threshold)
MIN_REGISTERED_FRACTION = 0.8
_SFM_VERSION = 3  # 3: n_raw_pairs counts pairs with a raw match, n_tried_pairs the rest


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
    ``num_threads``: -1 = all cores. ``seed``: every RANSAC's and the mappers' seed.
    ``deterministic`` (default): the same images give the same model bit for bit — SIFT and the
    mapper run on one thread whatever ``num_threads`` says (see the module docstring for why)
    and every RANSAC draws from ``seed``; matching keeps ``num_threads`` (each pair's verification
    is seeded on its own, so its result does not depend on the thread it ran on). ``False``:
    every stage on ``num_threads`` — faster on many cores, another model on every run.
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
    deterministic: bool = True
    init_min_inliers: int = 100
    abs_pose_min_inliers: int = 30

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise ValueError(f"unknown matcher {self.matcher!r}; choose one of {', '.join(MATCHERS)}")
        if self.mapper not in MAPPERS:
            raise ValueError(f"unknown mapper {self.mapper!r}; choose one of {', '.join(MAPPERS)}")
        if self.camera is not None:
            camera = (str(self.camera[0]).upper(), tuple(float(v) for v in self.camera[1]))
            check_camera(*camera)
            object.__setattr__(self, "camera", camera)

    def threads(self, stage: str) -> int:
        """COLMAP's threads for ``stage`` (``extract``, ``match``, ``map``): one for SIFT and the
        mapper when :attr:`deterministic`, else :attr:`num_threads`."""
        if self.deterministic and stage in ("extract", "map"):
            return 1
        return self.num_threads


def check_camera(model: str, params: Sequence[float]) -> None:
    """Raise ``ValueError`` unless ``params`` are valid parameters of COLMAP camera ``model``
    (e.g. ``PINHOLE``: fx, fy, cx, cy), naming what the model needs."""
    import pycolmap

    if model not in pycolmap.CameraModelId.__members__ or model == "INVALID":
        known = ", ".join(m for m in pycolmap.CameraModelId.__members__ if m != "INVALID")
        raise ValueError(f"unknown COLMAP camera model {model!r}; known: {known}")
    camera = pycolmap.Camera.create_from_model_name(1, model, 1.0, 100, 100)
    expected = len(camera.params)
    if len(params) != expected or not all(math.isfinite(v) for v in params):
        raise ValueError(f"camera model {model} takes {expected} parameters ({camera.params_info}), "
                         f"got {len(params)}: {', '.join(f'{v:g}' for v in params)}")


#: named presets (see the module docstring); :func:`preset` returns one with overrides
CONFS: dict[str, SfmOptions] = {
    "thesis": SfmOptions(),
    "small-frames": SfmOptions(max_features=2048, init_min_inliers=50, abs_pose_min_inliers=15),
    "video": SfmOptions(matcher="sequential", mapper="global", max_features=2048, init_min_inliers=50,
                        abs_pose_min_inliers=15),
}


def preset(name: str, **overrides: Any) -> SfmOptions:
    """The :data:`CONFS` preset ``name`` with ``overrides`` (any :class:`SfmOptions` field)."""
    if name not in CONFS:
        raise ValueError(f"unknown SfM preset {name!r}; choose one of {', '.join(CONFS)}")
    return replace(CONFS[name], **overrides)


def global_descriptors(image_dir: str | Path, names: Sequence[str], short_side: int = 160,
                       batch_size: int = 16) -> np.ndarray:
    """L2-normalised global descriptors (N×1280) of images: the pretrained EfficientNet-Lite0's
    average-pooled head features at ``short_side`` pixels (retrieval matching)."""
    from PIL import Image

    def rgb(nm: str) -> np.ndarray:
        with Image.open(Path(image_dir) / nm) as im:
            return np.asarray(im.convert("RGB"))

    return descriptors_of((rgb(nm) for nm in names), short_side, batch_size)


def descriptors_of(images: Iterable[np.ndarray], short_side: int = 160, batch_size: int = 16) -> np.ndarray:
    """:func:`global_descriptors` of H×W×3 uint8 arrays (N×1280, L2-normalised)."""
    import torch
    from PIL import Image

    from geoloss.models.efficientnet import EfficientNetLite0, preprocess

    net = EfficientNetLite0(pretrained=True).eval()
    out, batch = [], []

    def flush() -> None:
        with torch.no_grad():
            out.append(net.features(preprocess(torch.stack(batch).float())).numpy())
        batch.clear()

    for rgb in images:
        im = Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8))
        s = short_side / min(im.size)
        im = im.resize((max(32, round(im.size[0] * s)), max(32, round(im.size[1] * s))), Image.BILINEAR)
        batch.append(torch.from_numpy(np.asarray(im).copy()).permute(2, 0, 1))
        if len(batch) == batch_size:
            flush()
    if batch:
        flush()
    desc = np.concatenate(out).astype(np.float32) if out else np.zeros((0, 1280), np.float32)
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
    seq = [sequence_of(nm) for nm in names]
    n = len(names)
    pairs = {(i, j) for i in range(n) for j in range(i + 1, min(i + 1 + overlap, n)) if seq[i] == seq[j]}
    if descriptors is not None and loop_k > 0 and n > 1:
        sim = descriptors @ descriptors.T
        sim[np.equal.outer(seq, seq)] = -np.inf  # other sequences only
        k = min(loop_k, n - 1)
        nn = np.argpartition(-sim, k - 1, axis=1)[:, :k]
        pairs |= {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nn[i] if np.isfinite(sim[i, j])}
    return sorted(pairs)


def extract_sift(db: Path, image_dir: Path, names: Sequence[str],
                 camera: tuple[str, Sequence[float]] | None, max_features: int, num_threads: int,
                 first_octave: int = -1, log: Path | None = None) -> float:
    """COLMAP's SIFT on ``names`` under ``image_dir`` into the database ``db``, one camera for
    all (``camera``: ``(model, params)`` kept as given; None: COLMAP's guess), COLMAP's log
    appended to ``log``; returns the seconds it took."""
    import contextlib

    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    if camera is not None:
        reader.camera_model = camera[0]
        reader.camera_params = ",".join(f"{v:.9g}" for v in camera[1])
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    extraction.sift.max_num_features = max_features
    extraction.sift.first_octave = first_octave
    t0 = time.perf_counter()
    with stderr_to(log) if log is not None else contextlib.nullcontext():
        pycolmap.extract_features(db, image_dir, image_names=list(names),
                                  camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
    return time.perf_counter() - t0


def _matching_options(opts: SfmOptions) -> tuple[Any, Any]:
    """COLMAP's matching and two-view verification options of ``opts``."""
    import pycolmap

    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = opts.threads("match")
    verification = pycolmap.TwoViewGeometryOptions()
    verification.min_num_inliers = opts.min_inliers
    if opts.deterministic:
        # seeded, each RANSAC re-seeds its generator: a pair's geometry no longer depends on
        # which worker thread verified it, nor on the pairs that thread verified before
        verification.ransac.random_seed = opts.seed
    return matching, verification


def _match(db: Path, image_dir: Path, work_dir: Path, opts: SfmOptions, names: list[str]) -> None:
    import pycolmap

    matching, verification = _matching_options(opts)
    cpu = pycolmap.Device.cpu
    if opts.matcher == "exhaustive":
        pycolmap.match_exhaustive(db, matching_options=matching, verification_options=verification,
                                  device=cpu)
        return
    if opts.matcher == "sequential":
        # COLMAP's sequential matcher orders by image name and pairs across sequence borders
        # too; pair within each sequence ourselves (the next `overlap` frames)
        several = len({sequence_of(nm) for nm in names}) > 1
        desc = global_descriptors(image_dir, names) if opts.loop_k > 0 and several else None
        pairs = [(names[i], names[j]) for i, j in sequential_pairs(names, opts.overlap, desc, opts.loop_k)]
    else:
        desc = global_descriptors(image_dir, names)
        pairs = [(names[i], names[j]) for i, j in retrieval_pairs(desc, opts.retrieval_k)]
    match_pairs(db, work_dir, pairs, opts)


def match_pairs(db: Path, work_dir: Path, pairs: Sequence[tuple[str, str]], opts: SfmOptions) -> None:
    """Match and verify the image ``pairs`` (names) of a database, through ``work_dir/pairs.txt``
    (SIFT matching on the CPU; ``opts``: threads and the inliers a verified pair needs)."""
    import pycolmap

    matching, verification = _matching_options(opts)
    pairs_file = work_dir / "pairs.txt"
    pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = pairs_file
    pycolmap.match_image_pairs(db, matching_options=matching, pairing_options=pairing,
                               verification_options=verification, device=pycolmap.Device.cpu)


def _map(db: Path, image_dir: Path, out: Path, opts: SfmOptions, progress: bool) -> dict:
    import pycolmap

    fixed_camera = opts.camera is not None
    if opts.mapper == "global":
        options = pycolmap.GlobalPipelineOptions()
        options.num_threads = opts.threads("map")
        options.random_seed = opts.seed
        options.min_num_matches = opts.min_inliers
        mapper = options.mapper
        mapper.num_threads = opts.threads("map")
        mapper.random_seed = opts.seed
        mapper.global_positioning.use_gpu = False
        mapper.bundle_adjustment.ceres.use_gpu = False
        if fixed_camera:
            mapper.bundle_adjustment.refine_focal_length = False
            mapper.bundle_adjustment.refine_principal_point = False
            mapper.bundle_adjustment.refine_extra_params = False
        return pycolmap.global_mapping(db, image_dir, out, options=options)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = opts.threads("map")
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
            say(progress, f"  {n_reg[0]} images registered")

    return pycolmap.incremental_mapping(db, image_dir, out, options=mapping, next_image_callback=on_image)


def run_sfm(image_dir: str | Path, work_dir: str | Path,
            camera: tuple[str, Sequence[float]] | None = None, matcher: str = "exhaustive",
            num_threads: int = -1, max_features: int = 4096, *, options: SfmOptions | None = None,
            on_failure: str = "raise", progress: bool = False) -> SfmStats:
    """SIFT → matching → incremental mapping of the images under ``image_dir``, into ``work_dir``.

    ``options`` (an :class:`SfmOptions`) overrides ``camera``, ``matcher``, ``num_threads`` and
    ``max_features``. Sub-folders of ``image_dir`` are sequences. Writes ``database.db``,
    ``models/<k>/`` (every model), ``model/`` (the largest), ``colmap.log``, ``pairs.txt``
    (sequential/retrieval) and ``stats.json``; returns the :class:`SfmStats`. Those of an
    earlier run in ``work_dir`` are removed first (never reused: they may be of other images);
    ``model/`` and ``stats.json`` appear whole or not at all.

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
    names = image_names(image_dir)
    if not names:
        raise DataError("[sfm/extract] no images (.png/.jpg) in the folder", path=image_dir)
    check_same_size([image_dir / n for n in names], stage="sfm/extract")
    work_dir.mkdir(parents=True, exist_ok=True)
    db = work_dir / "database.db"
    for stale in (db, work_dir / "model", work_dir / "models", work_dir / "stats.json",
                  work_dir / "pairs.txt"):
        if stale.is_dir():
            shutil.rmtree(stale)
        elif stale.exists():
            stale.unlink()
    log = work_dir / "colmap.log"
    log.write_text(f"# COLMAP log of geoloss.photogrammetry.run_sfm, pycolmap {pycolmap.__version__}\n"
                   f"# images: {image_dir} ({len(names)}), options: {asdict(opts)}\n")
    pycolmap.set_random_seed(opts.seed)
    seconds: dict[str, float] = {}

    say(progress, f"SIFT on {len(names)} images of {image_dir}")
    seconds["extract"] = extract_sift(db, image_dir, names, opts.camera, opts.max_features,
                                      opts.threads("extract"), log=log)
    say(progress, f"{opts.matcher} matching ({seconds['extract']:.1f} s for SIFT)")
    t0 = time.perf_counter()
    with stderr_to(log):
        _match(db, image_dir, work_dir, opts, names)
    seconds["match"] = time.perf_counter() - t0
    db_stats = database_statistics(db, opts.min_inliers)
    say(progress, f"{db_stats['n_matched_pairs']} verified pairs ({seconds['match']:.1f} s); mapping")

    t0 = time.perf_counter()
    (work_dir / "models").mkdir()
    with stderr_to(log):
        models = _map(db, image_dir, work_dir / "models", opts, progress)
    seconds["map"] = time.perf_counter() - t0
    ranked = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)
    failure = ""
    per_seq: dict[str, tuple[int, int]] = {}
    for nm in names:
        reg, tot = per_seq.get(sequence_of(nm), (0, 0))
        per_seq[sequence_of(nm)] = (reg, tot + 1)
    if ranked:
        best = ranked[0]
        # written beside and renamed into place: a half-written model/ would load as a model
        tmp = Path(tempfile.mkdtemp(prefix=temp_prefix("model"), dir=work_dir))
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # mkdtemp makes 0700 folders; give the usual mode
        try:
            with reporting_disk_full("the model", work_dir / "model", hint=SFM_DISK_HINT):
                best.write(tmp)
                os.replace(tmp, work_dir / "model")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        m_stats = model_statistics(best)
        for image in best.images.values():
            if image.has_pose:
                reg, tot = per_seq[sequence_of(image.name)]
                per_seq[sequence_of(image.name)] = (reg + 1, tot)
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
    with reporting_disk_full("the SfM statistics", work_dir / "stats.json", hint=SFM_DISK_HINT):
        atomic_write_bytes(work_dir / "stats.json", json.dumps(stats.as_dict(), indent=1).encode())
    say(progress, f"{stats.n_registered}/{stats.n_images} registered in the largest of "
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


def reconstruct(image_dir: str | Path, options: SfmOptions = SfmOptions(), name: str | None = None,
                on_failure: str = "raise", progress: bool = False, overwrite: bool = False) -> Path:
    """:func:`run_sfm` through the step cache (step ``"sfm"``); returns the run's folder.

    The key holds the images (names, sizes, modification times) and every option. A run that
    raises leaves nothing in the cache, so a half-finished model is never reused; with
    ``on_failure="record"`` a finished run without a model is kept with its ``failure``.
    """
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise DataError("[sfm] the image folder does not exist", path=image_dir)
    names = image_names(image_dir)
    config = {"images": stat_fingerprint((image_dir / nm for nm in names), names), "options": asdict(options),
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


def _sift_extractor(max_features: int):
    import pycolmap

    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = 1
    opts.sift.max_num_features = int(max_features)
    return pycolmap.FeatureExtractor.create(opts, device=pycolmap.Device.cpu)


def sift_keypoints(image: np.ndarray, max_features: int = 4096) -> np.ndarray:
    """COLMAP's SIFT keypoints of an RGB (or grey) uint8 image: (N, 4) float32 ``x, y`` (pixels,
    COLMAP's convention: the top-left pixel's centre is at 0.5), ``scale`` (pixels) and
    ``orientation`` (radians) — the settings :func:`run_sfm` extracts with."""
    img = np.asarray(image)
    if img.ndim == 3:  # COLMAP's own conversion: ITU-R BT.601 luma
        img = np.rint(img[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32))
        img = np.clip(img, 0, 255).astype(np.uint8)
    import pycolmap

    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 1  # no INFO lines ("Creating SIFT CPU feature extractor")
    try:
        keypoints, _ = _sift_extractor(max_features).extract_from_uint8_array(np.ascontiguousarray(img))
    finally:
        pycolmap.logging.minloglevel = level
    out = np.array([(k.x, k.y, k.compute_scale(), k.compute_orientation()) for k in keypoints],
                   dtype=np.float32)
    return out.reshape(-1, 4)
