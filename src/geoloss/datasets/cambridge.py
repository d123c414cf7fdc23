"""The Cambridge Landmarks layout (Kendall et al. 2015): ``dataset_train.txt`` / ``dataset_test.txt``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from geoloss import geometry
from geoloss.cache import atomic_write_bytes
from geoloss.datasets.table import (
    QUAT_NORM_TOL,
    parse_floats,
    poses_of,
    read_text,
    table_from_poses,
    validate_images,
)
from geoloss.errors import DataError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["CAMBRIDGE_SCENES", "NAME", "detect", "read", "read_cambridge", "write_cambridge"]

NAME = "cambridge"
#: Cambridge Landmarks scenes (Kendall et al. 2015); their download links are not stable
CAMBRIDGE_SCENES = ("KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch", "GreatCourt",
                    "Street")
SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
_HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")


def _is_data_line(tokens: list[str]) -> bool:
    """Whether a line is an ``ImageFile X Y Z W P Q R`` line (or meant as one: an image path and
    7 fields), not a header line."""
    if len(tokens) == 8:
        try:
            for t in tokens[1:]:
                float(t)
            return True
        except ValueError:
            pass
    # a line naming an image is data even when malformed: a typo must not drop a frame silently
    return bool(tokens) and tokens[0].lower().endswith(_IMAGE_SUFFIXES)


def detect(path: Path) -> bool:
    """A folder with ``dataset_train.txt`` or ``dataset_test.txt``."""
    return any((path / f).is_file() for f in SPLIT_FILES.values())


def read_cambridge(root: str | Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """Read a Cambridge Landmarks scene: ``dataset_train.txt`` and ``dataset_test.txt``.

    After the header (the official files have 3 lines; any lines at the top that are not
    ``ImageFile X Y Z W P Q R`` are header) each line is ``ImageFile X Y Z W P Q R``: the camera
    centre (m) and the *world-to-camera* quaternion, converted with
    :func:`geoloss.geometry.from_cambridge`. A malformed line after the first data line is an
    error naming the file and line. The sequence is the image path's first component
    (``seq1/frame00001.png`` → ``seq1``).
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
    for split, name in SPLIT_FILES.items():
        path = root / name
        if not path.is_file():
            raise DataError("split file does not exist", path=path)
        count = 0
        for n, raw in enumerate(read_text(path, "split file").splitlines(), start=1):
            tokens = raw.split()
            if not tokens or (not count and not _is_data_line(tokens)):
                continue  # a blank line, or a header line (only above the first data line)
            if len(tokens) != 8:
                raise DataError(f"expected 'ImageFile X Y Z W P Q R' (8 fields), got {len(tokens)}",
                                path=path, line=n)
            values = parse_floats(tokens[1:], path, n)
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
            raise DataError("split is empty (no line 'ImageFile X Y Z W P Q R' after the header)",
                            path=path)
    size = validate_images(images, decode, refs, splits) if validate else None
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
    rows; the layout has no ``novel`` split (such rows are left out). Files are written atomically.
    """
    root = Path(root)
    root_abs = root.absolute()
    lines: dict[str, list[str]] = {s: [] for s in SPLIT_FILES}
    table = table[table["split"].isin(list(SPLIT_FILES))]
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
    for split in SPLIT_FILES:
        if not lines[split]:
            raise ValueError(f"the table has no {split} rows")
    for split, name in SPLIT_FILES.items():
        atomic_write_bytes(root / name, (_HEADER + "".join(lines[split])).encode())
    return root


def read(path: Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """The registry's reader: :func:`read_cambridge`."""
    return read_cambridge(path, validate=validate, decode=decode)
