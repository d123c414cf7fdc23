"""Pose datasets for torch: decoded frames cached once, PoseNet preprocessing, seeded crops.

* :func:`decoded_frames` — a cached step: images (a split of a table) decoded, resized (shorter
  side ``short_side``, bilinear) and stored as one N×H×W×3 uint8 ``.npy`` (atomically), keyed by
  the images' paths, sizes, modification times and ``short_side``; returns its path. One file per
  split, so a test split may come from another camera than the training split.
* :func:`mean_image` — the mean image (3×H×W, float32, 0..255) of some rows of such a file, cached
  beside it.
* :class:`PoseDataset` — a map-style dataset over such a file.
* :func:`scene_points`, :class:`ScenePoints` — the world points each frame sees (a fixed, seeded
  subsample, from its depth map or the dataset's COLMAP model), cached, for Kendall & Cipolla's
  reprojection loss (:class:`geoloss.losses.ReprojectionLoss`).
"""

from __future__ import annotations

import hashlib
import io
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from geoloss.cache import (
    atomic_write_bytes,
    preallocate,
    remove_stale_temporaries,
    stat_fingerprint,
    step_key,
    temp_prefix,
)
from geoloss.datasets.table import TABLE_COLUMNS, poses_of
from geoloss.errors import DataError, reporting_disk_full
from geoloss.paths import cache_root, make_cache_dir

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["SEVENSCENES_DEPTH_CAMERA", "PoseDataset", "ScenePoints", "decoded_frames",
           "mean_image", "scene_points"]

_FRAMES_CACHE_VERSION = 1
_CROP_STREAM = 1  # offset of the crop generator in the seed sequence
_POINTS_VERSION = 1
_POINT_STREAM = 3  # offset of the scene-point subsample's generator in the seed sequence
#: 7Scenes' Kinect depth camera: (width, height, fx, fy, cx, cy), OpenCV pixel centres (the
#: dataset's published calibration, Shotton et al. 2013); scaled to a depth map of another size
SEVENSCENES_DEPTH_CAMERA = (640, 480, 585.0, 585.0, 320.0, 240.0)


def _resized_size(width: int, height: int, short_side: int) -> tuple[int, int]:
    """(width, height) with the shorter side scaled to ``short_side``, aspect kept (rounded)."""
    if width <= height:
        return short_side, max(1, round(height * short_side / width))
    return max(1, round(width * short_side / height)), short_side


def decoded_frames(images: Iterable[str | Path], short_side: int, cache_dir: str | Path | None = None,
                   progress: bool = False) -> Path:
    """The images decoded and resized to ``short_side`` as one ``.npy`` (see the module
    docstring); built once, then returned as it is. A missing or corrupt image, or images of
    different sizes, is a DataError naming it."""
    images = [str(x) for x in images]
    key = step_key("frames", {"version": _FRAMES_CACHE_VERSION, "short_side": int(short_side),
                              "images": stat_fingerprint(images)})
    path = (Path(cache_dir) if cache_dir is not None else cache_root() / "frames") / f"frames-{key}.npy"
    if not path.is_file():
        _build_frames(images, int(short_side), path, progress)
    return path


def mean_image(frames: str | Path, rows: np.ndarray) -> np.ndarray:
    """Mean (3×H×W float32, 0..255) of the frames ``rows`` of a :func:`decoded_frames` file,
    cached beside it (``mean-<frames key>-<rows hash>.npy``)."""
    frames = Path(frames)
    rows = np.asarray(rows, dtype=np.int64)
    digest = hashlib.sha256(rows.tobytes()).hexdigest()[:12]
    path = frames.with_name(f"mean-{frames.stem.removeprefix('frames-')}-{digest}.npy")
    if path.is_file():
        return np.load(path)
    data = np.load(frames, mmap_mode="r")
    total = np.zeros(data.shape[1:], dtype=np.float64)
    for start in range(0, len(rows), 64):
        total += data[rows[start:start + 64]].sum(axis=0, dtype=np.float64)
    m = (total / len(rows)).transpose(2, 0, 1).astype(np.float32)
    buf = io.BytesIO()
    np.save(buf, m)
    atomic_write_bytes(path, buf.getvalue())
    return m


def _build_frames(images: Sequence[str], short_side: int, final: Path, progress: bool) -> None:
    """Decode, resize and store ``images`` as one N×H×W×3 uint8 ``.npy``, atomically."""
    from PIL import Image
    from tqdm import tqdm

    make_cache_dir(final.parent)
    remove_stale_temporaries(final.parent)
    with reporting_disk_full("the frame cache", final):
        fd, tmp_name = tempfile.mkstemp(prefix=temp_prefix(final.name), dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    out = None
    try:
        size: tuple[int, int] | None = None
        first = ""
        for i, img in enumerate(tqdm(images, desc="decoding frames", disable=not progress,
                                     unit="img")):
            try:
                with Image.open(img) as im:
                    rgb = im.convert("RGB")
            except (OSError, ValueError, SyntaxError) as err:
                msg = " ".join(f"corrupt or unreadable image ({type(err).__name__}: {err})".split())
                raise DataError(msg, path=img) from None
            w, h = _resized_size(*rgb.size, short_side)
            if size is None:
                size, first = (w, h), img
                out = _reserved_memmap(tmp, final, (len(images), h, w, 3))
            elif (w, h) != size:
                raise DataError(f"image is {rgb.size[0]}x{rgb.size[1]}, unlike {first}; all "
                                "images of a split must have the same size", path=img)
            assert out is not None
            out[i] = np.asarray(rgb.resize((w, h), Image.Resampling.BILINEAR))
        assert out is not None
        with reporting_disk_full("the frame cache", final, tmp.stat().st_size):
            out.flush()
            del out
            out = None
            os.replace(tmp, final)
    except BaseException:
        del out
        tmp.unlink(missing_ok=True)
        raise


def _reserved_memmap(tmp: Path, final: Path, shape: tuple[int, ...]) -> np.memmap:
    """``open_memmap(tmp, "w+")`` of uint8 ``shape`` with the whole file's space reserved on
    disk first (:func:`~geoloss.cache.preallocate`): the file is sparse otherwise, and a full
    disk would be a SIGBUS at the first page written. A full disk is a one-line
    :class:`~geoloss.errors.DiskFullError` naming ``final`` and the size."""
    header = 128  # about: the exact size is known once open_memmap has written the header
    needed = int(np.prod(shape)) + header
    with reporting_disk_full("the frame cache", final, needed):
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=shape)
        try:
            fd = os.open(tmp, os.O_RDWR)
            try:
                preallocate(fd, os.fstat(fd).st_size, "the frame cache", final)
            finally:
                os.close(fd)
        except BaseException:
            del out
            raise
    return out


class PoseDataset:
    """Map-style torch dataset with PoseNet preprocessing; item ``i`` is ``(image, p, q)``.

    * ``image``: float32 tensor 3×crop×crop, ``(x - mean) * scale`` with ``x`` in 0..255 RGB
      resized so that its shorter side is ``short_side`` (bilinear), then a random crop when
      ``train`` (offsets drawn per epoch, see :meth:`set_epoch`) or the centre crop otherwise;
    * ``p``: float32 (3,) camera centre in metres; ``q``: float32 (4,) c2w quaternion (w, x, y, z).

    :attr:`points` (:class:`ScenePoints`) gives the dataset's frames' scene points on demand.

    Rows: those of ``table`` whose split is ``split`` (default ``"train"`` if ``train`` else
    ``"test"``; ``"all"`` keeps every row). ``mean``: ``"dataset"`` = the mean image (3×H×W,
    float) of the table's training rows after resizing, cached; an array of shape (3,), (3,1,1)
    or (3,H,W) in 0..255 units; or ``None``.

    The decoded, resized frames of the dataset's rows are one N×H×W×3 uint8 ``.npy``
    (``frames``, the output of the cached step :func:`decoded_frames`; one per split, so splits
    may differ in image size — a test split of another camera), so later runs decode no PNG;
    :meth:`from_table` runs that step (and :func:`mean_image`) and builds the dataset. It is duck-typed
    (``__len__``/``__getitem__``), so that importing this module does not import torch; it works
    with :class:`torch.utils.data.DataLoader`.
    """

    def __init__(
        self,
        table: pd.DataFrame,
        frames: str | Path,
        train: bool,
        crop: int = 224,
        mean_3HW: np.ndarray | None = None,
        seed: int = 0,
        *,
        split: str | None = None,
        scale: float = 1.0,
    ):
        missing = [c for c in TABLE_COLUMNS if c not in table.columns]
        if missing:
            raise ValueError(f"table lacks columns {missing}")
        if len(table) == 0:
            raise ValueError("empty table")
        self.train = bool(train)
        self.crop = int(crop)
        self.seed = int(seed)
        self.scale = float(scale)
        self.split = split or ("train" if self.train else "test")
        splits = table["split"].to_numpy()
        self.rows = (np.arange(len(table)) if self.split == "all"
                     else np.flatnonzero(splits == self.split))
        if not len(self.rows):
            raise ValueError(f"the table has no {self.split!r} rows")
        p, q = poses_of(table)
        self.p_N3 = p[self.rows].astype(np.float32)
        self.q_N4 = q[self.rows].astype(np.float32)
        self.cache_path = Path(frames)
        self._frames: np.ndarray | None = None
        n, self.height, self.width, _ = self._array().shape
        if n != len(self.rows):
            raise ValueError(f"{self.cache_path} holds {n} frames, the {self.split!r} rows are "
                             f"{len(self.rows)}")
        self.short_side = min(self.height, self.width)
        if self.crop > min(self.height, self.width):
            raise ValueError(f"crop {self.crop} exceeds the resized image {self.width}x{self.height}")
        self.mean_3HW = None if mean_3HW is None else self._check_mean(mean_3HW)
        #: the frames' scene points, computed only if a loss asks (the reprojection loss)
        self.points = ScenePoints(table, self.rows, cache_dir=None)
        self.set_epoch(0)

    @classmethod
    def from_table(
        cls,
        table: pd.DataFrame,
        train: bool,
        short_side: int = 256,
        crop: int = 224,
        mean: str | np.ndarray | None = "dataset",
        cache_dir: str | Path | None = None,
        seed: int = 0,
        *,
        split: str | None = None,
        scale: float = 1.0,
        progress: bool = False,
    ) -> PoseDataset:
        """Decode the frames (:func:`decoded_frames`, cached under ``cache_dir``, default
        ``cache_root()/frames``), take the mean image (``mean="dataset"``: :func:`mean_image` of
        the training rows; an array of shape (3,), (3,1,1) or (3,H,W) in 0..255 units; or
        ``None``) and build the dataset."""
        if len(table) == 0:
            raise ValueError("empty table")
        chosen = split or ("train" if train else "test")
        splits = table["split"].to_numpy()
        rows = np.arange(len(table)) if chosen == "all" else np.flatnonzero(splits == chosen)
        if not len(rows):
            raise ValueError(f"the table has no {chosen!r} rows")
        # one frame file per split: the splits of a dataset may come from different cameras
        images = table["image"].to_numpy()
        frames = decoded_frames(images[rows], short_side, cache_dir, progress)
        if isinstance(mean, str):
            if mean != "dataset":
                raise ValueError(f"mean must be 'dataset', an array or None, got {mean!r}")
            train_rows = np.flatnonzero(splits == "train")
            if not len(train_rows):
                raise ValueError("mean='dataset' needs training rows in the table")
            train_frames = frames if chosen == "train" else \
                decoded_frames(images[train_rows], short_side, cache_dir, progress)
            mean = mean_image(train_frames, np.arange(len(train_rows)))
            size = np.load(frames, mmap_mode="r").shape[1:3]
            if mean.shape[1:] != size:
                raise DataError(f"the mean image of the training frames is {mean.shape[2]}x{mean.shape[1]} "
                                f"but the {chosen!r} frames are {size[1]}x{size[0]} (resized): a per-pixel "
                                "mean needs one image size in every split; use a per-channel mean "
                                "(EfficientNet-Lite0's)", path=images[rows[0]])
        return cls(table, frames, train, crop, None if mean is None else np.asarray(mean), seed,
                   split=split, scale=scale)

    def _check_mean(self, mean: np.ndarray) -> np.ndarray:
        m = np.asarray(mean, dtype=np.float32)
        if m.shape == (3,):
            m = m.reshape(3, 1, 1)
        if m.shape not in ((3, 1, 1), (3, self.height, self.width)):
            raise ValueError(f"mean must have shape (3,), (3,1,1) or (3,{self.height},"
                             f"{self.width}), got {m.shape}")
        return np.broadcast_to(m, (3, self.height, self.width)).copy()

    def _array(self) -> np.ndarray:
        if self._frames is None:
            self._frames = np.load(self.cache_path, mmap_mode="r")
        return self._frames

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_frames"] = None  # each DataLoader worker maps the file itself
        return state

    def set_epoch(self, epoch: int) -> None:
        """Draw this epoch's crop offsets from ``Generator(SeedSequence([seed, 1, epoch]))``.

        Crops depend only on ``(seed, epoch, index)``, not on the order items are read in.
        """
        self.epoch = int(epoch)
        n = len(self.rows)
        if self.train:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, _CROP_STREAM,
                                                                self.epoch]))
            y0 = rng.integers(0, self.height - self.crop + 1, size=n)
            x0 = rng.integers(0, self.width - self.crop + 1, size=n)
        else:
            y0 = np.full(n, (self.height - self.crop) // 2)
            x0 = np.full(n, (self.width - self.crop) // 2)
        self.offsets_N2 = np.stack([y0, x0], axis=1)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> tuple[Any, Any, Any]:
        import torch

        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i = int(i) % len(self)
        y0, x0 = (int(v) for v in self.offsets_N2[i])
        c = self.crop
        img_HW3 = self._array()[i, y0:y0 + c, x0:x0 + c]
        img_3HW = np.asarray(img_HW3, dtype=np.float32).transpose(2, 0, 1)
        if self.mean_3HW is not None:
            img_3HW = img_3HW - self.mean_3HW[:, y0:y0 + c, x0:x0 + c]
        if self.scale != 1.0:
            img_3HW = img_3HW * np.float32(self.scale)
        return (torch.from_numpy(np.ascontiguousarray(img_3HW, dtype=np.float32)),
                torch.from_numpy(self.p_N3[i].copy()), torch.from_numpy(self.q_N4[i].copy()))


# --- scene points for the reprojection loss --------------------------------------------------------


def _depth_camera(table: pd.DataFrame) -> tuple[float, ...]:
    """``(width, height, fx, fy, cx, cy)`` of the camera the depth maps of ``table`` were taken
    with: a suite scene's ``scene.json`` (its ``camera``), else 7Scenes' Kinect."""
    import json

    root = table.attrs.get("root")
    meta = Path(root) / "scene.json" if root else None
    if meta is not None and meta.is_file():
        try:
            cam = json.loads(meta.read_text())["camera"]
            return tuple(float(cam[k]) for k in ("width", "height", "fx", "fy", "cx", "cy"))
        except (ValueError, KeyError, TypeError) as err:
            raise DataError(f"no camera in scene.json ({type(err).__name__}: {err})",
                            path=meta) from None
    return SEVENSCENES_DEPTH_CAMERA


def _subsample(n_available: int, n_points: int, seed: int, row: int) -> np.ndarray:
    """``min(n_points, n_available)`` distinct indices of ``range(n_available)``, drawn from
    ``SeedSequence([seed, 3, row])``: fixed for a frame whatever else is cached."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _POINT_STREAM, int(row)]))
    return np.sort(rng.choice(n_available, size=min(n_points, n_available), replace=False))


def _depth_points(depth_path: str, p: np.ndarray, q: np.ndarray, camera: tuple[float, ...],
                  n_points: int, seed: int, row: int) -> np.ndarray:
    """World points (≤ n_points × 3) back-projected from a seeded sample of the valid pixels of a
    depth map: ``X = R(q) X_c + p`` with ``X_c = d·((u − cx)/fx, (v − cy)/fy, 1)``."""
    from geoloss.datasets.sevenscenes import read_depth
    from geoloss.geometry import quat_to_matrix

    depth_HW = read_depth(depth_path)
    height, width = depth_HW.shape
    w0, h0, fx, fy, cx, cy = camera
    # the camera's intrinsics at this map's size (pixel centres scale about -0.5)
    sx, sy = width / w0, height / h0
    fx, fy, cx, cy = fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5
    flat = depth_HW.reshape(-1)
    valid = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    chosen = valid[_subsample(len(valid), n_points, seed, row)]
    v, u = np.divmod(chosen, width)
    d = flat[chosen].astype(np.float64)
    X_c = np.stack([(u - cx) / fx * d, (v - cy) / fy * d, d], axis=-1)
    return X_c @ quat_to_matrix(q).T + p


def _colmap_points(table: pd.DataFrame, rows: np.ndarray, n_points: int,
                   seed: int) -> dict[int, np.ndarray]:
    """Per table row, a seeded sample of the 3D points of the table's COLMAP model that the
    image observes (its 2D features with a triangulated point)."""
    from geoloss.datasets.colmap import _load_reconstruction

    model = Path(table.attrs["root"])
    rec = _load_reconstruction(model)
    by_name = {img.name: img for img in rec.images.values()}
    out: dict[int, np.ndarray] = {}
    for row in rows:
        parts = Path(table["image"].iloc[row]).parts
        # the model names an image by its path under the image root: the longest matching tail
        image = next((by_name[n] for k in range(len(parts), 0, -1)
                      if (n := "/".join(parts[-k:])) in by_name), None)
        if image is None:
            raise DataError(f"the COLMAP model {model} has no image of this name",
                            path=table["image"].iloc[row])
        ids = np.array(sorted({int(pt.point3D_id) for pt in image.points2D if pt.has_point3D()}),
                       dtype=np.int64)
        chosen = ids[_subsample(len(ids), n_points, seed, int(row))]
        out[int(row)] = np.array([rec.points3D[int(i)].xyz for i in chosen],
                                 dtype=np.float64).reshape(-1, 3)
    return out


def scene_points(table: pd.DataFrame, rows: Sequence[int] | np.ndarray, n_points: int = 128,
                 seed: int = 0, cache_dir: str | Path | None = None) -> Path:
    """The world points frames ``rows`` of ``table`` see, cached as one ``.npz``: ``X_RM3``
    (float32, metres, world coordinates) and ``valid_RM`` (bool), row ``r`` for ``rows[r]``,
    ``M = n_points``.

    Each frame's points are a fixed sample (:func:`_subsample`: seeded by ``seed`` and the table
    row, without replacement) of ``n_points`` of what it sees: pixels with a valid depth in its
    depth map back-projected through the depth camera's intrinsics (a suite scene's
    ``scene.json``, else 7Scenes' Kinect, scaled to the map's size) at the frame's labelled pose;
    for a frame without a depth map in a COLMAP dataset, the model's 3D points its features
    observe. Fewer available points leave the rest of its row invalid. A frame with neither is a
    one-line :class:`~geoloss.errors.DataError` naming it. Keyed by the depth files' (or the
    model's) fingerprints, the rows' poses, the camera, ``n_points`` and ``seed``; written
    atomically under ``cache_dir`` (default ``cache_root()/points``).
    """
    from geoloss.datasets.table import POSE_COLUMNS

    if int(n_points) < 1:
        raise ValueError(f"n_points must be at least 1, got {n_points}")
    rows = np.asarray(rows, dtype=np.int64)
    depths = [table["depth"].iloc[r] for r in rows]
    colmap = table.attrs.get("layout") == "colmap" and table.attrs.get("root")
    missing = next((r for r, d in zip(rows, depths, strict=True) if not d), None)
    if missing is not None and not colmap:
        raise DataError("the reprojection loss needs scene points: a depth map (*.depth.png) "
                        "for every training frame or a COLMAP model of the dataset; this frame "
                        "has no depth map", path=table["image"].iloc[missing])
    camera = _depth_camera(table) if any(depths) else None
    poses = np.ascontiguousarray(table[list(POSE_COLUMNS)].to_numpy(np.float64)[rows])
    sources: list[Any] = stat_fingerprint([d for d in depths if d])
    if missing is not None:
        model = Path(str(colmap))
        sources.append(stat_fingerprint(sorted(f for f in model.iterdir() if f.is_file())))
    key = step_key("points", {"version": _POINTS_VERSION, "n_points": int(n_points),
                              "seed": int(seed), "rows": hashlib.sha256(rows.tobytes()).hexdigest(),
                              "poses": hashlib.sha256(poses.tobytes()).hexdigest(),
                              "camera": camera, "sources": sources})
    path = (Path(cache_dir) if cache_dir is not None else cache_root() / "points") / \
        f"points-{key}.npz"
    if path.is_file():
        return path
    X_RM3 = np.zeros((len(rows), int(n_points), 3), np.float32)
    valid_RM = np.zeros((len(rows), int(n_points)), bool)
    from_model = _colmap_points(table, rows[[not d for d in depths]], int(n_points), seed) \
        if missing is not None else {}
    for r, (row, d) in enumerate(zip(rows, depths, strict=True)):
        X = (_depth_points(d, poses[r, :3], poses[r, 3:], camera, int(n_points), seed, int(row))
             if d else from_model[int(row)])
        X_RM3[r, :len(X)] = X
        valid_RM[r, :len(X)] = True
    if not valid_RM.any():
        raise DataError("the reprojection loss needs scene points, and no training frame has "
                        "a valid depth or an observed 3D point",
                        path=table.attrs.get("root") or table["image"].iloc[rows[0]])
    buf = io.BytesIO()
    np.savez(buf, X_RM3=X_RM3, valid_RM=valid_RM)
    make_cache_dir(path.parent)
    atomic_write_bytes(path, buf.getvalue(), what="the scene-point cache")
    return path


class ScenePoints:
    """The scene points of some frames of a table, loaded on first use: ``arrays(n_points)`` →
    ``(X_RM3, valid_RM)`` for ``rows`` (:func:`scene_points`), and :meth:`of` for table rows.

    Building it reads nothing; the points are computed (and cached) only when a loss asks."""

    def __init__(self, table: pd.DataFrame, rows: Sequence[int] | np.ndarray, seed: int = 0,
                 cache_dir: str | Path | None = None) -> None:
        self.table = table
        self.rows = np.unique(np.asarray(rows, dtype=np.int64))
        self.seed = int(seed)
        self.cache_dir = cache_dir
        self._arrays: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def arrays(self, n_points: int) -> tuple[np.ndarray, np.ndarray]:
        """``(X_RM3, valid_RM)`` of :attr:`rows` with ``n_points`` points each."""
        if n_points not in self._arrays:
            with np.load(scene_points(self.table, self.rows, n_points, self.seed,
                                      self.cache_dir)) as f:
                self._arrays[n_points] = (f["X_RM3"], f["valid_RM"])
        return self._arrays[n_points]

    def of(self, table_rows: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
        """``(X_BM3, valid_BM)`` of the table rows ``table_rows`` (each one of :attr:`rows`)."""
        X_RM3, valid_RM = self.arrays(n_points)
        at = np.searchsorted(self.rows, np.asarray(table_rows, dtype=np.int64))
        return X_RM3[at], valid_RM[at]
