"""Camera-pose datasets: 7Scenes, Cambridge Landmarks and COLMAP models as one table.

Every reader returns the same :class:`pandas.DataFrame` (:data:`TABLE_COLUMNS`, see
:mod:`~geoloss.datasets.table`), one row per image: ``image, sequence, split, px, py, pz, qw, qx,
qy, qz, depth`` in the pose convention of :mod:`geoloss.geometry`.

* :mod:`~geoloss.datasets.layouts` — the registry: :func:`detect_layout`, :func:`read_dataset`,
  :func:`discover`; one module per layout (:mod:`~geoloss.datasets.sevenscenes`,
  :mod:`~geoloss.datasets.cambridge`, :mod:`~geoloss.datasets.colmap`) with its reader and writer.
* :mod:`~geoloss.datasets.torchdata` — :class:`PoseDataset` over the cached decoded frames.
* :mod:`~geoloss.datasets.fetch` — :func:`fetch` downloads and safely extracts official archives,
  only when called.

Readers check the data on load and raise :class:`~geoloss.errors.DataError` naming the file (and
the line, for text formats): missing images, unreadable images (the header always, every pixel
with ``decode=True``; :func:`verify_files` checks whole files), pose files of the wrong shape,
NaN/inf, non-orthonormal rotations, empty splits, a split naming a missing sequence folder,
images of different sizes. Heavy imports (pandas, torch, pycolmap) happen inside the functions
that need them.
"""

from geoloss.datasets.cambridge import CAMBRIDGE_SCENES, read_cambridge, write_cambridge
from geoloss.datasets.colmap import read_colmap
from geoloss.datasets.fetch import fetch, safe_extract
from geoloss.datasets.layouts import LAYOUTS, Layout, detect_layout, discover, read_dataset
from geoloss.datasets.sevenscenes import (
    DEPTH_INVALID,
    SEVEN_SCENES,
    SEVEN_SCENES_URL,
    is_colour_frame,
    read_7scenes,
    read_7scenes_pose,
    read_depth,
    write_7scenes_frame,
    write_7scenes_splits,
)
from geoloss.datasets.table import (
    POSE_COLUMNS,
    SPLITS,
    TABLE_COLUMNS,
    poses_of,
    summarize,
    table_from_poses,
    verify_files,
)
from geoloss.datasets.torchdata import PoseDataset, decoded_frames, mean_image

__all__ = [
    "CAMBRIDGE_SCENES", "DEPTH_INVALID", "LAYOUTS", "POSE_COLUMNS", "SEVEN_SCENES", "SEVEN_SCENES_URL",
    "SPLITS", "TABLE_COLUMNS", "Layout", "PoseDataset", "decoded_frames", "detect_layout", "discover",
    "fetch", "is_colour_frame", "mean_image", "poses_of", "read_7scenes", "read_7scenes_pose",
    "read_cambridge", "read_colmap", "read_dataset", "read_depth", "safe_extract", "summarize",
    "table_from_poses", "verify_files", "write_7scenes_frame", "write_7scenes_splits",
    "write_cambridge",
]
