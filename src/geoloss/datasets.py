"""Camera-pose datasets: 7Scenes, Cambridge Landmarks and COLMAP models as one table.

Every reader returns the same :class:`pandas.DataFrame` (:data:`TABLE_COLUMNS`), one row per
image:

* ``image``: absolute path (str); ``sequence``: e.g. ``"seq-01"``; ``split``: ``"train"``/``"test"``;
* ``px, py, pz``: camera centre ``p`` in world coordinates (metres);
* ``qw, qx, qy, qz``: camera-to-world unit quaternion ``q`` (OpenCV camera axes, ``w >= 0``),
  the convention of :mod:`geoloss.geometry`;
* ``depth``: path of the depth image (str) or ``None``.

Readers check the data on load and raise :class:`~geoloss.errors.DataError` naming the file (and
the line, for text formats): missing images, unreadable/corrupt images (PNG header always, full
decoding with ``decode=True``), pose files of the wrong shape, NaN/inf, non-orthonormal
rotations, empty splits, a split naming a missing sequence folder, images of different sizes.

:class:`PoseDataset` is a map-style torch dataset (PoseNet preprocessing) backed by an on-disk
cache of decoded, resized frames; :func:`fetch` downloads and safely extracts official archives.
Nothing is downloaded unless :func:`fetch` is called. Heavy imports (pandas, torch, pycolmap)
happen inside the functions that need them.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import os
import re
import shutil
import stat
import tempfile
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from geoloss import geometry
from geoloss.cache import atomic_write_bytes, step_key
from geoloss.errors import DataError
from geoloss.paths import cache_root, data_root

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "CAMBRIDGE_SCENES",
    "POSE_COLUMNS",
    "SEVEN_SCENES",
    "SEVEN_SCENES_URL",
    "TABLE_COLUMNS",
    "PoseDataset",
    "add_subcommand",
    "detect_layout",
    "discover",
    "fetch",
    "poses_of",
    "read_7scenes",
    "read_7scenes_pose",
    "read_cambridge",
    "read_colmap",
    "read_dataset",
    "read_depth",
    "safe_extract",
    "summarize",
    "table_from_poses",
    "write_7scenes_frame",
    "write_7scenes_splits",
    "write_cambridge",
]

#: pose columns of the table: camera centre (m) and camera-to-world quaternion (w, x, y, z)
POSE_COLUMNS: tuple[str, ...] = ("px", "py", "pz", "qw", "qx", "qy", "qz")
#: every column of the table, in order
TABLE_COLUMNS: tuple[str, ...] = ("image", "sequence", "split", *POSE_COLUMNS, "depth")
SPLITS = ("train", "test")

#: the seven 7Scenes scenes (Shotton et al. 2013)
SEVEN_SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")
#: official per-scene archive of 7Scenes (several GB in total)
SEVEN_SCENES_URL = (
    "http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/{scene}.zip"
)
#: Cambridge Landmarks scenes (Kendall et al. 2015); their download links are not stable
CAMBRIDGE_SCENES = ("KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch", "GreatCourt",
                    "Street")
#: SHA-256 of official archives, where known (none is recorded yet: pass ``sha256=`` to check)
KNOWN_SHA256: dict[tuple[str, str], str] = {}

#: 7Scenes depth PNGs: uint16 millimetres; these values mark "no depth"
DEPTH_INVALID = (0, 65535)
#: largest accepted deviation of a Cambridge/COLMAP quaternion's norm from 1
QUAT_NORM_TOL = 1e-2

_CAMBRIDGE_HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
_SPLIT_FILES_7SCENES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
_SPLIT_FILES_CAMBRIDGE = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
_FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.png|pose\.txt|depth\.png)$")
_SEQ_LINE_RE = re.compile(r"^(?:sequence|seq-?)(\d+)$", re.IGNORECASE)
_SAFE_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_FRAMES_CACHE_VERSION = 1
_CROP_STREAM = 1  # offset of the crop generator in the seed sequence


# --- the table -----------------------------------------------------------------------------------


def table_from_poses(
    images: Sequence[str | Path],
    p: np.ndarray,
    q: np.ndarray,
    sequence: str | Sequence[str] = "",
    split: str | Sequence[str] = "train",
    depth: Sequence[str | Path | None] | None = None,
) -> pd.DataFrame:
    """Build the table from image paths and poses ``p`` (N×3, metres) and ``q`` (N×4, c2w wxyz).

    ``q`` is normalised to unit length with ``w >= 0``; image paths are made absolute.
    """
    import pandas as pd

    n = len(images)
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    if len(p) != n or len(q) != n:
        raise ValueError(f"{n} images but {len(p)} positions and {len(q)} quaternions")
    q = geometry.canonical_quat(q) if n else q
    seqs = [sequence] * n if isinstance(sequence, str) else [str(s) for s in sequence]
    splits = [split] * n if isinstance(split, str) else [str(s) for s in split]
    depths = [None] * n if depth is None else [None if d is None else os.path.abspath(d)
                                               for d in depth]
    if not len(seqs) == len(splits) == len(depths) == n:
        raise ValueError("sequence, split and depth must have one entry per image")
    bad = sorted(set(splits) - set(SPLITS))
    if bad:
        raise ValueError(f"split must be 'train' or 'test', got {bad}")
    data: dict[str, Any] = {
        "image": [os.path.abspath(x) for x in images],
        "sequence": seqs,
        "split": splits,
    }
    for j, col in enumerate(POSE_COLUMNS[:3]):
        data[col] = p[:, j]
    for j, col in enumerate(POSE_COLUMNS[3:]):
        data[col] = q[:, j]
    data["depth"] = pd.Series(depths, dtype=object)
    return pd.DataFrame(data, columns=list(TABLE_COLUMNS))


def poses_of(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """``(p, q)`` of a table: positions N×3 (metres) and camera-to-world quaternions N×4 (wxyz)."""
    p = table[list(POSE_COLUMNS[:3])].to_numpy(dtype=float)
    q = table[list(POSE_COLUMNS[3:])].to_numpy(dtype=float)
    return p, q


def summarize(table: pd.DataFrame) -> dict[str, Any]:
    """Summary of a table, as in the thesis' dataset-size table.

    ``extent_m`` = ``max - min`` of the camera centres per axis (x, y, z) in metres; also
    ``n_frames``, ``n_train``, ``n_test``, ``n_sequences`` and, where the reader recorded them,
    ``layout`` and ``image_size`` (width, height in pixels).
    """
    p, _ = poses_of(table)
    extent = (p.max(0) - p.min(0)) if len(p) else np.zeros(3)
    out: dict[str, Any] = {
        "n_frames": int(len(table)),
        "n_train": int((table["split"] == "train").sum()),
        "n_test": int((table["split"] == "test").sum()),
        "n_sequences": int(table["sequence"].nunique()),
        "extent_m": tuple(float(e) for e in extent),
    }
    for key in ("layout", "image_size"):
        if key in table.attrs:
            out[key] = table.attrs[key]
    return out


# --- shared validation -----------------------------------------------------------------------------


def _check_image(path: Path, decode: bool, where: Path | None = None,
                 line: int | None = None) -> tuple[int, int]:
    """(width, height) of an image; DataError naming it if missing, unreadable or corrupt.

    Reads the header only, unless ``decode`` (a full decode, slow). ``where``/``line`` name the
    text file that referred to the image, when there is one.
    """
    from PIL import Image

    if not path.is_file():
        if where is not None:
            raise DataError(f"image {path} does not exist", path=where, line=line)
        raise DataError("image does not exist", path=path)
    try:
        with Image.open(path) as im:
            size = im.size
            if decode:
                im.load()
    except (OSError, ValueError, SyntaxError) as err:
        msg = f"corrupt or unreadable image ({type(err).__name__}: {err})"
        raise DataError(" ".join(msg.split()), path=path) from None
    return size


def _check_sizes(images: Sequence[Path], sizes: Sequence[tuple[int, int]]) -> tuple[int, int]:
    """The common (width, height); DataError naming the first image whose size differs."""
    for img, size in zip(images, sizes, strict=True):
        if size != sizes[0]:
            raise DataError(
                f"image is {size[0]}x{size[1]} but {images[0]} is {sizes[0][0]}x{sizes[0][1]}"
                " (all images of a scene must have the same size)",
                path=img,
            )
    return sizes[0]


def _validate_images(images: Sequence[Path], decode: bool,
                     refs: Sequence[tuple[Path, int]] | None = None) -> tuple[int, int] | None:
    if not images:
        return None
    sizes = [_check_image(img, decode, *(refs[i] if refs else (None, None)))
             for i, img in enumerate(images)]
    return _check_sizes(images, sizes)


def _parse_floats(tokens: Sequence[str], path: Path, line: int) -> np.ndarray:
    try:
        values = np.array([float(t) for t in tokens])
    except ValueError:
        raise DataError(f"not a number in {' '.join(tokens)!r}", path=path, line=line) from None
    if not np.all(np.isfinite(values)):
        raise DataError("NaN or inf in pose", path=path, line=line)
    return values


# --- 7Scenes -----------------------------------------------------------------------------------------


def _seq_folder(sequence: int) -> str:
    return f"seq-{int(sequence):02d}"


def read_7scenes_pose(path: str | Path) -> np.ndarray:
    """The 4×4 camera-to-world matrix of a ``frame-XXXXXX.pose.txt`` (whitespace text)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise DataError(f"cannot read pose file ({err.strerror})", path=path) from None
    rows: list[tuple[int, np.ndarray]] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) != 4:
            raise DataError(f"expected 4 numbers per row of a 4x4 pose, got {len(tokens)}",
                            path=path, line=n)
        if len(rows) == 4:
            raise DataError("expected a 4x4 pose, got more than 4 rows", path=path, line=n)
        rows.append((n, _parse_floats(tokens, path, n)))
    if len(rows) != 4:
        raise DataError(f"expected a 4x4 pose, got {len(rows)} rows", path=path,
                        line=rows[-1][0] if rows else 1)
    T = np.stack([r for _, r in rows])
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise DataError(f"last row of the pose is {T[3].tolist()}, not [0 0 0 1]", path=path,
                        line=rows[3][0])
    try:
        geometry.matrix_to_quat(T[:3, :3], check=True)
    except ValueError as err:
        raise DataError(f"rows 1-3: {err}", path=path, line=rows[0][0]) from None
    return T


def read_depth(path: str | Path) -> np.ndarray:
    """Depth in metres (float32 H×W) of a 7Scenes-style uint16 millimetre PNG; invalid → NaN.

    ``0`` and ``65535`` (:data:`DEPTH_INVALID`) mark pixels without depth.
    """
    from PIL import Image

    path = Path(path)
    try:
        with Image.open(path) as im:
            mm = np.asarray(im).astype(np.float32)
    except (OSError, ValueError, SyntaxError) as err:
        raise DataError(f"corrupt or unreadable depth image ({err})", path=path) from None
    mm[np.isin(mm, DEPTH_INVALID)] = np.nan
    return mm / 1000.0


def _read_7scenes_split(path: Path) -> list[tuple[str, int]]:
    """[(folder name, line)] of a ``TrainSplit.txt``/``TestSplit.txt``."""
    if not path.is_file():
        raise DataError("split file does not exist", path=path)
    out: list[tuple[str, int]] = []
    for n, raw in enumerate(path.read_text().splitlines(), start=1):
        s = raw.strip()
        if not s:
            continue
        m = _SEQ_LINE_RE.match(s)
        if not m:
            raise DataError(f"expected a line like 'sequence1', got {s!r}", path=path, line=n)
        out.append((_seq_folder(int(m.group(1))), n))
    if not out:
        raise DataError("split is empty (it names no sequence)", path=path)
    return out


def read_7scenes(root: str | Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """Read a scene in the 7Scenes layout (also the layout of the synthetic scenes).

    ``root/TrainSplit.txt`` and ``root/TestSplit.txt`` list ``sequenceN`` → folder ``seq-0N``
    holding ``frame-XXXXXX.color.png``, ``.pose.txt`` (4×4 camera-to-world, OpenCV axes) and
    optionally ``.depth.png`` (uint16 mm). ``validate`` opens every image header (missing, corrupt,
    mixed sizes); ``decode`` fully decodes them (slow).
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError("scene folder does not exist", path=root)
    images: list[Path] = []
    depths: list[str | None] = []
    ps: list[np.ndarray] = []
    qs: list[np.ndarray] = []
    seqs: list[str] = []
    splits: list[str] = []
    seen: dict[str, str] = {}
    for split, name in _SPLIT_FILES_7SCENES.items():
        split_path = root / name
        for folder, line in _read_7scenes_split(split_path):
            if folder in seen:
                raise DataError(f"sequence {folder} is already listed in {seen[folder]}",
                                path=split_path, line=line)
            seen[folder] = name
            seq_dir = root / folder
            if not seq_dir.is_dir():
                raise DataError(f"sequence folder {seq_dir} does not exist", path=split_path,
                                line=line)
            frames: dict[int, set[str]] = {}
            for f in seq_dir.iterdir():
                m = _FRAME_RE.match(f.name)
                if m:
                    frames.setdefault(int(m.group(1)), set()).add(m.group(2))
            if not frames:
                raise DataError(f"sequence folder {seq_dir} has no frames", path=split_path,
                                line=line)
            for idx in sorted(frames):
                stem = seq_dir / f"frame-{idx:06d}"
                color = Path(f"{stem}.color.png")
                pose = Path(f"{stem}.pose.txt")
                if "color.png" not in frames[idx]:
                    raise DataError("image does not exist", path=color)
                if "pose.txt" not in frames[idx]:
                    raise DataError("pose file does not exist", path=pose)
                p, q = geometry.from_7scenes(read_7scenes_pose(pose))
                images.append(color)
                ps.append(p)
                qs.append(q)
                seqs.append(folder)
                splits.append(split)
                depths.append(f"{stem}.depth.png" if "depth.png" in frames[idx] else None)
    size = None
    if validate:
        size = _validate_images(images, decode)
        for d in depths:
            if d is not None:
                _check_image(Path(d), decode)
    table = table_from_poses(images, np.array(ps), np.array(qs), seqs, splits, depths)
    table.attrs.update(layout="7scenes", root=str(root.absolute()))
    if size is not None:
        table.attrs["image_size"] = size
    return table


def _png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    # zlib level 1: ~4x faster than the default 6 for ~10 % larger files (rendering writes many)
    Image.fromarray(array).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def write_7scenes_frame(
    root: str | Path,
    sequence: int,
    index: int,
    rgb: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    depth_m: np.ndarray | None = None,
) -> Path:
    """Write one frame of a 7Scenes-layout scene; returns the ``.color.png`` path.

    Files: ``root/seq-{sequence:02d}/frame-{index:06d}.color.png`` (``rgb``: H×W×3 uint8),
    ``.pose.txt`` (4×4 camera-to-world of ``p`` in metres and ``q`` = c2w wxyz) and, with
    ``depth_m`` (H×W metres), ``.depth.png`` as uint16 millimetres ``round(1000 d)``, 65535 where
    the depth is NaN/inf, not positive or beyond 65.534 m. Every file is written atomically.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an H×W×3 uint8 array, got {rgb.shape} {rgb.dtype}")
    if int(sequence) < 0 or int(index) < 0:
        raise ValueError("sequence and index must be non-negative")
    stem = Path(root) / _seq_folder(sequence) / f"frame-{int(index):06d}"
    T = geometry.to_7scenes(np.asarray(p, dtype=float), np.asarray(q, dtype=float))
    text = "".join(" ".join(f"{v:.9e}" for v in row) + "\n" for row in T)
    if depth_m is not None:
        d = np.asarray(depth_m, dtype=float)
        if d.shape != rgb.shape[:2]:
            raise ValueError(f"depth {d.shape} and rgb {rgb.shape[:2]} differ in size")
        with np.errstate(invalid="ignore"):
            mm = np.round(np.nan_to_num(d, nan=-1.0, posinf=-1.0, neginf=-1.0) * 1000.0)
        mm[(mm <= 0) | (mm >= 65535)] = 65535
        atomic_write_bytes(f"{stem}.depth.png", _png_bytes(mm.astype(np.uint16)))
    atomic_write_bytes(f"{stem}.pose.txt", text.encode())
    return atomic_write_bytes(f"{stem}.color.png", _png_bytes(rgb))


def write_7scenes_splits(root: str | Path, train: list[int], test: list[int]) -> None:
    """Write ``root/TrainSplit.txt`` and ``TestSplit.txt`` (lines ``sequenceN``), atomically.

    Both lists must be non-empty and disjoint (the reader rejects anything else).
    """
    train, test = [int(s) for s in train], [int(s) for s in test]
    if not train or not test:
        raise ValueError("both splits need at least one sequence")
    if set(train) & set(test):
        raise ValueError(f"sequences in both splits: {sorted(set(train) & set(test))}")
    for split, seqs in (("train", train), ("test", test)):
        text = "".join(f"sequence{s}\n" for s in seqs)
        atomic_write_bytes(Path(root) / _SPLIT_FILES_7SCENES[split], text.encode())


# --- Cambridge Landmarks ---------------------------------------------------------------------------


def read_cambridge(root: str | Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """Read a Cambridge Landmarks scene: ``dataset_train.txt`` and ``dataset_test.txt``.

    After 3 header lines each line is ``ImageFile X Y Z W P Q R``: the camera centre (m) and the
    *world-to-camera* quaternion, converted with :func:`geoloss.geometry.from_cambridge`. The
    sequence is the image path's first component (``seq1/frame00001.png`` → ``seq1``).
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError("scene folder does not exist", path=root)
    images: list[Path] = []
    refs: list[tuple[Path, int]] = []
    ps: list[np.ndarray] = []
    qs: list[np.ndarray] = []
    seqs: list[str] = []
    splits: list[str] = []
    for split, name in _SPLIT_FILES_CAMBRIDGE.items():
        path = root / name
        if not path.is_file():
            raise DataError("split file does not exist", path=path)
        count = 0
        for n, raw in enumerate(path.read_text().splitlines(), start=1):
            tokens = raw.split()
            if n <= 3 or not tokens:
                continue
            if len(tokens) != 8:
                raise DataError(f"expected 'ImageFile X Y Z W P Q R' (8 fields), got {len(tokens)}",
                                path=path, line=n)
            values = _parse_floats(tokens[1:], path, n)
            norm = float(np.linalg.norm(values[3:]))
            if abs(norm - 1.0) > QUAT_NORM_TOL:
                raise DataError(f"quaternion W P Q R has norm {norm:.4g}, not a rotation",
                                path=path, line=n)
            p, q = geometry.from_cambridge(values[:3], values[3:])
            rel = Path(tokens[0])
            images.append(root / rel)
            refs.append((path, n))
            ps.append(p)
            qs.append(q)
            seqs.append(rel.parts[0] if len(rel.parts) > 1 else "")
            splits.append(split)
            count += 1
        if not count:
            raise DataError("split is empty (no image lines after the 3 header lines)", path=path)
    size = _validate_images(images, decode, refs) if validate else None
    if not validate:
        for img, (path, n) in zip(images, refs, strict=True):
            if not img.is_file():
                raise DataError(f"image {img} does not exist", path=path, line=n)
    table = table_from_poses(images, np.array(ps), np.array(qs), seqs, splits)
    table.attrs.update(layout="cambridge", root=str(root.absolute()))
    if size is not None:
        table.attrs["image_size"] = size
    return table


def write_cambridge(root: str | Path, table: pd.DataFrame) -> Path:
    """Write ``table`` as a Cambridge Landmarks scene at ``root``; returns ``root``.

    Images under ``root`` are referenced by their relative path; others are copied to
    ``root/<sequence>/<file name>`` (``root/images/`` without a sequence). Both splits must have
    rows. Files are written atomically.
    """
    root = Path(root)
    root_abs = root.absolute()
    lines: dict[str, list[str]] = {s: [] for s in SPLITS}
    p, q = poses_of(table)
    xyz, wpqr = geometry.to_cambridge(p, q) if len(table) else (p, q)
    used: dict[str, str] = {}
    for i, row in enumerate(table.itertuples(index=False)):
        src = Path(row.image).absolute()
        if src.is_relative_to(root_abs):
            rel = src.relative_to(root_abs).as_posix()
        else:
            rel = f"{row.sequence or 'images'}/{src.name}"
            if used.get(rel, str(src)) != str(src):
                raise DataError(f"two images would be copied to {rel}", path=src)
            atomic_write_bytes(root / rel, src.read_bytes())
        used[rel] = str(src)
        if any(c.isspace() for c in rel):
            raise DataError("image path contains whitespace, which the format cannot hold",
                            path=src)
        nums = " ".join(f"{v:.10g}" for v in (*xyz[i], *wpqr[i]))
        lines[row.split].append(f"{rel} {nums}\n")
    for split in SPLITS:
        if not lines[split]:
            raise ValueError(f"the table has no {split} rows")
    for split, name in _SPLIT_FILES_CAMBRIDGE.items():
        atomic_write_bytes(root / name, (_CAMBRIDGE_HEADER + "".join(lines[split])).encode())
    return root


# --- COLMAP ------------------------------------------------------------------------------------------


def _is_colmap_model(path: Path) -> bool:
    return any((path / f"cameras.{ext}").is_file() and (path / f"images.{ext}").is_file()
               for ext in ("bin", "txt"))


def _load_reconstruction(model_dir: Path) -> Any:
    import pycolmap

    try:
        return pycolmap.Reconstruction(str(model_dir))
    except Exception as err:  # pycolmap raises its own (RuntimeError/ValueError) types
        msg = " ".join(str(err).split())[:300]
        raise DataError(f"cannot read COLMAP model ({msg})", path=model_dir) from None


def read_colmap(
    model_dir: str | Path,
    image_root: str | Path,
    split: str | Mapping[str, str] | Callable[[str], str] = "train",
    validate: bool = True,
    decode: bool = False,
) -> pd.DataFrame:
    """Read a COLMAP model (binary or text) with pycolmap into the table.

    COLMAP stores world-to-camera ``X_c = R_w2c X + t`` (OpenCV axes); poses are converted with
    :func:`geoloss.geometry.from_colmap`. Only registered images are kept (the number left out is
    ``table.attrs["n_unregistered"]``). ``model_dir`` may also be a folder of models
    (``sparse/0``, ``sparse/1``, ...): the one with most registered images is read. ``split`` is
    one split for all images, a mapping image name → split, or a function of the name. The
    sequence is the image name's first path component ("" for a flat folder).
    """
    model_dir, image_root = Path(model_dir), Path(image_root)
    if not model_dir.is_dir():
        raise DataError("COLMAP model folder does not exist", path=model_dir)
    if not _is_colmap_model(model_dir):
        subs = sorted(d for d in model_dir.iterdir() if d.is_dir() and _is_colmap_model(d))
        if not subs:
            raise DataError("no COLMAP model (cameras/images .bin or .txt) here", path=model_dir)
        recs = [(d, _load_reconstruction(d)) for d in subs]
        model_dir, rec = max(recs, key=lambda dr: dr[1].num_reg_images())
    else:
        rec = _load_reconstruction(model_dir)
    names: list[str] = []
    ps: list[np.ndarray] = []
    qs: list[np.ndarray] = []
    n_unreg = 0
    for image_id in sorted(rec.images):
        image = rec.images[image_id]
        if not image.has_pose:
            n_unreg += 1
            continue
        cam_from_world = image.cam_from_world()
        xyzw = np.asarray(cam_from_world.rotation.quat, dtype=float)  # pycolmap: (x, y, z, w)
        qvec = np.r_[xyzw[3], xyzw[:3]]
        tvec = np.asarray(cam_from_world.translation, dtype=float)
        if not (np.all(np.isfinite(qvec)) and np.all(np.isfinite(tvec))):
            raise DataError(f"image {image.name!r} has a NaN or inf pose", path=model_dir)
        if abs(np.linalg.norm(qvec) - 1.0) > QUAT_NORM_TOL:
            raise DataError(f"image {image.name!r}: quaternion is not unit length", path=model_dir)
        p, q = geometry.from_colmap(qvec, tvec)
        names.append(image.name)
        ps.append(p)
        qs.append(q)
    if not names:
        raise DataError("COLMAP model has no registered images", path=model_dir)
    order = np.argsort(names, kind="stable")
    names = [names[i] for i in order]
    if isinstance(split, str):
        splits = [split] * len(names)
    elif isinstance(split, Mapping):
        missing = [nm for nm in names if nm not in split]
        if missing:
            raise DataError(f"split mapping has no entry for image {missing[0]!r}",
                            path=model_dir)
        splits = [split[nm] for nm in names]
    else:
        splits = [split(nm) for nm in names]
    images = [image_root / nm for nm in names]
    seqs = [Path(nm).parts[0] if len(Path(nm).parts) > 1 else "" for nm in names]
    size = None
    if validate:
        size = _validate_images(images, decode)
    else:
        for img in images:
            if not img.is_file():
                raise DataError("image does not exist", path=img)
    table = table_from_poses(images, np.array(ps)[order], np.array(qs)[order], seqs, splits)
    table.attrs.update(layout="colmap", root=str(model_dir.absolute()), n_unregistered=n_unreg)
    if size is not None:
        table.attrs["image_size"] = size
    return table


def _colmap_image_root(path: Path) -> Path:
    for cand in (path / "images", path.parent / "images", path.parent.parent / "images"):
        if cand.is_dir():
            return cand
    return path.parent


# --- layouts -----------------------------------------------------------------------------------------


def detect_layout(path: str | Path) -> str | None:
    """``"7scenes"``, ``"cambridge"``, ``"colmap"`` or ``None`` for a scene folder."""
    path = Path(path)
    if not path.is_dir():
        return None
    if any((path / f).is_file() for f in _SPLIT_FILES_CAMBRIDGE.values()):
        return "cambridge"
    if any((path / f).is_file() for f in _SPLIT_FILES_7SCENES.values()):
        return "7scenes"
    if _is_colmap_model(path) or (
        (path / "sparse").is_dir()
        and (_is_colmap_model(path / "sparse")
             or any(_is_colmap_model(d) for d in (path / "sparse").iterdir() if d.is_dir()))
    ):
        return "colmap"
    return None


def read_dataset(path: str | Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """Read a scene folder of any layout (see :func:`detect_layout`).

    A COLMAP project is either a model folder or a folder with ``sparse/`` (and ``images/``).
    """
    path = Path(path)
    if not path.exists():
        raise DataError("does not exist", path=path)
    layout = detect_layout(path)
    if layout == "7scenes":
        return read_7scenes(path, validate=validate, decode=decode)
    if layout == "cambridge":
        return read_cambridge(path, validate=validate, decode=decode)
    if layout == "colmap":
        model = path if _is_colmap_model(path) else path / "sparse"
        return read_colmap(model, _colmap_image_root(path), validate=validate, decode=decode)
    raise DataError(
        "unrecognised dataset layout (expected TrainSplit.txt/TestSplit.txt, "
        "dataset_train.txt/dataset_test.txt or a COLMAP model)",
        path=path,
    )


def discover(root: str | Path | None = None) -> pd.DataFrame:
    """Scenes under the data root: columns ``dataset, scene, layout, path`` (``<root>/<d>/<s>``)."""
    import pandas as pd

    base = Path(root) if root is not None else data_root()
    rows = []
    skip = cache_root().resolve()  # the step cache may live under the data root
    if base.is_dir():
        for ds in sorted(d for d in base.iterdir()
                         if d.is_dir() and not d.name.startswith(".") and d.resolve() != skip):
            for scene in sorted(s for s in ds.iterdir()
                                if s.is_dir() and not s.name.startswith(".")):
                layout = detect_layout(scene)
                if layout is not None:
                    rows.append({"dataset": ds.name, "scene": scene.name, "layout": layout,
                                 "path": str(scene)})
    return pd.DataFrame(rows, columns=["dataset", "scene", "layout", "path"])


# --- torch dataset -------------------------------------------------------------------------------------


def _resized_size(width: int, height: int, short_side: int) -> tuple[int, int]:
    """(width, height) with the shorter side scaled to ``short_side``, aspect kept (rounded)."""
    if width <= height:
        return short_side, max(1, round(height * short_side / width))
    return max(1, round(width * short_side / height)), short_side


def _frames_key(images: Sequence[str], short_side: int) -> str:
    stats = []
    for img in images:
        try:
            st = os.stat(img)
        except OSError:
            raise DataError("image does not exist", path=img) from None
        stats.append([img, st.st_size, st.st_mtime_ns])
    return step_key("frames", {"version": _FRAMES_CACHE_VERSION, "short_side": short_side,
                               "images": stats})


def _build_frames(images: Sequence[str], short_side: int, final: Path, progress: bool) -> None:
    """Decode, resize and store ``images`` as one N×H×W×3 uint8 ``.npy``, atomically."""
    from PIL import Image
    from tqdm import tqdm

    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=".tmp", dir=final.parent)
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
                out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8,
                                                shape=(len(images), h, w, 3))
            elif (w, h) != size:
                raise DataError(f"image is {rgb.size[0]}x{rgb.size[1]}, unlike {first}; all "
                                "images of a dataset must have the same size", path=img)
            assert out is not None
            out[i] = np.asarray(rgb.resize((w, h), Image.Resampling.BILINEAR))
        assert out is not None
        out.flush()
        del out
        out = None
        os.replace(tmp, final)
    except BaseException:
        del out
        tmp.unlink(missing_ok=True)
        raise


class PoseDataset:
    """Map-style torch dataset with PoseNet preprocessing; item ``i`` is ``(image, p, q)``.

    * ``image``: float32 tensor 3×crop×crop, ``(x - mean) * scale`` with ``x`` in 0..255 RGB
      resized so that its shorter side is ``short_side`` (bilinear), then a random crop when
      ``train`` (offsets drawn per epoch, see :meth:`set_epoch`) or the centre crop otherwise;
    * ``p``: float32 (3,) camera centre in metres; ``q``: float32 (4,) c2w quaternion (w, x, y, z).

    Rows: those of ``table`` whose split is ``split`` (default ``"train"`` if ``train`` else
    ``"test"``; ``"all"`` keeps every row). ``mean``: ``"dataset"`` = the mean image (3×H×W,
    float) of the table's training rows after resizing, cached; an array of shape (3,), (3,1,1)
    or (3,H,W) in 0..255 units; or ``None``.

    Decoded, resized frames of *all* rows of ``table`` are cached in one N×H×W×3 uint8 ``.npy``
    under ``cache_dir`` (default ``cache_root()/frames``), keyed by the image paths, sizes, mtimes
    and ``short_side``, so a train and a test dataset of the same table share it and later runs
    decode no PNG. It is duck-typed (``__len__``/``__getitem__``), so that importing this module
    does not import torch; it works with :class:`torch.utils.data.DataLoader`.
    """

    def __init__(
        self,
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
    ):
        missing = [c for c in TABLE_COLUMNS if c not in table.columns]
        if missing:
            raise ValueError(f"table lacks columns {missing}")
        if len(table) == 0:
            raise ValueError("empty table")
        self.train = bool(train)
        self.short_side = int(short_side)
        self.crop = int(crop)
        self.seed = int(seed)
        self.scale = float(scale)
        self.split = split or ("train" if self.train else "test")
        images = [str(x) for x in table["image"]]
        splits = table["split"].to_numpy()
        self.rows = (np.arange(len(table)) if self.split == "all"
                     else np.flatnonzero(splits == self.split))
        if not len(self.rows):
            raise ValueError(f"the table has no {self.split!r} rows")
        p, q = poses_of(table)
        self.p_N3 = p[self.rows].astype(np.float32)
        self.q_N4 = q[self.rows].astype(np.float32)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else cache_root() / "frames"
        key = _frames_key(images, self.short_side)
        self.cache_path = self.cache_dir / f"frames-{key}.npy"
        if not self.cache_path.is_file():
            _build_frames(images, self.short_side, self.cache_path, progress)
        self._frames: np.ndarray | None = None
        _, self.height, self.width, _ = self._array().shape
        if self.crop > min(self.height, self.width):
            raise ValueError(f"crop {self.crop} exceeds the resized image {self.width}x{self.height}")
        self.mean_3HW = self._mean(mean, np.flatnonzero(splits == "train"), key)
        self.set_epoch(0)

    def _array(self) -> np.ndarray:
        if self._frames is None:
            self._frames = np.load(self.cache_path, mmap_mode="r")
        return self._frames

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_frames"] = None  # each DataLoader worker maps the file itself
        return state

    def _mean(self, mean: str | np.ndarray | None, train_rows: np.ndarray,
              key: str) -> np.ndarray | None:
        if mean is None:
            return None
        if isinstance(mean, str):
            if mean != "dataset":
                raise ValueError(f"mean must be 'dataset', an array or None, got {mean!r}")
            if not len(train_rows):
                raise ValueError("mean='dataset' needs training rows in the table")
            digest = hashlib.sha256(train_rows.astype(np.int64).tobytes()).hexdigest()[:12]
            path = self.cache_dir / f"mean-{key}-{digest}.npy"
            if path.is_file():
                return np.load(path)
            frames = self._array()
            total = np.zeros((self.height, self.width, 3), dtype=np.float64)
            for start in range(0, len(train_rows), 64):
                total += frames[train_rows[start:start + 64]].sum(axis=0, dtype=np.float64)
            m = (total / len(train_rows)).transpose(2, 0, 1).astype(np.float32)
            buf = io.BytesIO()
            np.save(buf, m)
            atomic_write_bytes(path, buf.getvalue())
            return m
        m = np.asarray(mean, dtype=np.float32)
        if m.shape == (3,):
            m = m.reshape(3, 1, 1)
        if m.shape not in ((3, 1, 1), (3, self.height, self.width)):
            raise ValueError(f"mean must have shape (3,), (3,1,1) or (3,{self.height},"
                             f"{self.width}), got {m.shape}")
        return np.broadcast_to(m, (3, self.height, self.width)).copy()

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
        img_HW3 = self._array()[self.rows[i], y0:y0 + c, x0:x0 + c]
        img_3HW = np.asarray(img_HW3, dtype=np.float32).transpose(2, 0, 1)
        if self.mean_3HW is not None:
            img_3HW = img_3HW - self.mean_3HW[:, y0:y0 + c, x0:x0 + c]
        if self.scale != 1.0:
            img_3HW = img_3HW * np.float32(self.scale)
        return (torch.from_numpy(np.ascontiguousarray(img_3HW, dtype=np.float32)),
                torch.from_numpy(self.p_N3[i].copy()), torch.from_numpy(self.q_N4[i].copy()))


# --- fetch -------------------------------------------------------------------------------------------


def _member_is_symlink(info: zipfile.ZipInfo) -> bool:
    return stat.S_ISLNK(info.external_attr >> 16)


def safe_extract(archive: str | Path, dest: str | Path) -> list[Path]:
    """Extract a zip into ``dest`` after checking *every* member (nothing is written otherwise).

    A member whose resolved path is not inside ``dest`` (``../x``, ``/x``, ``C:x``), or a symbolic
    link, raises DataError naming the member. Returns the extracted files.
    """
    archive, dest = Path(archive), Path(dest)
    base = dest.resolve()
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as err:
        raise DataError(f"not a readable zip archive ({err})", path=archive) from None
    with zf:
        infos = zf.infolist()
        for info in infos:
            name = info.filename
            target = (base / name).resolve()
            if (name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or "\\" in name
                    or not target.is_relative_to(base)):
                raise DataError(f"archive member {name!r} would be written outside {dest}",
                                path=archive)
            if _member_is_symlink(info):
                raise DataError(f"archive member {name!r} is a symbolic link", path=archive)
        try:
            zf.extractall(dest)
        except (zipfile.BadZipFile, OSError, EOFError) as err:
            raise DataError(f"cannot extract archive ({err})", path=archive) from None
    return [dest / i.filename for i in infos if not i.is_dir()]


def _extract_nested(folder: Path, depth: int = 3) -> None:
    """Extract zips inside ``folder`` (7Scenes' ``seq-01.zip``) next to themselves, then drop them."""
    for _ in range(depth):
        nested = sorted(folder.rglob("*.zip"))
        if not nested:
            return
        for z in nested:
            safe_extract(z, z.parent)
            z.unlink()


def _download(url: str, dest: Path, progress: bool) -> str:
    """Stream ``url`` into ``dest``; returns the SHA-256 hex digest of the bytes."""
    import urllib.error
    import urllib.request

    from tqdm import tqdm

    h = hashlib.sha256()
    try:
        with urllib.request.urlopen(url, timeout=60) as resp, open(dest, "wb") as fh:
            total = resp.headers.get("Content-Length")
            with tqdm(total=int(total) if total else None, unit="B", unit_scale=True,
                      desc=Path(url).name or "download", disable=not progress) as bar:
                for chunk in iter(lambda: resp.read(1 << 20), b""):
                    fh.write(chunk)
                    h.update(chunk)
                    bar.update(len(chunk))
    except (urllib.error.URLError, OSError, ValueError) as err:
        reason = getattr(err, "reason", None) or err
        raise DataError(f"download failed ({reason})", path=url) from None
    return h.hexdigest()


def _scene_url(dataset: str, scene: str, url: str | None) -> str:
    if url:
        return url
    if dataset == "7scenes":
        if scene not in SEVEN_SCENES:
            raise DataError(f"unknown 7Scenes scene {scene!r} (known: {', '.join(SEVEN_SCENES)}); "
                            "pass --url to fetch another archive")
        return SEVEN_SCENES_URL.format(scene=scene)
    raise DataError(f"no stable download URL is known for Cambridge Landmarks scene {scene!r}: "
                    "download the zip from the University of Cambridge repository and pass "
                    "its link with --url")


def fetch(
    dataset: str,
    scene: str,
    root: str | Path | None = None,
    url: str | None = None,
    sha256: str | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Download and extract a scene archive to ``<root>/<dataset>/<scene>``; returns that folder.

    ``dataset``: ``"7scenes"`` (official Microsoft archive unless ``url``) or ``"cambridge"``
    (needs ``url``). The archive is streamed to a temporary file, checked against ``sha256``
    (or a known digest), checked for members escaping the target (zip slip), extracted with its
    nested zips into a temporary folder and renamed into place; on any error nothing is left.
    An existing scene folder is returned as it is unless ``overwrite``.
    """
    dataset = dataset.lower()
    if dataset not in ("7scenes", "cambridge"):
        raise DataError(f"unknown dataset {dataset!r} (expected 7scenes or cambridge)")
    if not _SAFE_NAME_RE.match(scene) or scene in (".", ".."):
        raise DataError(f"invalid scene name {scene!r}")
    base = (Path(root) if root is not None else data_root()) / dataset
    target = base / scene
    if target.exists() and not overwrite:
        return target
    src = _scene_url(dataset, scene, url)
    expected = (sha256 or KNOWN_SHA256.get((dataset, scene)) or "").lower() or None
    created = not base.exists()
    base.mkdir(parents=True, exist_ok=True)
    fd, tmp_zip_name = tempfile.mkstemp(prefix=f".{scene}.", suffix=".zip.part", dir=base)
    os.close(fd)
    tmp_zip = Path(tmp_zip_name)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{scene}.", suffix=".tmp", dir=base))
    try:
        digest = _download(src, tmp_zip, progress)
        if expected is not None and digest != expected:
            raise DataError(f"SHA-256 mismatch: expected {expected}, got {digest}", path=src)
        safe_extract(tmp_zip, tmp_dir)
        tmp_zip.unlink()
        _extract_nested(tmp_dir)
        entries = [e for e in tmp_dir.iterdir() if e.name != "__MACOSX"]
        content = entries[0] if len(entries) == 1 and entries[0].is_dir() else tmp_dir
        if target.exists():
            shutil.rmtree(target)
        os.replace(content, target)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        tmp_zip.unlink(missing_ok=True)
        if created:
            shutil.rmtree(base, ignore_errors=True)
        raise
    finally:
        tmp_zip.unlink(missing_ok=True)
    shutil.rmtree(tmp_dir, ignore_errors=True)
    return target


# --- command line --------------------------------------------------------------------------------------


def _cmd_fetch(args: argparse.Namespace) -> int:
    out = fetch(args.dataset, args.scene, root=args.root, url=args.url, sha256=args.sha256,
                progress=not args.quiet, overwrite=args.overwrite)
    print(out)
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    root = Path(args.root) if args.root else data_root()
    found = discover(root)
    if found.empty:
        print(f"no datasets under {root}")
    else:
        print(found.to_string(index=False))
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    table = read_dataset(args.path, decode=args.decode)
    s = summarize(table)
    size = s.get("image_size")
    ex, ey, ez = s["extent_m"]
    print(f"{args.path}: {s.get('layout', '?')}, {s['n_frames']} frames "
          f"(train {s['n_train']}, test {s['n_test']}), {s['n_sequences']} sequences"
          + (f", images {size[0]}x{size[1]}" if size else ""))
    print(f"extent (m): x {ex:.3f}  y {ey:.3f}  z {ez:.3f}")
    return 0


def add_subcommand(subparsers: Any) -> None:
    """Add ``geoloss datasets {fetch,list,check}`` to the CLI."""
    parser = subparsers.add_parser("datasets", help="fetch, list and check pose datasets")
    sub = parser.add_subparsers(dest="datasets_command", metavar="ACTION")

    def _help(args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=_help)

    p = sub.add_parser("fetch", help="download and extract a scene (7scenes or cambridge)")
    p.add_argument("dataset", choices=["7scenes", "cambridge"])
    p.add_argument("scene", help="e.g. chess, KingsCollege")
    p.add_argument("--root", default=None, help="data root (default: $GEOLOSS_DATA or data/)")
    p.add_argument("--url", default=None, help="archive URL (overrides the official one)")
    p.add_argument("--sha256", default=None, help="expected SHA-256 of the archive")
    p.add_argument("--overwrite", action="store_true", help="replace an existing scene folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_fetch)

    p = sub.add_parser("list", help="datasets found under the data root")
    p.add_argument("--root", default=None, help="data root (default: $GEOLOSS_DATA or data/)")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("check", help="read a scene folder and print its summary")
    p.add_argument("path", help="scene folder (7Scenes, Cambridge or COLMAP layout)")
    p.add_argument("--decode", action="store_true", help="fully decode every image (slow)")
    p.set_defaults(func=_cmd_check)
