"""The baselines every pose-regression result stands beside: what a network that learned nothing
scores, what image retrieval scores, and the best any method that returns a training pose can do.

* :func:`mean_pose` — every test frame predicted as the mean training pose (mean position; the
  chordal mean rotation: the quaternion of the largest eigenvector of Σ q qᵀ).
* :func:`retrieval` — the training image nearest by a global image descriptor (cosine), its pose;
  with ``k > 1`` the similarity-weighted mean of the ``k`` nearest poses (Sattler et al., CVPR
  2019: pose regression often does no better than this).
* :func:`pose_oracle` — the training *pose* nearest to each test pose (position in metres plus
  rotation in radians × ``metres_per_radian``): how far the test frames lie from anything the
  training set shows; a split on which this is large cannot be learned by interpolation.

Each returns the per-frame errors table of :func:`geoloss.evaluate.errors` with the estimate
beside each error (``px_hat`` … ``qz_hat``, as a run's ``errors.csv``), so a baseline can be a
localiser's input — a pose to refine, a fix to filter — not only a row of a table.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from geoloss import evaluate
from geoloss.datasets import poses_of
from geoloss.geometry import chordal_mean

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ESTIMATE_COLUMNS", "descriptor_retrieval", "mean_pose", "pose_oracle", "retrieval"]


#: the estimate's columns, as the runs' errors.csv names them
ESTIMATE_COLUMNS = ("px_hat", "py_hat", "pz_hat", "qw_hat", "qx_hat", "qy_hat", "qz_hat")


def _estimated(p_hat: np.ndarray, q_hat: np.ndarray, p: np.ndarray, q: np.ndarray) -> pd.DataFrame:
    """:func:`geoloss.evaluate.errors` with the estimate's columns added."""
    out = evaluate.errors(p_hat, q_hat, p, q)
    values = np.concatenate([np.asarray(p_hat, float).reshape(-1, 3), np.asarray(q_hat, float).reshape(-1, 4)], 1)
    for name, column in zip(ESTIMATE_COLUMNS, values.T, strict=True):
        out[name] = column
    return out


def _split(table: pd.DataFrame, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    p, q = poses_of(table)
    train = (table["split"] == "train").to_numpy()
    test = (table["split"] == split).to_numpy()
    if not train.any() or not test.any():
        raise ValueError(f"the table needs train and {split!r} rows")
    return p[train], q[train], p[test], q[test]


def mean_pose(table: pd.DataFrame, split: str = "test") -> pd.DataFrame:
    """Errors of predicting the mean training pose for every ``split`` frame."""
    p_tr, q_tr, p_te, q_te = _split(table, split)
    n = len(p_te)
    return _estimated(np.tile(p_tr.mean(0), (n, 1)), np.tile(chordal_mean(q_tr), (n, 1)), p_te, q_te)


def pose_oracle(table: pd.DataFrame, split: str = "test", metres_per_radian: float = 1.0) -> pd.DataFrame:
    """Errors of the training pose nearest to each ``split`` pose by ``‖Δp‖ + metres_per_radian ·
    angle`` (1 m per radian: 10 cm weigh like 5.7°)."""
    p_tr, q_tr, p_te, q_te = _split(table, split)
    best = np.empty(len(p_te), int)
    for start in range(0, len(p_te), 256):  # 256 × N_train distances at a time
        d = np.linalg.norm(p_te[start:start + 256, None] - p_tr[None], axis=2)
        angle = 2 * np.arccos(np.clip(np.abs(q_te[start:start + 256] @ q_tr.T), 0, 1))
        best[start:start + 256] = np.argmin(d + metres_per_radian * angle, axis=1)
    return _estimated(p_tr[best], q_tr[best], p_te, q_te)


def retrieval(train_desc: np.ndarray, test_desc: np.ndarray, p_train: np.ndarray, q_train: np.ndarray,
              p_test: np.ndarray, q_test: np.ndarray, k: int = 1) -> pd.DataFrame:
    """Errors of image retrieval: each test image gets the pose of its most similar training
    image (cosine of the descriptors), or the similarity-weighted mean of the ``k`` most similar
    (positions averaged, rotations by :func:`chordal_mean` of the weighted quaternions)."""
    a = train_desc / np.maximum(np.linalg.norm(train_desc, axis=1, keepdims=True), 1e-12)
    b = test_desc / np.maximum(np.linalg.norm(test_desc, axis=1, keepdims=True), 1e-12)
    sim = b @ a.T
    k = max(1, min(int(k), len(a)))
    top = np.argsort(-sim, axis=1)[:, :k]
    if k == 1:
        return _estimated(p_train[top[:, 0]], q_train[top[:, 0]], p_test, q_test)
    w = np.take_along_axis(sim, top, 1).clip(min=1e-6)
    w /= w.sum(1, keepdims=True)
    p_hat = np.einsum("nk,nkd->nd", w, p_train[top])
    q_hat = np.stack([chordal_mean(np.sqrt(wi)[:, None] * q_train[ti]) for wi, ti in zip(w, top, strict=True)])
    return _estimated(p_hat, q_hat, p_test, q_test)


def descriptor_retrieval(table: pd.DataFrame, split: str = "test", backbone: str = "efficientnet-lite0",
                         short_side: int = 256, crop: int = 224, k: int = 1,
                         progress: bool = False, head: str = "posenet") -> pd.DataFrame:
    """:func:`retrieval` with the pooled ImageNet features of the frozen ``backbone`` as the
    descriptor (the centre crops the heads regime caches: no extra extraction after training).
    ``head``: whose feature cache to read; a spatial head's cached map is average-pooled, which
    is the pooled descriptor up to the map's float16 rounding."""
    from geoloss import features, models  # torch

    model = models.build(backbone, head=head, seed=0, freeze_backbone=True)

    def descriptors(split_name: str):
        f = features.extract_features(model, table, split_name, short_side, crop, progress=progress)
        desc = f.taps.features_NC
        desc = desc.float().mean(dim=(2, 3)) if desc.ndim == 4 else desc
        return desc.numpy(), f.p_N3.numpy(), f.q_N4.numpy()

    d_train, p_train, q_train = descriptors("train")
    d_test, p_test, q_test = descriptors(split)
    return retrieval(d_train, d_test, p_train, q_train, p_test, q_test, k=k)
