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
every loss term), ``config.json``. A checkpoint holds tensors and plain values only (dicts,
lists, numbers, strings), and :func:`load_checkpoint` reads it with ``weights_only=True``: a file
that needs more (a pickled object, which could run code when loaded) is refused. A run that
diverges (a non-finite loss, a non-finite parameter after an update, or non-finite predictions
at a checkpoint) stops with a one-line error naming the step, and no checkpoint of it is
written. :func:`run_lock` keeps two trainings out of one run folder.

Data: anything with ``len(data)`` and ``data.batch(indices, epoch) -> (x, p, q)`` tensors —
:class:`FeatureSet` (cached frozen-backbone features, the CPU regime) or :class:`ImageSet`
(images through :class:`~geoloss.datasets.PoseDataset`, the ``finetune`` regime). A loss that
projects scene points (:class:`~geoloss.losses.ReprojectionLoss`, ``needs_points``) also gets
``data.scene_points(indices, n_points) -> (X_BM3, valid_BM)``, the batch's points (fixed per
frame, so resuming stays bit-exact); no other loss is called differently.
"""

from __future__ import annotations

import fcntl
import io
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from geoloss import losses
from geoloss.cache import _alive, atomic_write_bytes, remove_stale_temporaries
from geoloss.config import RunConfig, check_device
from geoloss.errors import GeolossError
from geoloss.models.layers import load_plain

CHECKPOINT = "checkpoint.pt"
#: what to try when a run finds the disk full: checkpoints go to the run folder, not the cache
RUN_DISK_HINT = "free some space or give --out a folder on another disk"
LOG = "log.jsonl"
#: the PID lock file of a run folder being trained (:func:`run_lock`)
LOCK = "train.lock"


class BatchSource(Protocol):
    """What the trainer reads: ``len`` and ``batch(indices, epoch) -> (x, p, q)``."""

    def __len__(self) -> int: ...

    def batch(self, indices: np.ndarray, epoch: int) -> tuple[Any, Tensor, Tensor]: ...


def _no_points(what: str) -> GeolossError:
    return GeolossError(f"the reprojection loss needs scene points, and {what} has none (train "
                        "through geoloss.regimes, whose data carry them: a dataset with depth "
                        "maps or a COLMAP model)")


@dataclass
class FeatureSet:
    """Cached backbone features with their poses: ``features`` N×… , ``p`` N×3, ``q`` N×4.

    ``points``: where the frames' scene points come from (a
    :class:`~geoloss.datasets.torchdata.ScenePoints`), ``rows`` the table row of each feature
    row; both only for the reprojection loss (:meth:`scene_points`)."""

    features: Tensor | Sequence[Tensor]
    p: Tensor
    q: Tensor
    points: Any = field(default=None, repr=False, compare=False)
    rows: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.p)

    def scene_points(self, indices: np.ndarray, n_points: int) -> tuple[Tensor, Tensor]:
        """``(X_BM3, valid_BM)``: ``n_points`` scene points of each frame of the batch."""
        if self.points is None or self.rows is None:
            raise _no_points("this feature set")
        X, valid = self.points.of(self.rows[np.asarray(indices)], n_points)
        return torch.from_numpy(X), torch.from_numpy(valid)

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

    def scene_points(self, indices: np.ndarray, n_points: int) -> tuple[Tensor, Tensor]:
        """``(X_BM3, valid_BM)``: ``n_points`` scene points of each image of the batch."""
        points = getattr(self.dataset, "points", None)
        if points is None:
            raise _no_points("this image set")
        X, valid = points.of(self.dataset.rows[np.asarray(indices)], n_points)
        return torch.from_numpy(X), torch.from_numpy(valid)


def resolved_device(config: RunConfig) -> torch.device:
    """``config.device`` as a torch device (``"auto"``: CUDA when there, else the CPU); a device
    that is not one, or not on this machine, is a one-line error."""
    if config.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(check_device(config.device))
    except ValueError as err:
        raise GeolossError(f"device {err}") from None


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
    atomic_write_bytes(path, buffer.getvalue(), what=f"the checkpoint of step {step}",
                       hint=RUN_DISK_HINT)


def _first_line(err: BaseException) -> str:
    lines = [ln for ln in str(err).splitlines() if ln.strip()]
    return lines[0] if lines else type(err).__name__


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """A checkpoint written by :func:`train`; one-line error naming the file if unreadable.

    Read with ``weights_only=True`` (:func:`geoloss.models.layers.load_plain`: tensors and plain
    containers only; unpickling anything else could run the file's code, so such a file is
    refused), and refused too when it is not a checkpoint of :func:`train` (not a dict with the
    model's tensors) or its weights are not finite.
    """
    path = Path(path)
    state = load_plain(path, "checkpoint", map_location)
    model = state.get("model") if isinstance(state, dict) else None
    if not isinstance(model, Mapping) or not all(isinstance(k, str) and isinstance(v, Tensor)
                                                 for k, v in model.items()):
        kind = "a dict without the model's tensors" if isinstance(state, dict) else \
            f"a {type(state).__name__}"
        raise GeolossError(f"{path}: not a geoloss checkpoint ({kind}; expected a dict whose "
                           "'model' maps names to tensors)")
    bad = next((k for k, v in model.items() if v.is_floating_point() and not v.isfinite().all()),
               None)
    if bad is not None:
        raise GeolossError(f"{path}: the weights are not finite ({bad} holds inf or NaN): the run "
                           "diverged; retrain it (e.g. with a lower --lr)")
    return state


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


@contextmanager
def run_lock(out_dir: str | Path) -> Iterator[Path]:
    """Hold ``out_dir/train.lock`` (:data:`LOCK`, holding this process' PID) within the block.

    The file is created atomically (``O_CREAT | O_EXCL``) and ``flock``-ed while held. A lock
    whose process is gone (SIGKILL, power loss: its flock went with it, whatever became of its
    PID) is taken over; the lock is removed at the end of the block, also on an error. A folder
    locked by a live process is a one-line GeolossError naming the folder and that process' PID.
    """
    out = Path(out_dir)
    lock = out / LOCK
    try:
        fd = _acquire(out, lock)
    except GeolossError:
        raise
    except OSError as err:  # under a file, no permission, a read-only filesystem
        raise GeolossError(f"{lock}: cannot lock the run folder ({err.strerror or err})") from None
    try:
        yield lock
    finally:
        try:  # unlink only our own file (not one another process made after ours was removed)
            if os.stat(lock).st_ino == os.fstat(fd).st_ino:
                lock.unlink()
        except FileNotFoundError:
            pass
        os.close(fd)  # releases the flock


def _acquire(out: Path, lock: Path) -> int:
    """The open, flock-ed descriptor of ``lock``, now holding our PID (see :func:`run_lock`)."""
    for _ in range(100):  # a retry follows a lock released under us: a few at most
        out.mkdir(parents=True, exist_ok=True)  # (again: a failed run may have removed it)
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o644)
        except FileNotFoundError:  # the folder went away meanwhile
            continue
        except FileExistsError:
            try:
                fd = os.open(lock, os.O_RDWR)
            except FileNotFoundError:  # released meanwhile
                continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            held = False
        except BlockingIOError:
            held = True
        except OSError:  # a filesystem without flock: the recorded PID's liveness decides
            pid = _read_pid(lock)
            held = pid is not None and pid != os.getpid() and _alive(pid)
        if held:
            os.close(fd)
            pid = _read_pid(lock)
            who = f"PID {pid}" if pid is not None else "another process"
            raise GeolossError(f"{out}: the run folder is in use by another `geoloss train` "
                               f"({who}); wait for it to finish or pass another --out")
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # its holder removed it while we opened it: start over
            os.close(fd)
            continue
        # ours: a new lock, or a stale one taken over
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd
    raise GeolossError(f"{out}: could not lock the run folder ({LOCK} keeps changing)")


def _truncate_log(path: Path, step: int) -> None:
    """Keep the log lines of steps < ``step`` (those after the checkpoint are redone)."""
    if not path.exists():
        return
    steps = ((ln, _log_step(ln)) for ln in path.read_text().splitlines())
    kept = [ln for ln, at in steps if at is not None and at < step]
    atomic_write_bytes(path, "".join(ln + "\n" for ln in kept).encode())


def _log_step(line: str) -> int | None:
    """The step of a log line; None for a line cut short (a run killed while writing it: the log
    is flushed before every checkpoint, so such a line is after the checkpoint, and redone)."""
    try:
        record = json.loads(line)
        return int(record["step"])
    except (ValueError, TypeError, KeyError):
        return None


def _diverged(out: Path, step: int, what: str) -> GeolossError:
    return GeolossError(f"{out}: {what} at step {step}: the run diverged (try a lower --lr); "
                        "no checkpoint of it is written")


#: steps between the checks that every updated weight is finite (and before every checkpoint)
NONFINITE_EVERY = 25


def _first_nonfinite(named: list[tuple[str, Tensor]]) -> str | None:
    """The name of the first tensor of ``named`` holding inf or NaN (one sync when all are finite)."""
    if not named or bool(torch.stack([t.detach().isfinite().all() for _, t in named]).all()):
        return None
    return next(name for name, t in named if not bool(t.detach().isfinite().all()))


def _predicts_finitely(model: nn.Module, x: Any) -> bool:
    """Whether ``model``'s poses of the batch ``x`` are finite (eval mode, no gradient: no RNG
    drawn and no state changed, so a resumed run stays bit-exact)."""
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            outputs = model(x)
    finally:
        model.train(was_training)
    flat: list[Tensor] = []
    stack = list(outputs)
    while stack:
        item = stack.pop()
        if isinstance(item, Tensor):
            flat.append(item)
        else:
            stack.extend(item)
    return all(bool(t.isfinite().all()) for t in flat)


def train(
    model: nn.Module, data: BatchSource, config: RunConfig, out_dir: str | Path,
    resume: bool = False, progress: bool = True, final_regressor_only: bool = False,
) -> Path:
    """Train ``model`` on ``data``; returns the final checkpoint's path (see module docs).

    ``resume=True`` continues from ``out_dir/checkpoint.pt`` if it exists (same config), else
    starts afresh. The loss is ``losses.build(config.loss_id, config.beta_scale,
    **config.loss_options)``; one with parameters (:class:`~geoloss.losses.LearnedWeighting`:
    s_x, s_q) is trained too, and its parameters are saved in the checkpoint and restored on resume. ``final_regressor_only``:
    ``model`` returns the final regressor alone and the loss is
    :meth:`~geoloss.losses.Loss.final_regressor` (a formulation of ``tab:lossforms``, not
    learned weighting, whose s_x, s_q couple the regressors). A loss with ``needs_points``
    (the reprojection loss) is passed ``points=data.scene_points(indices, loss.n_points)``.
    """
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)  # of a run killed while writing its checkpoint
    ckpt_path, log_path = out / CHECKPOINT, out / LOG
    device = resolved_device(config)
    loss_fn = losses.build(config.loss_id, config.beta_scale, **config.loss_options)
    if final_regressor_only:
        if not hasattr(loss_fn, "final_regressor"):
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
    # what an update changes, checked after each one (the heads regime's are small)
    trained = [(n, t) for n, t in model.named_parameters() if t.requires_grad]
    if isinstance(loss_fn, nn.Module):
        trained += [(f"loss.{n}", t) for n, t in loss_fn.named_parameters() if t.requires_grad]

    start = 0
    if resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, device)
        try:
            differ = config.same_run(RunConfig.from_dict(state["config"]))
        except (KeyError, TypeError, ValueError):  # a checkpoint of an older layout
            differ = ["config"]
        if differ:
            raise GeolossError(f"{ckpt_path}: was written with another config "
                               f"({', '.join(differ)}); not resuming")
        try:
            model.load_state_dict(state["model"])
            if isinstance(loss_fn, nn.Module) and state.get("loss") is not None:
                loss_fn.load_state_dict(state["loss"])
            optimizer.load_state_dict(state["optimizer"])
            torch.set_rng_state(state["torch_rng"])
            if state.get("cuda_rng") is not None and torch.cuda.is_available():
                torch.cuda.set_rng_state_all(state["cuda_rng"])
            start = int(state["step"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:  # a foreign or edited file
            raise GeolossError(f"{ckpt_path}: not a checkpoint this run can resume from "
                               f"({type(err).__name__}: {_first_line(err)})") from None
        _truncate_log(log_path, start)
    else:
        torch.manual_seed(config.seed + 2)
        log_path.unlink(missing_ok=True)
    atomic_write_bytes(out / "config.json", json.dumps(config.to_dict(), indent=1).encode())

    # only a loss that projects scene points reads them (every other loss is called as before)
    needs_points = bool(getattr(loss_fn, "needs_points", False))
    if needs_points and not hasattr(data, "scene_points"):
        raise _no_points(f"the data ({type(data).__name__})")

    model.train()
    bar = tqdm(range(start, config.iterations), initial=start, total=config.iterations,
               desc=f"train (loss {config.loss_id})", disable=not progress, unit="it")
    with open(log_path, "a") as log:
        for step in bar:
            indices, epoch = batch_indices(len(data), config.batch_size, step, config.seed)
            x, p, q = _to(data.batch(indices, epoch), device)
            p_hat, q_hat = model(x)
            if needs_points:
                points = _to(data.scene_points(indices, loss_fn.n_points), device)
                total, terms = loss_fn(p_hat, q_hat, p, q, points=points)
            else:
                total, terms = loss_fn(p_hat, q_hat, p, q)
            if not torch.isfinite(total):
                raise _diverged(out, step, f"the loss became {total.item()}")
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            for group in optimizer.param_groups:
                group["lr"] = config.lr_at(step)
            optimizer.step()
            done = step + 1
            checkpoint_now = done % config.checkpoint_every == 0 or done == config.iterations
            # only what this step updated: a frozen or idle tensor (the auxiliary heads when the
            # final regressor trains alone: 4 M floats) cannot have changed, and was checked on
            # load. Every NONFINITE_EVERY steps and before every checkpoint (so none holds inf or
            # NaN): the check cost 5 of a step's 34 ms on the book's head; between checks a
            # weight gone inf or NaN makes the next step's loss so, which stops the run as well
            if checkpoint_now or step % NONFINITE_EVERY == 0:
                bad = _first_nonfinite([(n, t) for n, t in trained if t.grad is not None])
                if bad is not None:
                    raise _diverged(out, step, f"the update made {bad} inf or NaN")
            record = {"step": step, "epoch": epoch, "loss": total.item()}
            record.update({k: float(v.detach()) for k, v in terms.items()})
            log.write(json.dumps(record) + "\n")
            if step % 50 == 0:
                bar.set_postfix(loss=f"{record['loss']:.3g}")
            if checkpoint_now:
                # finite but huge weights (lr 1e30) overflow in the forward pass: the next
                # step's loss would show it, but this checkpoint must not keep them
                if not _predicts_finitely(model, x):
                    raise _diverged(out, step, "the model's predictions became inf or NaN")
                log.flush()
                _save_checkpoint(ckpt_path, model, optimizer, done, config, loss_fn)
    if start >= config.iterations and not ckpt_path.exists():
        _save_checkpoint(ckpt_path, model, optimizer, start, config, loss_fn)
    return ckpt_path


def read_log(out_dir: str | Path):
    """``log.jsonl`` of a run as a pandas DataFrame (one row per step)."""
    import pandas as pd

    return pd.read_json(Path(out_dir) / LOG, lines=True)
