"""The 7Scenes layout (Shotton et al. 2013), which the synthetic suite and exports use too.

``root/TrainSplit.txt`` and ``root/TestSplit.txt`` list ``sequenceN`` → folder ``seq-0N`` holding
``frame-XXXXXX.color.png``, ``.pose.txt`` (4×4 camera-to-world, OpenCV axes) and optionally
``.depth.png`` (uint16 millimetres).
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from geoloss import geometry
from geoloss.cache import atomic_write_bytes
from geoloss.datasets.table import (
    check_image,
    parse_floats,
    read_text,
    table_from_poses,
    validate_images,
)
from geoloss.errors import DataError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["DEPTH_INVALID", "NAME", "SEVEN_SCENES", "SEVEN_SCENES_URL", "detect", "is_colour_frame", "read",
           "read_7scenes", "read_7scenes_pose", "read_depth", "write_7scenes_frame", "write_7scenes_splits"]

NAME = "7scenes"
#: the seven 7Scenes scenes (Shotton et al. 2013)
SEVEN_SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")
#: official per-scene archive of 7Scenes (several GB in total)
SEVEN_SCENES_URL = (
    "http://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/{scene}.zip"
)
#: 7Scenes depth PNGs: uint16 millimetres; these values mark "no depth"
DEPTH_INVALID = (0, 65535)

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
#: geoloss' extension of the layout: test sequences on paths no training sequence went (optional)
NOVEL_SPLIT_FILE = "NovelSplit.txt"
_FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.png|pose\.txt|depth\.png)$")
_SEQ_LINE_RE = re.compile(r"^(?:sequence|seq-?)(\d+)$", re.IGNORECASE)


def detect(path: Path) -> bool:
    """A folder with ``TrainSplit.txt`` or ``TestSplit.txt``."""
    return any((path / f).is_file() for f in SPLIT_FILES.values())


def is_colour_frame(name: str) -> bool:
    """Whether a file name is a colour frame of the layout (``*.color.png``), not its depth map
    or pose."""
    return name.endswith(".color.png")


def _seq_folder(sequence: int) -> str:
    return f"seq-{int(sequence):02d}"


def read_7scenes_pose(path: str | Path) -> np.ndarray:
    """The 4×4 camera-to-world matrix of a ``frame-XXXXXX.pose.txt`` (whitespace text)."""
    path = Path(path)
    text = read_text(path, "pose file")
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
        rows.append((n, parse_floats(tokens, path, n)))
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
    for n, raw in enumerate(read_text(path, "split file").splitlines(), start=1):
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
    optionally ``.depth.png`` (uint16 mm). An optional ``NovelSplit.txt`` (the synthetic suite's
    second test split: paths no training sequence went) gives the split ``"novel"``. Frame
    numbers may be unpadded (``frame-1.color.png``): files are matched and ordered by number.
    ``validate`` opens every image header (missing, corrupt, mixed sizes); ``decode`` fully
    decodes them (slow).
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
    files = dict(SPLIT_FILES)
    if (root / NOVEL_SPLIT_FILE).is_file():
        files["novel"] = NOVEL_SPLIT_FILE
    for split, name in files.items():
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
            # frame number → kind → file, by the number: padded (frame-000001) or not (frame-1)
            frames: dict[int, dict[str, Path]] = {}
            for f in sorted(seq_dir.iterdir()):
                m = _FRAME_RE.match(f.name)
                if m:
                    kinds = frames.setdefault(int(m.group(1)), {})
                    if m.group(2) in kinds:
                        raise DataError(f"{kinds[m.group(2)].name} and {f.name} are both frame "
                                        f"{int(m.group(1))}", path=f)
                    kinds[m.group(2)] = f
            if not frames:
                raise DataError(f"sequence folder {seq_dir} has no frames", path=split_path,
                                line=line)
            for idx in sorted(frames):
                kinds = frames[idx]
                # a missing partner is named after the file that is there (its padding)
                stem = str(next(iter(kinds.values()))).rsplit(".", 2)[0]
                color = kinds.get("color.png", Path(f"{stem}.color.png"))
                pose = kinds.get("pose.txt", Path(f"{stem}.pose.txt"))
                if "color.png" not in kinds:
                    raise DataError("image does not exist", path=color)
                if "pose.txt" not in kinds:
                    raise DataError("pose file does not exist", path=pose)
                p, q = geometry.from_7scenes(read_7scenes_pose(pose))
                images.append(color)
                ps.append(p)
                qs.append(q)
                seqs.append(folder)
                splits.append(split)
                depth = kinds.get("depth.png")
                depths.append(None if depth is None else str(depth))
    size = None
    if validate:
        size = validate_images(images, decode, splits=splits)
        for d in depths:
            if d is not None:
                check_image(Path(d), decode)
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


def write_7scenes_splits(root: str | Path, train: list[int], test: list[int],
                         novel: list[int] | None = None) -> None:
    """Write ``root/TrainSplit.txt`` and ``TestSplit.txt`` (lines ``sequenceN``), and with
    ``novel`` sequences ``NovelSplit.txt``, atomically.

    ``train`` and ``test`` must be non-empty and all lists disjoint (the reader rejects anything
    else).
    """
    lists = {"train": [int(s) for s in train], "test": [int(s) for s in test],
             "novel": [int(s) for s in novel or []]}
    if not lists["train"] or not lists["test"]:
        raise ValueError("both splits need at least one sequence")
    every = [s for seqs in lists.values() for s in seqs]
    if len(set(every)) != len(every):
        raise ValueError(f"sequences in two splits: {sorted({s for s in every if every.count(s) > 1})}")
    files = {**SPLIT_FILES, "novel": NOVEL_SPLIT_FILE}
    for split, seqs in lists.items():
        if seqs:
            atomic_write_bytes(Path(root) / files[split], "".join(f"sequence{s}\n" for s in seqs).encode())


def read(path: Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """The registry's reader: :func:`read_7scenes`."""
    return read_7scenes(path, validate=validate, decode=decode)
