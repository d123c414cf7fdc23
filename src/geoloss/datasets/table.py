"""The pose table every reader returns, and the checks every reader shares.

One row per image (:data:`TABLE_COLUMNS`):

* ``image``: absolute path (str); ``sequence``: e.g. ``"seq-01"``; ``split``: ``"train"``/``"test"``;
* ``px, py, pz``: camera centre ``p`` in world coordinates (metres);
* ``qw, qx, qy, qz``: camera-to-world unit quaternion ``q`` (OpenCV camera axes, ``w >= 0``),
  the convention of :mod:`geoloss.geometry`;
* ``depth``: path of the depth image (str) or ``None``.

:func:`check_image` is the image check of every reader (the file exists, its header reads;
``decode=True`` decodes it); :func:`verify_files` checks that whole files are intact without
decoding them (a truncated PNG or JPEG), for ``geoloss datasets check``.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from geoloss import geometry
from geoloss.errors import DataError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["POSE_COLUMNS", "QUAT_NORM_TOL", "SPLITS", "TABLE_COLUMNS", "check_image", "check_sizes",
           "parse_floats", "poses_of", "read_text", "summarize", "table_from_poses", "validate_images",
           "verify_files"]

#: pose columns of the table: camera centre (m) and camera-to-world quaternion (w, x, y, z)
POSE_COLUMNS: tuple[str, ...] = ("px", "py", "pz", "qw", "qx", "qy", "qz")
#: every column of the table, in order
TABLE_COLUMNS: tuple[str, ...] = ("image", "sequence", "split", *POSE_COLUMNS, "depth")
#: ``novel``: a second test split of test sequences on paths no training sequence went (the suite)
SPLITS = ("train", "test", "novel")
#: largest accepted deviation of a Cambridge/COLMAP quaternion's norm from 1
QUAT_NORM_TOL = 1e-2

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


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
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {bad}")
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
    ``n_frames``, ``n_train``, ``n_test``, ``n_novel``, ``n_sequences`` and, where the reader recorded them,
    ``layout`` and ``image_size`` (width, height in pixels).
    """
    p, _ = poses_of(table)
    extent = (p.max(0) - p.min(0)) if len(p) else np.zeros(3)
    out: dict[str, Any] = {
        "n_frames": int(len(table)),
        "n_train": int((table["split"] == "train").sum()),
        "n_test": int((table["split"] == "test").sum()),
        "n_novel": int((table["split"] == "novel").sum()),
        "n_sequences": int(table["sequence"].nunique()),
        "extent_m": tuple(float(e) for e in extent),
    }
    for key in ("layout", "image_size"):
        if key in table.attrs:
            out[key] = table.attrs[key]
    return out


def verify_files(table: pd.DataFrame) -> int:
    """Check that every image and depth file of ``table`` is whole: a PNG's chunks (lengths and
    CRCs, through ``IEND``), a JPEG's end-of-image marker. Reads every byte but decodes no pixel
    (what ``geoloss datasets check`` runs; a reader only reads the headers). Returns the number
    of files checked; a DataError names the first damaged one."""
    files = [Path(f) for f in table["image"]] + [Path(d) for d in table["depth"] if d]
    for f in files:
        _check_file_intact(f)
    return len(files)


def _check_file_intact(path: Path) -> None:
    """Raise DataError when a PNG's chunk structure (lengths, CRCs, ``IEND``) or a JPEG's end
    marker shows the file is truncated or damaged; other formats are not checked here."""
    data = path.read_bytes()
    if data.startswith(_PNG_SIGNATURE):
        pos = len(_PNG_SIGNATURE)
        while True:
            if pos + 8 > len(data):
                raise DataError(f"truncated PNG ({len(data)} bytes, no IEND chunk)", path=path)
            length, kind = struct.unpack(">I4s", data[pos:pos + 8])
            end = pos + 12 + length
            if end > len(data):
                raise DataError(f"truncated PNG ({len(data)} bytes; chunk {kind!r} needs {end})",
                                path=path)
            crc = struct.unpack(">I", data[end - 4:end])[0]
            if zlib.crc32(data[pos + 4:end - 4]) != crc:
                raise DataError(f"damaged PNG (CRC of chunk {kind!r} at byte {pos} is wrong)", path=path)
            if kind == b"IEND":
                return
            pos = end
    if data.startswith(b"\xff\xd8") and not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise DataError(f"truncated JPEG ({len(data)} bytes, no end-of-image marker)", path=path)


def check_image(path: Path, decode: bool, where: Path | None = None,
                 line: int | None = None) -> tuple[int, int]:
    """(width, height) of an image; DataError naming it if missing, unreadable or corrupt.

    Reads the header only (what every reader does on load), unless ``decode`` (a full decode,
    slow); :func:`verify_files` checks that whole files are intact. ``where``/``line`` name the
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


def check_sizes(images: Sequence[Path], sizes: Sequence[tuple[int, int]],
                splits: Sequence[str] | None = None) -> tuple[int, int]:
    """The (width, height) of the training images (of the first split without them); DataError
    naming the first image whose size is not its split's usual one (the most common). Splits may
    differ: a test split of another camera (a robot's Kinect beside a hand-held training capture)
    is a dataset."""
    from collections import Counter

    groups = ["all"] * len(images) if splits is None else [str(s) for s in splits]
    usual = {g: Counter(sz for sz, gg in zip(sizes, groups, strict=True) if gg == g).most_common(1)[0]
             for g in dict.fromkeys(groups)}
    for img, size, group in zip(images, sizes, groups, strict=True):
        (w, h), n = usual[group]
        if size != (w, h):
            of = "the scene's" if splits is None else f"its split's ({group})"
            raise DataError(f"image is {size[0]}x{size[1]} but {n} of {of} images are {w}x{h} "
                            f"(all images of {'a scene' if splits is None else 'a split'} must have the same size)",
                            path=img)
    return usual["train"][0] if "train" in usual else usual[groups[0]][0]


def validate_images(images: Sequence[Path], decode: bool,
                    refs: Sequence[tuple[Path, int]] | None = None,
                    splits: Sequence[str] | None = None) -> tuple[int, int] | None:
    """Check every image (:func:`check_image`) and their sizes per split (:func:`check_sizes`);
    the training images' (width, height)."""
    if not images:
        return None
    sizes = [check_image(img, decode, *(refs[i] if refs else (None, None)))
             for i, img in enumerate(images)]
    return check_sizes(images, sizes, splits)


def read_text(path: Path, what: str = "file") -> str:
    """The text of a UTF-8 file (a BOM is dropped); DataError naming ``path`` (and the line of the
    first byte that is not UTF-8) when it cannot be read or decoded. ``what`` names the file in
    the message ("pose file", "split file")."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DataError(f"cannot read {what} ({err.strerror or err})", path=path) from None
    skip = 3 if data.startswith(b"\xef\xbb\xbf") else 0  # a BOM (Windows editors write one)
    try:
        return data[skip:].decode("utf-8")
    except UnicodeDecodeError as err:
        at = skip + err.start
        line = data.count(b"\n", 0, at) + 1
        raise DataError(f"{what} is not UTF-8 text (byte 0x{data[at]:02x} at offset {at})",
                        path=path, line=line) from None


def parse_floats(tokens: Sequence[str], path: Path, line: int) -> np.ndarray:
    try:
        values = np.array([float(t) for t in tokens])
    except ValueError:
        raise DataError(f"not a number in {' '.join(tokens)!r}", path=path, line=line) from None
    if not np.all(np.isfinite(values)):
        raise DataError("NaN or inf in pose", path=path, line=line)
    return values
