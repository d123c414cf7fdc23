"""COLMAP models (binary or text, read with pycolmap) as pose datasets."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from geoloss import geometry
from geoloss.datasets.table import QUAT_NORM_TOL, table_from_poses, validate_images
from geoloss.errors import DataError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["NAME", "detect", "is_colmap_model", "read", "read_colmap"]

NAME = "colmap"


def is_colmap_model(path: Path) -> bool:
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
    if not is_colmap_model(model_dir):
        subs = sorted(d for d in model_dir.iterdir() if d.is_dir() and is_colmap_model(d))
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
        qvec, tvec = geometry.rigid3d_to_colmap(image.cam_from_world())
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
        size = validate_images(images, decode, splits=splits)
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


def detect(path: Path) -> bool:
    """A model folder, or a project folder with ``sparse/`` (a model, or a folder of models)."""
    sparse = path / "sparse"
    return is_colmap_model(path) or (sparse.is_dir() and (
        is_colmap_model(sparse) or any(is_colmap_model(d) for d in sparse.iterdir() if d.is_dir())))


def read(path: Path, validate: bool = True, decode: bool = False) -> pd.DataFrame:
    """The registry's reader: the model (``path`` or ``path/sparse``) with the images under the
    nearest ``images/`` folder; every image in the train split."""
    model = path if is_colmap_model(path) else path / "sparse"
    return read_colmap(model, _colmap_image_root(path), validate=validate, decode=decode)
