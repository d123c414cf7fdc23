"""The layout registry: which reader a folder needs, and every reader behind one call.

Each layout is one module (:mod:`~geoloss.datasets.sevenscenes`, :mod:`~geoloss.datasets.cambridge`,
:mod:`~geoloss.datasets.colmap`) with ``NAME``, ``detect(path) -> bool`` and ``read(path, validate,
decode) -> table``; a new format is one such file plus its line in :data:`LAYOUTS`. Detection
tries the layouts in the order of :data:`LAYOUTS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from geoloss.datasets import cambridge, colmap, sevenscenes
from geoloss.errors import DataError
from geoloss.paths import cache_root, data_root

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["LAYOUTS", "Layout", "detect_layout", "discover", "read_dataset"]


@dataclass(frozen=True)
class Layout:
    """A dataset layout: its name, how to recognise a folder of it and how to read one."""

    name: str
    detect: Callable[[Path], bool]
    read: Callable[..., pd.DataFrame]


#: the layouts, in the order they are tried
LAYOUTS: dict[str, Layout] = {m.NAME: Layout(m.NAME, m.detect, m.read)
                              for m in (cambridge, sevenscenes, colmap)}


def detect_layout(path: str | Path) -> str | None:
    """The name of the first layout of :data:`LAYOUTS` that recognises the folder, or ``None``."""
    path = Path(path)
    if not path.is_dir():
        return None
    return next((layout.name for layout in LAYOUTS.values() if layout.detect(path)), None)


def read_dataset(path: str | Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """Read a scene folder of any layout (see :func:`detect_layout`) into the pose table.

    A COLMAP project is either a model folder or a folder with ``sparse/`` (and ``images/``).
    """
    path = Path(path)
    if not path.exists():
        raise DataError("does not exist", path=path)
    layout = detect_layout(path)
    if layout is None:
        raise DataError(
            "unrecognised dataset layout (expected TrainSplit.txt/TestSplit.txt, "
            "dataset_train.txt/dataset_test.txt or a COLMAP model)",
            path=path,
        )
    return LAYOUTS[layout].read(path, validate=validate, decode=decode)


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
