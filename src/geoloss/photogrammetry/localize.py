"""The structure-based localiser: query SIFT → 2D–3D matches → PnP + LO-RANSAC."""

from __future__ import annotations

import hashlib
import math
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from geoloss import geometry
from geoloss.geometry import Sim3
from geoloss.photogrammetry.log import say
from geoloss.photogrammetry.sfm import load_model

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["StructureLocalizer"]


def database_lock(path: str | Path) -> Path:
    """The lock file of COLMAP database ``path`` (in the temporary folder: the SfM run's folder
    is a cache entry, left as it was written)."""
    digest = hashlib.sha1(str(Path(path).resolve()).encode()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / f"geoloss-colmap-db-{digest}.lock"


@contextmanager
def reading_database(path: str | Path) -> Iterator[Any]:
    """COLMAP's database at ``path``, open for reading by one process at a time. Why: opening
    takes SQLite's write lock (COLMAP creates the tables a database lacks), so a second process
    opening the same database at that moment fails with "database is locked" — chapter 3.3's
    drives on two processes, each building its SIFT + PnP localiser from one SfM run, met it."""
    import fcntl

    import pycolmap

    with open(database_lock(path), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        db = pycolmap.Database.open(str(path))
        try:
            yield db
        finally:
            db.close()


class StructureLocalizer:
    """Localise query images against an SfM model (the thesis' "Active Search" column, simplified).

    Each 3D point gets the mean of its observations' SIFT descriptors (read from the run's
    database); a query's SIFT features are matched to the points (nearest neighbour with Lowe's
    ratio test), and ``pycolmap.estimate_and_refine_absolute_pose`` (P3P in LO-RANSAC, then
    refinement) gives the pose. Fewer than ``min_inliers`` inliers is a failure: the pose is NaN
    and :meth:`evaluate` counts its error as infinite. Poses are in the model's frame moved by
    ``sim`` (e.g. the alignment to ground truth). ``min_track_length``: only points seen in at
    least that many images are matched (fewer, steadier points: a faster query).
    ``first_octave``: SIFT's (COLMAP's default −1; use the map's, see
    :class:`~geoloss.photogrammetry.MapOptions`).
    """

    def __init__(self, sfm_dir: str | Path, sim: Sim3 | None = None, ratio: float = 0.85,
                 min_inliers: int = 12, max_error_px: float = 8.0, max_features: int = 4096,
                 min_track_length: int = 2, first_octave: int = -1):
        import pycolmap

        self.sfm_dir = Path(sfm_dir)
        self.rec = load_model(self.sfm_dir)
        self.sim = sim
        self.ratio, self.min_inliers, self.max_error_px = ratio, min_inliers, max_error_px
        self.camera = next(iter(self.rec.cameras.values()))
        with reading_database(self.sfm_dir / "database.db") as db:
            by_image: dict[int, np.ndarray] = {}
            ids, desc = [], []
            for pid, point in self.rec.points3D.items():
                if point.track.length() < min_track_length:
                    continue
                acc = None
                for el in point.track.elements:
                    if el.image_id not in by_image:
                        by_image[el.image_id] = np.asarray(db.read_descriptors(el.image_id).data,
                                                           dtype=np.float32)
                    d = by_image[el.image_id][el.point2D_idx]
                    acc = d.copy() if acc is None else acc + d
                ids.append(pid)
                desc.append(acc)
        D = np.array(desc, dtype=np.float32).reshape(-1, 128)
        self.point_desc = D / np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
        self.point_xyz = np.array([self.rec.points3D[i].xyz for i in ids], dtype=float).reshape(-1, 3)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = max_features
        extraction.sift.first_octave = first_octave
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

    def localize(self, image: str | Path | np.ndarray, camera: Any | None = None) -> dict[str, Any]:
        """``{"p", "q", "success", "num_matches", "num_inliers"}`` for one query image
        (a path or an H×W×3 uint8 array) seen through ``camera`` (a ``pycolmap.Camera``;
        default the model's: a query of another camera, e.g. a robot's, names its own)."""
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
            np.asarray(kp[qi, :2], dtype=np.float64), self.point_xyz[pi],
            self.camera if camera is None else camera, est)
        if ans is None or int(ans["num_inliers"]) < self.min_inliers:
            fail["num_inliers"] = 0 if ans is None else int(ans["num_inliers"])
            return fail
        p, q = geometry.from_rigid3d(ans["cam_from_world"])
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
                say(True, f"localised {k + 1}/{len(table)}")
        return pd.DataFrame(rows)


