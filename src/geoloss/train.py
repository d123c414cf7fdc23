"""The trainer: Adam on a loss of :mod:`geoloss.losses`, atomic checkpoints, bit-exact resume.

``train(model, data, config, out_dir)`` runs ``config.iterations`` Adam steps (the thesis:
lr 1e-4, β1 0.9, β2 0.999, ε 1e-8, batch 75) of ``loss(p_hat, q_hat, p, q)`` where
``p_hat, q_hat = model(x)`` are the three regressors' outputs.

Randomness, one source each (DESIGN.md): the batch order of epoch ``e`` is a permutation drawn
from ``SeedSequence([seed, 1, e])`` (so it needs no saved state), the data's own augmentation is
seeded by ``seed`` and the epoch (:class:`geoloss.datasets.PoseDataset`), and dropout uses
torch's generator, seeded by ``seed + 2`` and saved in every checkpoint. A run killed at any
point and resumed from its last checkpoint therefore ends with bit-identical weights.

Outputs in ``out_dir``: ``checkpoint.pt`` (model, optimiser, step, torch RNG state; rewritten
atomically every ``checkpoint_every`` steps and at the end), ``log.jsonl`` (one line per step:
every loss term), ``config.json``.

Data: anything with ``len(data)`` and ``data.batch(indices, epoch) -> (x, p, q)`` tensors —
:class:`FeatureSet` (cached frozen-backbone features, the CPU regime) or :class:`ImageSet`
(images through :class:`~geoloss.datasets.PoseDataset`, the ``finetune`` regime).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from geoloss import losses
from geoloss.cache import atomic_write_bytes, remove_stale_temporaries
from geoloss.errors import GeolossError

CHECKPOINT = "checkpoint.pt"
LOG = "log.jsonl"
LR_SCHEDULES = ("constant", "cosine")


class BatchSource(Protocol):
    """What the trainer reads: ``len`` and ``batch(indices, epoch) -> (x, p, q)``."""

    def __len__(self) -> int: ...

    def batch(self, indices: np.ndarray, epoch: int) -> tuple[Any, Tensor, Tensor]: ...


@dataclass
class FeatureSet:
    """Cached backbone features with their poses: ``features`` N×… , ``p`` N×3, ``q`` N×4."""

    features: Tensor | Sequence[Tensor]
    p: Tensor
    q: Tensor

    def __len__(self) -> int:
        return len(self.p)

    def batch(self, indices: np.ndarray, epoch: int) -> tuple[Any, Tensor, Tensor]:
        idx = torch.as_tensor(indices, dtype=torch.long)
        if isinstance(self.features, Tensor):
            x = self.features[idx]
        else:  # several taps (e.g. for the auxiliary heads)
            x = tuple(f[idx] for f in self.features)
        return x, self.p[idx], self.q[idx]


class ImageSet:
    """Images of a :class:`~geoloss.datasets.PoseDataset`, stacked into batches."""

    def __init__(self, dataset: Any):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def batch(self, indices: np.ndarray, epoch: int) -> tuple[Any, Tensor, Tensor]:
        self.dataset.set_epoch(epoch)
        items = [self.dataset[int(i)] for i in indices]
        x = torch.stack([torch.as_tensor(it[0]) for it in items])
        p = torch.stack([torch.as_tensor(it[1]) for it in items])
        q = torch.stack([torch.as_tensor(it[2]) for it in items])
        return x, p, q


@dataclass
class TrainConfig:
    """Hyper-parameters of a run; defaults are the thesis' (REFERENCE.md §2)."""

    loss_id: int | str = 0
    loss_options: dict[str, Any] = field(default_factory=dict)
    iterations: int = 30_000
    batch_size: int = 75
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    seed: int = 0
    checkpoint_every: int = 500
    device: str = "auto"
    #: ``"constant"`` (the thesis) or ``"cosine"``: lr·½(1 + cos(π·step/iterations)), decayed to
    #: 0 at the last step (a function of the step alone, so resuming needs no scheduler state)
    lr_schedule: str = "constant"
    #: Adam's L2 penalty on the weights (0 = the thesis)
    weight_decay: float = 0.0

    def __post_init__(self) -> None:
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"TrainConfig.lr_schedule must be one of {LR_SCHEDULES}, "
                             f"got {self.lr_schedule!r}")
        if self.weight_decay < 0:
            raise ValueError(f"TrainConfig.weight_decay must be >= 0, got {self.weight_decay}")
        for name in ("iterations", "batch_size", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr}")

    def lr_at(self, step: int) -> float:
        """The learning rate of step ``step`` (0-based) under :attr:`lr_schedule`."""
        if self.lr_schedule == "cosine":
            return self.lr * 0.5 * (1.0 + math.cos(math.pi * step / self.iterations))
        return self.lr

    def resolved_device(self) -> torch.device:
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)


def batch_indices(n: int, batch_size: int, step: int, seed: int) -> tuple[np.ndarray, int]:
    """Indices of training step ``step`` and its epoch: epoch-wise permutations of ``range(n)``.

    Batches never straddle epochs (the last, short batch of an epoch is dropped when the epoch
    has at least one full batch), so step → (epoch, batch) is a fixed arithmetic map.
    """
    per_epoch = max(n // batch_size, 1)
    epoch, k = divmod(step, per_epoch)
    order = np.random.default_rng(np.random.SeedSequence([seed, 1, epoch])).permutation(n)
    size = min(batch_size, n)
    return order[k * size:(k + 1) * size], epoch


def _to(x: Any, device: torch.device) -> Any:
    if isinstance(x, Tensor):
        return x.to(device)
    return type(x)(_to(v, device) for v in x)


def _save_checkpoint(path: Path, model: nn.Module, optimizer: torch.optim.Optimizer,
                     step: int, config: TrainConfig, loss_fn: Any = None) -> None:
    buffer = io.BytesIO()
    torch.save({
        "step": step,
        "model": model.state_dict(),
        # a loss with parameters (learned weighting's s_x, s_q) is part of the state to resume
        "loss": loss_fn.state_dict() if isinstance(loss_fn, nn.Module) else None,
        "optimizer": optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "config": asdict(config),
    }, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """A checkpoint written by :func:`train`; one-line error naming the file if unreadable."""
    path = Path(path)
    try:
        return torch.load(path, map_location=map_location, weights_only=False)
    except FileNotFoundError:
        raise GeolossError(f"{path}: no such checkpoint") from None
    except Exception as err:  # a truncated or foreign file
        raise GeolossError(f"{path}: not a readable checkpoint ({type(err).__name__}: {err})") from None


def _truncate_log(path: Path, step: int) -> None:
    """Keep the log lines of steps < ``step`` (those after the checkpoint are redone)."""
    if not path.exists():
        return
    kept = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["step"] < step]
    atomic_write_bytes(path, "".join(ln + "\n" for ln in kept).encode())


def train(
    model: nn.Module, data: BatchSource, config: TrainConfig, out_dir: str | Path,
    resume: bool = False, progress: bool = True, loss: Any = None,
) -> Path:
    """Train ``model`` on ``data``; returns the final checkpoint's path (see module docs).

    ``resume=True`` continues from ``out_dir/checkpoint.pt`` if it exists (same config), else
    starts afresh. ``loss`` overrides ``losses.get(config.loss_id, **config.loss_options)``
    (e.g. a :class:`~geoloss.losses.LearnedWeighting`, whose parameters are then trained too).
    """
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)  # of a run killed while writing its checkpoint
    ckpt_path, log_path = out / CHECKPOINT, out / LOG
    device = config.resolved_device()
    loss_fn = loss if loss is not None else losses.get(config.loss_id, **config.loss_options)
    model.to(device)
    params = list(model.parameters())
    if isinstance(loss_fn, nn.Module):
        loss_fn.to(device)
        params += list(loss_fn.parameters())
    # the fused kernel: the same Adam update in one pass over the parameters, ~4× faster than
    # the per-tensor loop on a CPU (its last-bit rounding differs; runs are deterministic either way)
    optimizer = torch.optim.Adam(params, lr=config.lr, betas=config.betas, eps=config.eps,
                                 weight_decay=config.weight_decay, fused=True)

    start = 0
    if resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, device)
        saved = {k: v for k, v in state["config"].items() if k != "device"}
        wanted = {k: v for k, v in asdict(config).items() if k != "device"}
        if json.dumps(saved, sort_keys=True, default=str) != json.dumps(wanted, sort_keys=True, default=str):
            raise GeolossError(f"{ckpt_path}: was written with another config; not resuming")
        model.load_state_dict(state["model"])
        if isinstance(loss_fn, nn.Module) and state.get("loss") is not None:
            loss_fn.load_state_dict(state["loss"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        if state.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        start = int(state["step"])
        _truncate_log(log_path, start)
    else:
        torch.manual_seed(config.seed + 2)
        log_path.unlink(missing_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(config), indent=1, default=str))

    model.train()
    bar = tqdm(range(start, config.iterations), initial=start, total=config.iterations,
               desc=f"train (loss {config.loss_id})", disable=not progress, unit="it")
    with open(log_path, "a") as log:
        for step in bar:
            indices, epoch = batch_indices(len(data), config.batch_size, step, config.seed)
            x, p, q = _to(data.batch(indices, epoch), device)
            p_hat, q_hat = model(x)
            total, terms = loss_fn(p_hat, q_hat, p, q)
            if not torch.isfinite(total):
                raise GeolossError(f"{out}: loss became {total.item()} at step {step}")
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            for group in optimizer.param_groups:
                group["lr"] = config.lr_at(step)
            optimizer.step()
            record = {"step": step, "epoch": epoch, "loss": total.item()}
            record.update({k: float(v.detach()) for k, v in terms.items()})
            log.write(json.dumps(record) + "\n")
            if step % 50 == 0:
                bar.set_postfix(loss=f"{record['loss']:.3g}")
            done = step + 1
            if done % config.checkpoint_every == 0 or done == config.iterations:
                log.flush()
                _save_checkpoint(ckpt_path, model, optimizer, done, config, loss_fn)
    if start >= config.iterations and not ckpt_path.exists():
        _save_checkpoint(ckpt_path, model, optimizer, start, config, loss_fn)
    return ckpt_path


def read_log(out_dir: str | Path):
    """``log.jsonl`` of a run as a pandas DataFrame (one row per step)."""
    import pandas as pd

    return pd.read_json(Path(out_dir) / LOG, lines=True)
