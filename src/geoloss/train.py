"""The trainer: Adam on a loss of :mod:`geoloss.losses`, atomic checkpoints, bit-exact resume.

``train(model, data, config, out_dir)`` runs ``config.iterations`` Adam steps (the thesis:
lr 1e-4, β1 0.9, β2 0.999, ε 1e-8, batch 75) of ``loss(p_hat, q_hat, p, q)`` where
``p_hat, q_hat = model(x)`` are the three regressors' outputs. ``config`` is the run's
:class:`~geoloss.config.RunConfig` (the trainer reads its loss, optimiser, seed and device; the
model and data are built by :mod:`geoloss.regimes`).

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
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from geoloss import losses
from geoloss.cache import atomic_write_bytes, remove_stale_temporaries
from geoloss.config import RunConfig
from geoloss.errors import GeolossError

CHECKPOINT = "checkpoint.pt"
LOG = "log.jsonl"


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


def resolved_device(config: RunConfig) -> torch.device:
    """``config.device`` as a torch device (``"auto"``: CUDA when there, else the CPU)."""
    if config.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(config.device)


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
                     step: int, config: RunConfig, loss_fn: Any = None) -> None:
    buffer = io.BytesIO()
    torch.save({
        "step": step,
        "model": model.state_dict(),
        # a loss with parameters (learned weighting's s_x, s_q) is part of the state to resume
        "loss": loss_fn.state_dict() if isinstance(loss_fn, nn.Module) else None,
        "optimizer": optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "config": config.to_dict(),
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
    model: nn.Module, data: BatchSource, config: RunConfig, out_dir: str | Path,
    resume: bool = False, progress: bool = True, final_regressor_only: bool = False,
) -> Path:
    """Train ``model`` on ``data``; returns the final checkpoint's path (see module docs).

    ``resume=True`` continues from ``out_dir/checkpoint.pt`` if it exists (same config), else
    starts afresh. The loss is ``losses.build(config.loss_id, **config.loss_options)``; one
    with parameters (:class:`~geoloss.losses.LearnedWeighting`: s_x, s_q) is trained too, and
    its parameters are saved in the checkpoint and restored on resume. ``final_regressor_only``:
    ``model`` returns the final regressor alone and the loss is
    :meth:`~geoloss.losses.Loss.final_regressor` (a formulation of ``tab:lossforms``, not
    learned weighting, whose s_x, s_q couple the regressors).
    """
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)  # of a run killed while writing its checkpoint
    ckpt_path, log_path = out / CHECKPOINT, out / LOG
    device = resolved_device(config)
    loss_fn = losses.build(config.loss_id, **config.loss_options)
    if final_regressor_only:
        if not isinstance(loss_fn, losses.Loss):
            raise ValueError(f"loss {config.loss_id!r} couples the regressors; it cannot train "
                             "the final one alone")
        loss_fn = loss_fn.final_regressor()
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
        try:
            differ = config.same_run(RunConfig.from_dict(state["config"]))
        except (TypeError, ValueError):  # a checkpoint of an older layout
            differ = ["config"]
        if differ:
            raise GeolossError(f"{ckpt_path}: was written with another config "
                               f"({', '.join(differ)}); not resuming")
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
    (out / "config.json").write_text(json.dumps(config.to_dict(), indent=1))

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
