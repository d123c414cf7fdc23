"""One description of a training run: :class:`RunConfig`, and the registries it names.

A run is fully described by one frozen :class:`RunConfig` — the data, the regime, the model
(backbone and head), the preprocessing, the loss and its options, the optimiser, the seed. The
same object is

* the **cache key** of a chapter's run (:meth:`RunConfig.key`, with the images' fingerprint),
* the **run.json** of a run folder (:meth:`RunConfig.to_dict` / :meth:`RunConfig.from_dict`;
  :func:`geoloss.regimes.load_run` rebuilds the model from it),
* what ``geoloss train`` builds from its flags, and
* the unit of a notebook's study (a list of configs, :func:`geoloss.experiments.regression.run_study`).

Regimes (:data:`REGIMES`): ``"heads"`` trains the regressors on cached features of a frozen
backbone (the CPU regime); ``"finetune"`` trains the whole network end to end on images (the
thesis' setting, a GPU job). :func:`geoloss.regimes.train_run` executes either.

This module imports no torch at import time, so the CLI can validate flags and print
``--help`` quickly (:func:`check_device` imports it when a device other than ``auto`` is named).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

__all__ = ["BACKBONES", "BETA_FREE", "HEADS", "LEARNED", "LR_SCHEDULES", "PRESETS", "REGIMES",
           "RESUMABLE", "RunConfig", "check_device", "preprocessing", "preset"]

REGIMES = ("heads", "finetune")
LR_SCHEDULES = ("constant", "cosine")
#: the final regressor kinds of :class:`geoloss.models.PoseRegressor`
HEADS = ("posenet", "spatial", "bayesian", "lstm", "shared")
#: the loss "ID" of Kendall & Cipolla's learned homoscedastic weighting (Geometric PoseNet,
#: :class:`geoloss.losses.LearnedWeighting`); its options are that class's arguments
LEARNED = "learned"
#: losses without β terms: their configs keep ``beta_scale`` 1 (ID 9 has no ‖q̂ − q‖ term, learned
#: weighting learns its own s_q, the reprojection loss has no rotation term)
BETA_FREE = ("9", LEARNED, "reprojection")

#: The named training regimes that chapters, profiles and the CLI refer to (``training: cpu-shared``,
#: ``geoloss train --preset thesis``): every :class:`RunConfig` field a regime fixes, in one place.
#:
#: * ``cpu-shared`` (the book's): the frozen EfficientNet-Lite0 map under one trunk that position
#:   and rotation both read (:class:`~geoloss.models.heads.SharedSpatialPoseHead`), so β and the
#:   rotation factor trade one error against the other. β is PoseNet's scaled by 0.003: at the
#:   thesis' β₃ = 500 the rotation term (a plain norm, so a pull of about β whatever the error)
#:   dominates the trunk and position starves (0.46 m on chapter 2.1's Chess against 0.23 m;
#:   chapter 2.2 draws the trade-off curve this value was read from).
#: * ``cpu``: the same optimiser on a head with separate position and rotation branches, the most
#:   accurate on this machine; each loss term trains its own branch and Adam divides a constant
#:   gradient scale out, so β and the rotation factor cannot act in it (``tests/test_weights_act.py``).
#: * ``thesis``: the thesis' Experiment 2.1 — GoogLeNet PoseNet fine-tuned end to end, Adam 1e-4,
#:   constant rate, no weight decay, 30 000 iterations (a GPU job; 2.3 ran 300 000).
PRESETS: dict[str, dict[str, Any]] = {
    "cpu-shared": {"regime": "heads", "backbone": "efficientnet-lite0", "head": "shared",
                   "beta_scale": 0.003, "lr": 1e-3, "lr_schedule": "cosine",
                   "weight_decay": 1e-4, "start_at_mean": True, "batch_size": 75,
                   "iterations": 600},
    "cpu": {"regime": "heads", "backbone": "efficientnet-lite0", "head": "spatial",
            "beta_scale": 1.0, "lr": 1e-3, "lr_schedule": "cosine", "weight_decay": 1e-4,
            "start_at_mean": True, "batch_size": 75, "iterations": 600},
    "thesis": {"regime": "finetune", "backbone": "googlenet", "head": "posenet",
               "beta_scale": 1.0, "lr": 1e-4, "lr_schedule": "constant", "weight_decay": 0.0,
               "start_at_mean": False, "batch_size": 75, "iterations": 30_000},
}

#: The backbones of :class:`geoloss.models.PoseRegressor` and their input normalisation
#: (``PoseDataset``'s ``mean`` in 0..255 units and ``scale``: image = (x − mean) · scale):
#: EfficientNet-Lite0 wants ``(x − 127) / 128`` (its ImageNet weights), GoogLeNet the thesis'
#: PoseNet input, the dataset's mean image subtracted.
BACKBONES: dict[str, dict[str, Any]] = {
    "efficientnet-lite0": {"mean": [127.0, 127.0, 127.0], "scale": 1.0 / 128.0},
    "googlenet": {"mean": "dataset", "scale": 1.0},
}

#: fields that say how a run is executed, not what it computes (a checkpoint interval does not
#: change the weights: resume is bit-exact), so they are not part of :meth:`RunConfig.key`
_EXECUTION = ("checkpoint_every",)
#: fields that may differ when a run is resumed: those, and the device (a run may move between
#: machines)
RESUMABLE = (*_EXECUTION, "device")


def preset(name: str) -> dict[str, Any]:
    """The fields of the training regime ``name`` (a copy of its :data:`PRESETS` entry); an
    unknown name is a ``ValueError`` listing the known ones."""
    if name not in PRESETS:
        raise ValueError(f"unknown training preset {name!r}; known: {', '.join(PRESETS)}")
    return dict(PRESETS[name])


def preprocessing(backbone: str) -> dict[str, Any]:
    """``{"mean": ..., "scale": ...}`` of ``backbone`` (:data:`BACKBONES`)."""
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; known: {', '.join(BACKBONES)}")
    return dict(BACKBONES[backbone])


def check_device(name: str) -> str:
    """``name`` if a run can execute on it here: ``auto``, ``cpu``, ``cuda``/``cuda:N`` (with a
    CUDA build and device), ``mps`` (where there); else ``ValueError`` saying why, in one line."""
    if name == "auto":
        return name
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"{name!r} is not a device (auto, cpu, cuda, cuda:N or mps)") from None
    if device.type == "cpu":
        return name
    if device.type == "cuda":
        if torch.version.cuda is None and getattr(torch.version, "hip", None) is None:
            raise ValueError(f"{name!r} is not available: this torch build has no CUDA (use cpu "
                             "or auto)")
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(f"{name!r} is not available: no CUDA device found (use cpu or auto)")
        if device.index is not None and device.index >= count:
            raise ValueError(f"{name!r} is not available: {count} CUDA device(s), cuda:0 to "
                             f"cuda:{count - 1}")
        return name
    if device.type == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"{name!r} is not available on this machine (use cpu or auto)")
        return name
    raise ValueError(f"{name!r}: runs execute on auto, cpu, cuda, cuda:N or mps")


def _plain(value: Any) -> Any:
    """JSON's view of a value: tuples become lists, mappings dicts (for comparing configs)."""
    return json.loads(json.dumps(value, default=str))


@dataclass(frozen=True)
class RunConfig:
    """Everything one training run depends on. Defaults are the thesis' (its Experiment 2.1 setup):
    Adam lr 1e-4, β 0.9/0.999, ε 1e-8, batch 75, 30 000 iterations, constant rate, PoseNet's
    pooled head. ``dataset``: the scene folder (None when the caller passes a table).
    """

    # data
    dataset: str | None = None
    # model
    regime: str = "heads"
    backbone: str = "efficientnet-lite0"
    #: ``"posenet"`` on the pooled features (the thesis), ``"spatial"`` on the unpooled 7×7 map
    #: (the CPU regime that localises; separate position and rotation branches), ``"shared"``
    #: (the same map, one trunk for both outputs: the regime where β and ω act), ``"bayesian"``,
    #: ``"lstm"``
    head: str = "posenet"
    #: heads regime: the regressors start at the mean training pose
    start_at_mean: bool = False
    # preprocessing
    short_side: int = 256
    crop: int = 224
    #: heads regime: crops per training frame cached (1 = the centre crop only)
    n_crops: int = 1
    # loss
    loss_id: str = "0"
    loss_options: Mapping[str, Any] = field(default_factory=dict)
    #: k in β_i → k·β_i for a loss with β terms (IDs 0–8; 1 = the thesis' β); losses without
    #: them (:data:`BETA_FREE`) keep 1, so their runs do not differ by it
    beta_scale: float = 1.0
    # optimiser
    iterations: int = 30_000
    batch_size: int = 75
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    #: ``"constant"`` (the thesis) or ``"cosine"``: lr·½(1 + cos(π·step/iterations)), decayed to
    #: 0 at the last step (a function of the step alone, so resuming needs no scheduler state)
    lr_schedule: str = "constant"
    #: Adam's L2 penalty on the weights (0 = the thesis)
    weight_decay: float = 0.0
    seed: int = 0
    # execution
    device: str = "auto"
    checkpoint_every: int = 500

    def __post_init__(self) -> None:
        object.__setattr__(self, "loss_id", str(self.loss_id))
        object.__setattr__(self, "loss_options", dict(self.loss_options))
        object.__setattr__(self, "betas", tuple(self.betas))
        object.__setattr__(self, "beta_scale",
                           1.0 if self.loss_id in BETA_FREE else float(self.beta_scale))
        if not self.beta_scale > 0:
            raise ValueError(f"RunConfig.beta_scale must be > 0, got {self.beta_scale}")
        choices = {"regime": REGIMES, "backbone": tuple(BACKBONES), "head": HEADS,
                   "lr_schedule": LR_SCHEDULES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"RunConfig.{name} must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        for name in ("iterations", "batch_size", "checkpoint_every", "short_side", "crop",
                     "n_crops"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"RunConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"RunConfig.lr must be > 0, got {self.lr}")
        if self.weight_decay < 0:
            raise ValueError(f"RunConfig.weight_decay must be >= 0, got {self.weight_decay}")
        if self.crop > self.short_side:
            raise ValueError(f"RunConfig.crop {self.crop} exceeds RunConfig.short_side {self.short_side}: "
                             "the crop is cut from the frame resized to its shorter side")
        if self.regime == "finetune" and self.n_crops != 1:
            raise ValueError("RunConfig.n_crops applies to the heads regime (finetune draws a "
                             "random crop per epoch)")

    # --- derived values ---------------------------------------------------------------------

    def lr_at(self, step: int) -> float:
        """The learning rate of step ``step`` (0-based) under :attr:`lr_schedule`."""
        if self.lr_schedule == "cosine":
            return self.lr * 0.5 * (1.0 + math.cos(math.pi * step / self.iterations))
        return self.lr

    def label(self) -> str:
        """``ID 6 (theta=position)``: the loss and its options (a study's cell, seeds pooled; the
        regime's fields, ``beta_scale`` among them, are the study's, not the cell's)."""
        opts = ", ".join(f"{k}={v}" for k, v in sorted(self.loss_options.items()))
        name = ("learned weighting" if self.loss_id == LEARNED else "reprojection loss"
                if self.loss_id == "reprojection" else f"ID {self.loss_id}")
        return name + (f" ({opts})" if opts else "")

    def for_loss(self, loss_id: str, seed: int | None = None, *, iterations: int | None = None,
                 beta_scale: float | None = None, **options: Any) -> RunConfig:
        """This config with another loss and its ``options`` (and seed, iterations, β scale)."""
        return replace(self, loss_id=str(loss_id), loss_options=dict(options),
                       seed=self.seed if seed is None else int(seed),
                       iterations=self.iterations if iterations is None else int(iterations),
                       beta_scale=self.beta_scale if beta_scale is None else float(beta_scale))

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> RunConfig:
        """The config of the training regime ``name`` (:data:`PRESETS`), with ``overrides``
        (any field: ``dataset``, ``iterations``, ``seed``, …)."""
        return cls(**{**preset(name), **overrides})

    # --- serialisation ----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON-ready values (what ``run.json`` and ``config.json`` hold)."""
        return _plain(asdict(self))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunConfig:
        """A config from :meth:`to_dict`'s output; unknown keys raise ``ValueError``."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"not RunConfig fields: {', '.join(unknown)}")
        return cls(**dict(values))

    def key(self) -> dict[str, Any]:
        """What the run's results depend on (:meth:`to_dict` without the execution fields and
        without the dataset's path: a cache key adds the images' own fingerprint instead)."""
        return {k: v for k, v in self.to_dict().items() if k not in (*_EXECUTION, "dataset")}

    def same_run(self, other: RunConfig) -> list[str]:
        """Fields in which ``other`` computes something else (empty: resuming is safe)."""
        a, b = self.to_dict(), other.to_dict()
        return sorted(k for k in a if k not in RESUMABLE and a[k] != b[k])
