"""The CPU regime: a frozen backbone's features cached on disk, and the heads trained on them.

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

Input normalisation per backbone (:func:`preprocessing`): EfficientNet-Lite0 gets
``(x − 127) / 128`` on 0..255 RGB (what its ImageNet weights expect,
:func:`geoloss.models.efficientnet.preprocess`); GoogLeNet gets the thesis' PoseNet input, the
dataset's mean image subtracted (0..255 units; no GoogLeNet weights ship here).

:class:`HeadModel` maps a batch of cached taps to ``(p_hat, q_hat)`` with the model's own heads
(shared, not copied), so :func:`geoloss.train.train` trains them on a
:class:`~geoloss.train.FeatureSet`; :func:`train_heads` does all of it and writes ``run.json``
(what :func:`load_run` needs to rebuild the full model) next to the checkpoint.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from geoloss.cache import atomic_write_bytes, cached_dir
from geoloss.datasets import PoseDataset
from geoloss.errors import DataError, GeolossError
from geoloss.geometry import chordal_mean
from geoloss.models import PoseRegressor, Taps
from geoloss.models.heads import normalize_quat
from geoloss.paths import cache_root
from geoloss.train import CHECKPOINT, FeatureSet, ImageSet, TrainConfig, load_checkpoint, train

if TYPE_CHECKING:
    import pandas as pd


__all__ = [
    "BACKBONES",
    "RUN_INFO",
    "Features",
    "HeadModel",
    "build_model",
    "extract_features",
    "load_run",
    "pose_dataset",
    "train_finetune",
    "preprocessing",
    "read_run_info",
    "train_heads",
    "weights_fingerprint",
    "write_run_info",
]

#: backbones of :class:`~geoloss.models.PoseRegressor` and their input normalisation
#: (``PoseDataset``'s ``mean`` in 0..255 units and ``scale``: image = (x − mean) · scale)
BACKBONES: dict[str, dict[str, Any]] = {
    "efficientnet-lite0": {"mean": [127.0, 127.0, 127.0], "scale": 1.0 / 128.0},
    "googlenet": {"mean": "dataset", "scale": 1.0},
}
#: file next to a run's checkpoint describing how to rebuild its model
RUN_INFO = "run.json"
_FEATURES_VERSION = 1
_TAP_FILES = ("aux1_NC44.npy", "aux2_NC44.npy", "features_NC.npy")
#: a spatial head's final map, stored N×H×W×C: loaded as an NCHW view in channels-last memory
#: order, in which the head's 1×1 convolution is a plain matrix product (~3× faster on a CPU)
_MAP_FILE = "features_NHWC.npy"


# --- models and their input -------------------------------------------------------------------


def preprocessing(backbone: str) -> dict[str, Any]:
    """``{"mean": ..., "scale": ...}`` for :class:`~geoloss.datasets.PoseDataset` and ``backbone``.

    EfficientNet-Lite0: mean 127, scale 1/128 → ``(x − 127) / 128``; GoogLeNet: the dataset's
    mean image, scale 1 (PoseNet's input).
    """
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; known: {', '.join(BACKBONES)}")
    return dict(BACKBONES[backbone])


def pose_dataset(table: pd.DataFrame, backbone: str, train: bool, short_side: int = 256,
                 crop: int = 224, *, split: str | None = None, seed: int = 0,
                 cache_dir: str | Path | None = None, progress: bool = False) -> PoseDataset:
    """A :class:`~geoloss.datasets.PoseDataset` normalised as ``backbone`` expects."""
    pre = preprocessing(backbone)
    mean = pre["mean"] if isinstance(pre["mean"], str) else np.asarray(pre["mean"], np.float32)
    return PoseDataset.from_table(table, train, short_side, crop, mean=mean, cache_dir=cache_dir, seed=seed,
                       split=split, scale=pre["scale"], progress=progress)


def build_model(backbone: str = "efficientnet-lite0", *, head: str = "posenet",
                freeze_backbone: bool = True, seed: int = 0,
                pretrained: bool | str | Path | None = None) -> PoseRegressor:
    """A :class:`~geoloss.models.PoseRegressor` whose random initialisation is ``seed``'s.

    The heads (and GoogLeNet's backbone, which ships without weights) are drawn from
    ``torch.manual_seed(seed)`` inside a forked RNG, so the global torch RNG is left alone and
    the same call always builds the same model.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return PoseRegressor(backbone, head, pretrained=pretrained,
                             freeze_backbone=freeze_backbone)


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

    ``rows_N``: the table row (position, 0-based) of each feature row; ``path``: the cache folder.
    """

    taps: Taps
    p_N3: Tensor
    q_N4: Tensor
    rows_N: np.ndarray
    path: Path

    def feature_set(self) -> FeatureSet:
        """The :class:`~geoloss.train.FeatureSet` of these taps (x = the three tap tensors)."""
        return FeatureSet(tuple(self.taps), self.p_N3, self.q_N4)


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
    its mode restored afterwards) or a backbone name (:func:`build_model` with seed 0).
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
        model = build_model(model)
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
        finally:
            model.train(was_training)
        for name, out in zip(_TAP_FILES, outputs, strict=True):
            array = torch.cat(out)
            if spatial and name == _TAP_FILES[2]:
                name, array = _MAP_FILE, array.permute(0, 2, 3, 1)
            atomic_write_bytes(folder / name, _npy_bytes(array.contiguous().numpy()))
        atomic_write_bytes(folder / "p_N3.npy", _npy_bytes(np.tile(centre.p_N3, (n_crops, 1))))
        atomic_write_bytes(folder / "q_N4.npy", _npy_bytes(np.tile(centre.q_N4, (n_crops, 1))))
        atomic_write_bytes(folder / "rows_N.npy",
                           _npy_bytes(np.tile(centre.rows.astype(np.int64), n_crops)))

    folder = cached_dir("features", config, build, name=f"{backbone}-{split}", root=base,
                        overwrite=overwrite)
    return _load_features(folder)


# --- training the heads -----------------------------------------------------------------------


class HeadModel(nn.Module):
    """A model's three regressors on cached taps: ``forward(taps) -> (p_hat, q_hat)``.

    ``taps``: a :class:`~geoloss.models.Taps` or any 3-sequence ``(aux1_NC44, aux2_NC44,
    features_NC)`` (what :class:`~geoloss.train.FeatureSet` batches). The heads module is the
    model's own (training this trains the model's heads). The state dict's keys are the
    model's ``heads.*`` keys, so a checkpoint of this loads into the full model.
    """

    def __init__(self, model: PoseRegressor | nn.Module) -> None:
        super().__init__()
        self.heads = model.heads if isinstance(model, PoseRegressor) else model

    def forward(self, taps: Any) -> tuple[list[Tensor], list[Tensor]]:
        return self.heads(Taps(*taps))

    def predict(self, taps: Any) -> tuple[Tensor, Tensor]:
        """``(p_N3, q_N4)`` of the final regressor, q normalised."""
        p_N3, q_N4 = self.heads.final(Taps(*taps).features_NC)
        return p_N3, normalize_quat(q_N4)


def write_run_info(out_dir: str | Path, info: dict[str, Any], resume: bool = False) -> Path:
    """Write ``out_dir/run.json``; on ``resume`` an existing one must agree (else GeolossError)."""
    path = Path(out_dir) / RUN_INFO
    if resume and path.is_file():
        old = json.loads(path.read_text())
        diff = sorted(k for k in set(old) | set(info) if old.get(k) != info.get(k))
        if diff:
            raise GeolossError(f"{path}: the run was started with other settings "
                               f"({', '.join(diff)}); not resuming")
    return atomic_write_bytes(path, (json.dumps(info, indent=1, sort_keys=True) + "\n").encode())


def read_run_info(run: str | Path) -> dict[str, Any]:
    """``run.json`` of a run folder (or of the folder of a checkpoint file)."""
    run = Path(run)
    path = (run if run.is_dir() else run.parent) / RUN_INFO
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise GeolossError(f"{path}: no such file (was the run made by `geoloss train`?)") from None
    except (OSError, ValueError) as err:
        raise GeolossError(f"{path}: unreadable run description ({err})") from None


def load_run(checkpoint: str | Path) -> tuple[PoseRegressor, dict[str, Any]]:
    """The full model of a run (eval mode) and its ``run.json``, from the checkpoint or its folder.

    Heads regime: the backbone is rebuilt (:func:`build_model` with the run's seed), checked
    against the recorded weights fingerprint, and the checkpoint's heads are loaded. Finetune
    regime: the whole state dict is loaded.
    """
    given = Path(checkpoint)
    checkpoint = given / CHECKPOINT if given.is_dir() else given
    if not checkpoint.is_file():
        raise GeolossError(f"{given}: no such checkpoint"
                           + (f" (no {CHECKPOINT} in the folder)" if given.is_dir() else ""))
    info = read_run_info(checkpoint)
    state = load_checkpoint(checkpoint)["model"]
    model = build_model(info["backbone"], head=info.get("head", "posenet"),
                        freeze_backbone=info["regime"] == "heads",
                        seed=int(info.get("model_seed") or 0))
    if info["regime"] == "heads":
        if weights_fingerprint(model.backbone) != info["weights"]:
            raise GeolossError(f"{checkpoint}: the rebuilt {info['backbone']} backbone differs "
                               "from the one the heads were trained on")
        result = model.load_state_dict(state, strict=False)
        bad = [k for k in result.missing_keys if not k.startswith("backbone.")]
        if bad or result.unexpected_keys:
            raise GeolossError(f"{checkpoint}: not a heads checkpoint of this model "
                               f"(missing {bad[:3]}, unexpected {result.unexpected_keys[:3]})")
    else:
        try:
            model.load_state_dict(state)
        except RuntimeError as err:
            raise GeolossError(f"{checkpoint}: does not fit the model "
                               f"({str(err).splitlines()[0]})") from None
    return model.eval(), info


def train_heads(
    backbone: str | PoseRegressor,
    table: pd.DataFrame,
    config: TrainConfig | None,
    out_dir: str | Path,
    *,
    short_side: int = 256,
    crop: int = 224,
    n_crops: int = 1,
    extract_batch_size: int = 32,
    resume: bool = False,
    progress: bool = True,
    root: str | Path | None = None,
    loss: Any = None,
    head: str = "posenet",
    start_at_mean: bool = False,
) -> Path:
    """Train a model's heads on its frozen backbone's cached features; returns the checkpoint.

    ``backbone``: a name (the model is :func:`build_model` with ``config.seed``) or a
    :class:`~geoloss.models.PoseRegressor` (its heads are trained in place). The loss is
    ``config``'s (``config`` None: the thesis' :class:`~geoloss.train.TrainConfig`).
    Training-split features come from :func:`extract_features` (``n_crops`` crops per frame);
    ``out_dir`` gets the trainer's outputs and ``run.json``. ``head``: the head kind of a model
    built from a name. ``start_at_mean``: the regressors start at the mean training pose
    (:meth:`~geoloss.models.heads.PoseHeads.start_at`; position mean, chordal mean rotation).
    """
    config = config if config is not None else TrainConfig()
    if isinstance(backbone, str):
        model_seed: int | None = int(config.seed)
        model = build_model(backbone, head=head, seed=model_seed)
    else:
        model, model_seed = backbone, None
    info = {"regime": "heads", "backbone": model.backbone_name, "head": model.head_name,
            "start_at_mean": bool(start_at_mean),
            "model_seed": model_seed, "weights": weights_fingerprint(model.backbone),
            "dataset": table.attrs.get("root"), "short_side": int(short_side),
            "crop": int(crop), "n_crops": int(n_crops)}
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    write_run_info(out_dir, info, resume=resume)
    features = extract_features(model, table, "train", short_side, crop, extract_batch_size,
                                progress, n_crops=n_crops, seed=config.seed, root=root,
                                device=config.resolved_device())
    if start_at_mean:
        model.heads.start_at(features.p_N3.mean(0),
                             torch.from_numpy(chordal_mean(features.q_N4.numpy())).float())
    return train(HeadModel(model), features.feature_set(), config, out_dir, resume=resume,
                 progress=progress, loss=loss)


def train_finetune(
    backbone: str,
    table: pd.DataFrame,
    config: TrainConfig | None,
    out_dir: str | Path,
    *,
    short_side: int = 256,
    crop: int = 224,
    resume: bool = False,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    head: str = "posenet",
) -> Path:
    """Train the whole network (backbone and heads) on images with random crops; the checkpoint.

    Images: :func:`geoloss.features.pose_dataset` (the backbone's normalisation, a random
    ``crop`` of the frame resized to ``short_side``, drawn per epoch from ``config.seed``).
    The model is :func:`geoloss.features.build_model` with ``config.seed``, not frozen.
    """
    config = config if config is not None else TrainConfig()
    model = build_model(backbone, head=head, freeze_backbone=False, seed=config.seed)
    dataset = pose_dataset(table, backbone, True, short_side, crop, seed=config.seed,
                              cache_dir=cache_dir, progress=progress)
    info = {"regime": "finetune", "backbone": backbone, "head": model.head_name,
            "model_seed": int(config.seed), "dataset": table.attrs.get("root"),
            "short_side": int(short_side), "crop": int(crop), "n_crops": None}
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    write_run_info(out_dir, info, resume=resume)
    return train(model, ImageSet(dataset), config, out_dir, resume=resume, progress=progress)
