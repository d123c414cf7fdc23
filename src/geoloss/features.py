"""The CPU regime's data: a frozen backbone's features cached on disk, and the heads on them.

:func:`extract_features` runs a frozen backbone (eval mode, no gradient) over the frames of one
split and stores its :class:`~geoloss.models.Taps` (``aux1_NC44``, ``aux2_NC44``,
``features_NC``) with the poses under the step cache (:func:`geoloss.cache.cached_dir`, step
``"features"``). The key holds everything the features depend on: the backbone's name and a
fingerprint of its weights (:func:`weights_fingerprint`), every image of the table (path, size in
bytes, mtime, split: the split decides the mean image), the split, ``short_side``, ``crop``, the
input normalisation, the number of crops and their seed. A second call with the same inputs loads
the arrays without running the backbone.

Crops: the centre crop of every frame; with ``n_crops = K > 1`` (training split only) also
``K − 1`` fixed random crops per frame, crop ``k`` drawn as :class:`~geoloss.datasets.PoseDataset`
draws epoch ``k``'s (``SeedSequence([seed, 1, k])``). Feature rows are crop-major: row
``k·N + i`` is crop ``k`` of frame ``i``.

Input normalisation per backbone (:func:`geoloss.config.preprocessing`): EfficientNet-Lite0 gets
``(x − 127) / 128`` on 0..255 RGB (what its ImageNet weights expect,
:func:`geoloss.models.efficientnet.preprocess`); GoogLeNet gets the thesis' PoseNet input, the
dataset's mean image subtracted (0..255 units; no GoogLeNet weights ship here).

:class:`HeadModel` maps a batch of cached taps to ``(p_hat, q_hat)`` with the model's own heads
(shared, not copied), so :func:`geoloss.train.train` trains them on a
:class:`~geoloss.train.FeatureSet` (:func:`geoloss.regimes.train_heads` does all of it).
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from geoloss.cache import atomic_write_bytes, cached_dir
from geoloss.config import preprocessing
from geoloss.datasets import PoseDataset
from geoloss.datasets.torchdata import ScenePoints
from geoloss.errors import DataError, DiskFullError
from geoloss.models import PoseRegressor, Taps
from geoloss.models.heads import normalize_quat
from geoloss.paths import cache_root
from geoloss.train import FeatureSet

if TYPE_CHECKING:
    import pandas as pd


__all__ = ["Features", "HeadModel", "extract_features", "pose_dataset", "weights_fingerprint"]

_FEATURES_VERSION = 2  # 2: EfficientNet-Lite0 runs channels-last (the same values up to float rounding)
_TAP_FILES = ("aux1_NC44.npy", "aux2_NC44.npy", "features_NC.npy")
#: a spatial head's final map, stored N×H×W×C: loaded as an NCHW view in channels-last memory
#: order, in which the head's 1×1 convolution is a plain matrix product (~3× faster on a CPU)
_MAP_FILE = "features_NHWC.npy"
#: about the bytes of a ``.npy`` header (for the size a full disk's message names)
_NPY_HEADER = 128


# --- models and their input -------------------------------------------------------------------


def pose_dataset(table: pd.DataFrame, backbone: str, train: bool, short_side: int = 256,
                 crop: int = 224, *, split: str | None = None, seed: int = 0,
                 cache_dir: str | Path | None = None, progress: bool = False) -> PoseDataset:
    """A :class:`~geoloss.datasets.PoseDataset` normalised as ``backbone`` expects
    (:func:`geoloss.config.preprocessing`)."""
    pre = preprocessing(backbone)
    mean = pre["mean"] if isinstance(pre["mean"], str) else np.asarray(pre["mean"], np.float32)
    return PoseDataset.from_table(table, train, short_side, crop, mean=mean, cache_dir=cache_dir, seed=seed,
                       split=split, scale=pre["scale"], progress=progress)


def weights_fingerprint(module: nn.Module) -> str:
    """SHA-256 (16 hex digits) of a module's state dict: names, shapes, dtypes and bytes."""
    h = hashlib.sha256()
    for name, value in sorted(module.state_dict().items()):
        t = value.detach().cpu().contiguous()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def _images_key(table: pd.DataFrame) -> list[list[Any]]:
    out = []
    for img, split in zip(table["image"], table["split"], strict=True):
        try:
            st = os.stat(img)
        except OSError:
            raise DataError("image does not exist", path=img) from None
        out.append([str(img), st.st_size, st.st_mtime_ns, str(split)])
    return out


# --- the feature cache ------------------------------------------------------------------------


class Features(NamedTuple):
    """Cached features of one split: ``taps`` (each row-aligned with ``p_N3``/``q_N4``).

    ``rows_N``: the table row (position, 0-based) of each feature row; ``path``: the cache folder;
    ``points``: the frames' scene points, computed only when the reprojection loss asks
    (:class:`~geoloss.datasets.torchdata.ScenePoints`; not part of the feature cache).
    """

    taps: Taps
    p_N3: Tensor
    q_N4: Tensor
    rows_N: np.ndarray
    path: Path
    points: Any = None

    def feature_set(self) -> FeatureSet:
        """The :class:`~geoloss.train.FeatureSet` of these taps (x = the three tap tensors),
        with the scene points of their frames."""
        return FeatureSet(tuple(self.taps), self.p_N3, self.q_N4, points=self.points,
                          rows=self.rows_N)


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array))
    return buf.getvalue()


def _load_features(folder: Path) -> Features:
    if (folder / _MAP_FILE).is_file():
        final = torch.from_numpy(np.load(folder / _MAP_FILE)).permute(0, 3, 1, 2)
        taps = Taps(*(torch.from_numpy(np.load(folder / f)) for f in _TAP_FILES[:2]), final)
    else:
        taps = Taps(*(torch.from_numpy(np.load(folder / f)) for f in _TAP_FILES))
    return Features(taps, torch.from_numpy(np.load(folder / "p_N3.npy")),
                    torch.from_numpy(np.load(folder / "q_N4.npy")),
                    np.load(folder / "rows_N.npy"), folder)


def _check_space(folder: Path, outputs: list[list[Tensor]], rows_done: int, rows: int) -> None:
    """Stop before the backbone has run over every frame if, going by the first batch, the
    disk has too little room for the features: a full disk found only when they are written
    would waste the whole pass. (The writes reserve their space too; this is only early.)"""
    per_row = sum(t.numel() * t.element_size() for out in outputs for t in out) / rows_done
    needed = int(per_row * rows) + _NPY_HEADER * 6
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if free < needed:
        raise DiskFullError("the feature cache", folder, needed)


@torch.no_grad()
def extract_features(
    model: str | PoseRegressor,
    table: pd.DataFrame,
    split: str = "train",
    short_side: int = 256,
    crop: int = 224,
    batch_size: int = 32,
    progress: bool = True,
    *,
    n_crops: int = 1,
    seed: int = 0,
    root: str | Path | None = None,
    overwrite: bool = False,
    device: str | torch.device = "cpu",
) -> Features:
    """Frozen-backbone taps and poses of the ``split`` frames of ``table``, cached on disk.

    ``model``: a :class:`~geoloss.models.PoseRegressor` (its ``features`` are run in eval mode,
    its mode restored afterwards) or a backbone name (:func:`geoloss.models.build` with seed 0, frozen).
    ``split``: ``"train"``, ``"test"`` or ``"all"``. ``n_crops``: 1 = the centre crop only;
    ``K > 1`` adds ``K − 1`` fixed random crops per frame (``split="train"`` only; see the module
    docs for the order). ``root``: the cache root (default :func:`geoloss.paths.cache_root`);
    decoded frames go to ``root/frames``. ``device``: where the backbone runs (the model is moved
    there). Returns the :class:`Features` (float32 tensors).
    """
    if n_crops < 1:
        raise ValueError(f"n_crops must be at least 1, got {n_crops}")
    if n_crops > 1 and split != "train":
        raise ValueError(f"random crops are an augmentation of training frames; split {split!r} "
                         "uses the centre crop only (n_crops=1)")
    if isinstance(model, str):
        from geoloss import models

        model = models.build(model, seed=0, freeze_backbone=True)
    backbone = model.backbone_name
    pre = preprocessing(backbone)
    base = Path(root) if root is not None else cache_root()
    spatial = model.heads.spatial
    config = {
        "version": _FEATURES_VERSION,
        "backbone": backbone,
        "weights": weights_fingerprint(model.backbone),
        "images": _images_key(table),
        "split": split,
        "short_side": int(short_side),
        "crop": int(crop),
        "preprocessing": pre,
        "n_crops": int(n_crops),
        "seed": int(seed) if n_crops > 1 else None,
        # a spatial head reads the unpooled final map, cached in float16 (62 720 values a frame
        # for Lite0: 4 000 frames take 0.5 GB instead of 1 GB)
        "final_map": spatial,
    }

    def build(folder: Path) -> None:
        from tqdm.auto import tqdm

        frames_dir = base / "frames"
        centre = pose_dataset(table, backbone, False, short_side, crop, split=split,
                              cache_dir=frames_dir, progress=progress)
        datasets = [centre]
        if n_crops > 1:
            rnd = pose_dataset(table, backbone, True, short_side, crop, split=split, seed=seed,
                               cache_dir=frames_dir)
            datasets += [rnd] * (n_crops - 1)
        n = len(centre)
        outputs: list[list[Tensor]] = [[], [], []]
        was_training = model.training
        model.eval()
        model.to(device)
        try:
            with tqdm(total=n * n_crops, desc=f"features ({backbone}, {split})", unit="img",
                      disable=not progress) as bar:
                for k, ds in enumerate(datasets):
                    if k > 0:
                        ds.set_epoch(k)
                    for start in range(0, n, batch_size):
                        idx = range(start, min(start + batch_size, n))
                        x = torch.stack([ds[i][0] for i in idx]).to(device)
                        for j, (out, t) in enumerate(zip(outputs, model.features(x), strict=True)):
                            out.append(t.half().cpu() if spatial and j == 2 else t.float().cpu())
                        bar.update(len(idx))
                        if k == 0 and start == 0:
                            _check_space(folder, outputs, len(idx), n * n_crops)
        finally:
            model.train(was_training)
        poses = {"p_N3.npy": np.tile(centre.p_N3, (n_crops, 1)),
                 "q_N4.npy": np.tile(centre.q_N4, (n_crops, 1)),
                 "rows_N.npy": np.tile(centre.rows.astype(np.int64), n_crops)}
        needed = sum(t.numel() * t.element_size() for out in outputs for t in out) + \
            sum(a.nbytes for a in poses.values()) + _NPY_HEADER * (len(outputs) + len(poses))
        try:
            for name, out in zip(_TAP_FILES, outputs, strict=True):
                array = torch.cat(out)
                if spatial and name == _TAP_FILES[2]:
                    name, array = _MAP_FILE, array.permute(0, 2, 3, 1)
                atomic_write_bytes(folder / name, _npy_bytes(array.contiguous().numpy()),
                                   what="the feature cache")
            for name, array in poses.items():
                atomic_write_bytes(folder / name, _npy_bytes(array), what="the feature cache")
        except DiskFullError:
            # name the whole entry and all it needs, not the one file that found the disk full;
            # cached_dir removes the temporary folder and names the entry's final path
            raise DiskFullError("the feature cache", folder, needed) from None

    folder = cached_dir("features", config, build, name=f"{backbone}-{split}", root=base,
                        overwrite=overwrite)
    features = _load_features(folder)
    # the frames' scene points (for the reprojection loss alone) are a cached step of their own,
    # run on first use: the feature cache and every other loss are as they were
    return features._replace(points=ScenePoints(table, features.rows_N,
                                                cache_dir=base / "points"))


# --- training the heads -----------------------------------------------------------------------


class HeadModel(nn.Module):
    """A model's three regressors on cached taps: ``forward(taps) -> (p_hat, q_hat)``.

    ``taps``: a :class:`~geoloss.models.Taps` or any 3-sequence ``(aux1_NC44, aux2_NC44,
    features_NC)`` (what :class:`~geoloss.train.FeatureSet` batches). The heads module is the
    model's own (training this trains the model's heads). The state dict's keys are the
    model's ``heads.*`` keys, so a checkpoint of this loads into the full model.
    ``final_only``: ``forward`` runs the final regressor alone (lists of one output), for a loss
    on it alone (:class:`~geoloss.losses.FinalRegressorLoss`).
    """

    def __init__(self, model: PoseRegressor | nn.Module, final_only: bool = False) -> None:
        super().__init__()
        self.heads = model.heads if isinstance(model, PoseRegressor) else model
        self.final_only = final_only

    def forward(self, taps: Any) -> tuple[list[Tensor], list[Tensor]]:
        if self.final_only:
            p_N3, q_N4 = self.heads.final(Taps(*taps).features_NC)
            return [p_N3], [q_N4]
        return self.heads(Taps(*taps))

    def predict(self, taps: Any) -> tuple[Tensor, Tensor]:
        """``(p_N3, q_N4)`` of the final regressor, q normalised."""
        p_N3, q_N4 = self.heads.final(Taps(*taps).features_NC)
        return p_N3, normalize_quat(q_N4)
