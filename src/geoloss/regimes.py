"""The two training regimes of a :class:`~geoloss.config.RunConfig`, beside the trainer.

* ``heads`` (the CPU regime): the backbone is frozen, its taps over the training frames are
  extracted once and cached (:func:`geoloss.features.extract_features`), and the regressors are
  trained on them (:func:`train_heads`) — the final one alone for a loss of ``tab:lossforms``
  (the auxiliary ones share no parameter with it, so they cannot change its training; they keep
  their initial weights), all three for learned weighting;
* ``finetune`` (the thesis' setting): the whole network is trained on images with a random crop
  per epoch (:func:`train_finetune`; a GPU job).

:func:`train_run` executes either from the config alone. A run folder holds the trainer's
``checkpoint.pt``, ``log.jsonl`` and ``config.json``, and ``run.json`` (:data:`RUN_INFO`): the
config (:meth:`~geoloss.config.RunConfig.to_dict`) plus what rebuilding the model needs besides
it (``model_seed``; for a heads run the frozen backbone's ``weights`` fingerprint), which
:func:`load_run` and ``geoloss evaluate`` read. :func:`predict_split` evaluates a trained model
on a split the way its regime sees images.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from geoloss import models
from geoloss.cache import atomic_write_bytes
from geoloss.config import LEARNED, RESUMABLE, RunConfig
from geoloss.errors import GeolossError
from geoloss.features import HeadModel, extract_features, pose_dataset, weights_fingerprint
from geoloss.geometry import chordal_mean
from geoloss.models import PoseRegressor
from geoloss.train import CHECKPOINT, ImageSet, load_checkpoint, resolved_device, train

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["RANDOM_INIT", "RUN_INFO", "build_model", "check_pretrained", "evaluate_run", "load_run", "predict_split", "read_run_info", "run_config",
           "train_finetune", "train_heads", "train_run", "write_run_info"]

#: file in a run folder describing the run (its config) and how to rebuild its model
RUN_INFO = "run.json"
#: run.json keys besides the config's fields
_EXTRA = ("model_seed", "weights")


#: the seed of the heads regime's random training crops (``RunConfig.n_crops`` > 1): the crops
#: belong to the dataset's feature cache, drawn once, not per run — with the run's seed every run
#: extracted its own crops on one core (about 5 minutes for 2000 Lite0 crops) while the other
#: worker waited for the same cache entry
CROP_SEED = 0
#: ``$GEOLOSS_GOOGLENET_WEIGHTS`` set to this: train GoogLeNet from random weights on purpose
RANDOM_INIT = "random"


def check_pretrained(config: RunConfig) -> None:
    """Refuse to train on a GoogLeNet without ImageNet weights unless the user asked for it.

    No GoogLeNet weights ship with geoloss (EfficientNet-Lite0's do); PoseNet and the thesis
    start from pretrained weights, and a randomly initialised backbone trained for the thesis'
    iterations is another experiment, not theirs. ``$GEOLOSS_GOOGLENET_WEIGHTS`` names a
    torchvision ``googlenet`` state dict, or is ``random`` to train from random weights anyway.
    """
    if config.backbone != "googlenet":
        return
    weights = os.environ.get("GEOLOSS_GOOGLENET_WEIGHTS", "")
    if not weights:
        raise GeolossError(
            "training GoogLeNet needs its ImageNet weights, and none ship with geoloss: set "
            "GEOLOSS_GOOGLENET_WEIGHTS to a torchvision googlenet state dict you downloaded, or "
            f"to {RANDOM_INIT!r} to train from random weights on purpose")
    if weights != RANDOM_INIT and not Path(weights).is_file():
        raise GeolossError(f"GEOLOSS_GOOGLENET_WEIGHTS={weights}: no such file (a torchvision "
                           f"googlenet state dict, or {RANDOM_INIT!r})")


def build_model(config: RunConfig) -> PoseRegressor:
    """The model of ``config`` (:func:`geoloss.models.build`, initialised from ``config.seed``);
    its backbone frozen in the heads regime."""
    return models.build(config.backbone, head=config.head, seed=config.seed,
                        freeze_backbone=config.regime == "heads")


def write_run_info(out_dir: str | Path, info: dict[str, Any], resume: bool = False) -> Path:
    """Write ``out_dir/run.json``; on ``resume`` an existing one must agree (else GeolossError)."""
    path = Path(out_dir) / RUN_INFO
    if resume and path.is_file():
        old = read_run_info(out_dir)
        diff = sorted(k for k in set(old) | set(info)
                      if k not in RESUMABLE and old.get(k) != info.get(k))
        if diff:
            raise GeolossError(f"{path}: the run was started with other settings "
                               f"({', '.join(diff)}); not resuming")
    return atomic_write_bytes(path, (json.dumps(info, indent=1, sort_keys=True) + "\n").encode())


def read_run_info(run: str | Path) -> dict[str, Any]:
    """``run.json`` of a run folder (or of the folder of a checkpoint file), checked: a file
    that is no valid run description (an unknown backbone, a wrong type) is a one-line error
    naming it."""
    run = Path(run)
    path = (run if run.is_dir() else run.parent) / RUN_INFO
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise GeolossError(f"{path}: no such file (was the run made by `geoloss train`?)") from None
    except (OSError, ValueError) as err:
        raise GeolossError(f"{path}: unreadable run description ({err})") from None
    if not isinstance(info, dict) or "regime" not in info or "backbone" not in info:
        raise GeolossError(f"{path}: not a run description (no regime / backbone)")
    try:
        run_config(info)
    except (TypeError, ValueError) as err:
        raise GeolossError(f"{path}: not a valid run description ({err})") from None
    seed = info.get("model_seed")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
        raise GeolossError(f"{path}: not a valid run description (model_seed must be an "
                           f"integer or null, got {seed!r})")
    return info


def run_config(info: dict[str, Any]) -> RunConfig:
    """The :class:`~geoloss.config.RunConfig` of a ``run.json``."""
    return RunConfig.from_dict({k: v for k, v in info.items() if k not in _EXTRA})


def _run_info(config: RunConfig, table: pd.DataFrame, model: PoseRegressor,
              model_seed: int | None) -> tuple[RunConfig, dict[str, Any]]:
    if config.dataset is None and table.attrs.get("root"):
        config = replace(config, dataset=str(table.attrs["root"]))
    info = {**config.to_dict(), "model_seed": model_seed}
    if config.regime == "heads":
        info["weights"] = weights_fingerprint(model.backbone)
    return config, info


def train_heads(config: RunConfig, table: pd.DataFrame, out_dir: str | Path, *,
                model: PoseRegressor | None = None, extract_batch_size: int = 32,
                resume: bool = False, progress: bool = True,
                root: str | Path | None = None) -> Path:
    """Train a model's heads on its frozen backbone's cached features; returns the checkpoint.

    ``model``: default :func:`build_model` of ``config``; a given
    :class:`~geoloss.models.PoseRegressor` has its heads trained in place (its backbone must be
    ``config.backbone``). Training-split features come from
    :func:`~geoloss.features.extract_features` (``config.n_crops`` crops per frame). With
    ``config.start_at_mean`` the regressors start at the mean training pose
    (:meth:`~geoloss.models.heads.PoseHeads.start_at`; position mean, chordal mean rotation).
    The final regressor trains alone unless the loss is learned weighting (module docs).
    """
    if config.regime != "heads":
        raise ValueError(f"train_heads runs the heads regime, not {config.regime!r}")
    model_seed = None if model is not None else int(config.seed)
    check_pretrained(config)
    model = model if model is not None else build_model(config)
    if model.backbone_name != config.backbone:
        raise ValueError(f"the model's backbone is {model.backbone_name}, the config's "
                         f"{config.backbone}")
    config, info = _run_info(config, table, model, model_seed)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    write_run_info(out_dir, info, resume=resume)
    features = extract_features(model, table, "train", config.short_side, config.crop,
                                extract_batch_size, progress, n_crops=config.n_crops,
                                seed=CROP_SEED, root=root, device=resolved_device(config))
    if config.start_at_mean:
        model.heads.start_at(features.p_N3.mean(0),
                             torch.from_numpy(chordal_mean(features.q_N4.numpy())).float())
    # On a frozen backbone the auxiliary regressors share no parameter with the final one, and
    # every loss of tab:lossforms is a sum of per-regressor terms and terms of the final one: the
    # auxiliary regressors cannot change how the final regressor (the one evaluated) trains, and
    # would cost a third of every step. Learned weighting couples them (s_x, s_q): all three train.
    final_only = config.loss_id != LEARNED
    data = features.feature_set()
    if final_only:
        # the final regressor reads the last tap alone: the batches skip the auxiliary taps, and
        # the float16 map is widened once here instead of at every step (same values, same
        # memory layout, so the same numbers; about 15 % of a step)
        n = len(data)
        empty = torch.empty(n, 0)
        data = replace(data, features=(empty, empty, data.features[2].float()))
    return train(HeadModel(model, final_only=final_only), data, config,
                 out_dir, resume=resume, progress=progress, final_regressor_only=final_only)


def train_finetune(config: RunConfig, table: pd.DataFrame, out_dir: str | Path, *,
                   resume: bool = False, progress: bool = True,
                   cache_dir: str | Path | None = None) -> Path:
    """Train the whole network (backbone and heads) on images with random crops; the checkpoint.

    Images: :func:`~geoloss.features.pose_dataset` (the backbone's normalisation, a random
    ``config.crop`` of the frame resized to ``config.short_side``, drawn per epoch from
    ``config.seed``). The model is :func:`build_model` of ``config``.
    """
    if config.regime != "finetune":
        raise ValueError(f"train_finetune runs the finetune regime, not {config.regime!r}")
    check_pretrained(config)
    model = build_model(config)
    dataset = pose_dataset(table, config.backbone, True, config.short_side, config.crop,
                           seed=config.seed, cache_dir=cache_dir, progress=progress)
    config, info = _run_info(config, table, model, int(config.seed))
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    write_run_info(out_dir, info, resume=resume)
    return train(model, ImageSet(dataset), config, out_dir, resume=resume, progress=progress)


def train_run(config: RunConfig, out_dir: str | Path, table: pd.DataFrame | None = None, *,
              resume: bool = False, progress: bool = True) -> Path:
    """Train the run ``config`` describes (either regime) into ``out_dir``; the checkpoint.
    ``table``: the dataset, if already read (default: ``read_dataset(config.dataset)``)."""
    if table is None:
        if not config.dataset:
            raise GeolossError("the run config names no dataset and no table was given")
        from geoloss.datasets import read_dataset

        table = read_dataset(config.dataset)
    if config.regime == "heads":
        return train_heads(config, table, out_dir, resume=resume, progress=progress)
    return train_finetune(config, table, out_dir, resume=resume, progress=progress)


def load_run(checkpoint: str | Path) -> tuple[PoseRegressor, dict[str, Any]]:
    """The full model of a run (eval mode) and its ``run.json``, from the checkpoint or its folder.

    Heads regime: the backbone is rebuilt (:func:`geoloss.models.build` with the run's
    ``model_seed``), checked against the recorded weights fingerprint, and the checkpoint's heads
    are loaded. Finetune regime: the whole state dict is loaded.
    """
    given = Path(checkpoint)
    checkpoint = given / CHECKPOINT if given.is_dir() else given
    if not checkpoint.is_file():
        raise GeolossError(f"{given}: no such checkpoint"
                           + (f" (no {CHECKPOINT} in the folder)" if given.is_dir() else ""))
    info = read_run_info(checkpoint)
    state = load_checkpoint(checkpoint)["model"]
    model = models.build(info["backbone"], head=info.get("head", "posenet"),
                         freeze_backbone=info["regime"] == "heads",
                         seed=int(info.get("model_seed") or 0))
    if info["regime"] == "heads":
        if weights_fingerprint(model.backbone) != info.get("weights"):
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


def predict_split(model: PoseRegressor, config: RunConfig, table: pd.DataFrame, split: str, *,
                  batch_size: int = 32, progress: bool = False,
                  root: str | Path | None = None, mc_samples: int | None = None) -> pd.DataFrame:
    """Per-frame predictions and errors (:func:`geoloss.evaluate.predict`) of a trained model on
    ``split`` (``"test"``, ``"novel"``, ``"train"``, ``"all"``): a heads run on the split's cached
    centre-crop features, a finetune run on the centre crops of the images.

    ``mc_samples``: predict as Bayesian PoseNet, the mean of that many MC-dropout passes
    (:class:`~geoloss.models.MCDropoutPredictor`; seed with ``torch.manual_seed``), and add the
    per-frame uncertainties ``position_uncertainty_m2`` and ``rotation_uncertainty``."""
    from geoloss import evaluate
    from geoloss.models.regressor import MCDropoutPredictor

    if config.regime == "heads":
        data: Any = extract_features(model, table, split, config.short_side, config.crop,
                                     batch_size, progress, root=root)
    else:
        cache = Path(root) / "frames" if root is not None else None
        data = pose_dataset(table, config.backbone, False, config.short_side, config.crop,
                            split=split, cache_dir=cache, progress=progress)
    mask = (table["split"] == split).to_numpy() if split != "all" else slice(None)
    images = [str(i) for i in table["image"].to_numpy()[mask]]
    predictor = MCDropoutPredictor(model, mc_samples) if mc_samples else model
    with torch.no_grad():
        frames = evaluate.predict(predictor, data, batch_size=batch_size, images=images)
    if mc_samples:
        frames["position_uncertainty_m2"] = torch.cat(predictor.p_uncertainty).numpy()
        frames["rotation_uncertainty"] = torch.cat(predictor.q_uncertainty).numpy()
    return frames


def evaluate_run(checkpoint: str | Path, dataset: str | Path | None = None, split: str = "test",
                 batch_size: int = 32, progress: bool = False,
                 root: str | Path | None = None) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Per-frame predictions and errors of a run folder (or checkpoint) on a split
    (:func:`predict_split`), and its ``run.json``. ``dataset``: the scene folder (default: the
    run's)."""
    from geoloss.datasets import read_dataset

    model, info = load_run(checkpoint)
    path = dataset if dataset is not None else info.get("dataset")
    if not path:
        raise GeolossError(f"{checkpoint}: the run records no dataset; pass --dataset")
    table = read_dataset(path)
    if split != "all" and not (table["split"] == split).any():
        raise GeolossError(f"{path}: no {split!r} frames")
    frames = predict_split(model, run_config(info), table, split, batch_size=batch_size,
                           progress=progress, root=root)
    return frames, info
