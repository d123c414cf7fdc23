"""``geoloss train`` and ``geoloss evaluate``: a loss ID trained on a scene, a run evaluated.

``geoloss train`` turns its flags into one :class:`~geoloss.config.RunConfig` and executes it
(:func:`geoloss.regimes.train_run`): a named training regime (``--preset``, one of
:data:`geoloss.config.PRESETS`: ``cpu-shared``, the book's, by default; ``cpu``; ``thesis``),
with any flag given overriding its value. Regimes (``--regime``):

* ``heads`` (default, the CPU regime): the backbone is frozen, its features are extracted once
  and cached (:func:`geoloss.features.extract_features`), the three regressors are trained on
  them (:func:`geoloss.regimes.train_heads`);
* ``finetune``: the whole network is trained on images (:func:`geoloss.regimes.train_finetune`;
  a GPU job).

A run folder holds the trainer's ``checkpoint.pt``, ``log.jsonl``, ``config.json`` and
``run.json`` (the run's config and how to rebuild its model), which ``geoloss evaluate`` reads
(:func:`geoloss.regimes.load_run`). Default run folder:
``<data root>/runs/<scene>-<regime>-<backbone>-loss<ID>-seed<S>``; ``geoloss train`` holds its
PID lock (:func:`geoloss.train.run_lock`) while it works there, so a second training into the
same folder is refused instead of overwriting the first's log. torch-heavy modules (losses,
features, train, evaluate) are imported inside the commands, so that ``geoloss --help`` is fast.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from geoloss.argtypes import (
    add_regime_flags,
    device_arg,
    nonnegative_int,
    positive_int,
    regime_fields,
)
from geoloss.config import LEARNED, RunConfig
from geoloss.datasets import read_dataset
from geoloss.errors import GeolossError
from geoloss.paths import data_root

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["add_subcommand", "default_run_dir", "device_arg"]


def default_run_dir(dataset: str | Path, regime: str, backbone: str, loss_id: int | str,
                    seed: int) -> Path:
    """``<data root>/runs/<scene>-<regime>-<backbone>-loss<ID>-seed<S>`` (``6*`` → ``6star``)."""
    scene = Path(dataset).resolve().name or "scene"
    loss = str(loss_id).replace("*", "star")
    return data_root() / "runs" / f"{scene}-{regime}-{backbone}-loss{loss}-seed{seed}"


def _loss_options(args: argparse.Namespace) -> dict[str, Any]:
    from geoloss import losses

    options = {k: v for k, v in (("theta", args.theta), ("reduction", args.reduction))
               if v is not None}
    try:
        losses.build(args.loss, **options)
    except ValueError as err:
        raise GeolossError(str(err)) from None
    return options


def run_config(args: argparse.Namespace) -> RunConfig:
    """The :class:`~geoloss.config.RunConfig` of ``geoloss train``'s flags (one-line errors)."""
    from geoloss import losses

    if args.loss not in losses.IDS and args.loss not in (LEARNED, losses.REPROJECTION):
        raise GeolossError(f"unknown loss ID {args.loss!r}; known: {', '.join(losses.IDS)}, "
                           f"{LEARNED}, {losses.REPROJECTION}")
    fields = regime_fields(args)
    if args.iterations is None and args.loss in losses.IDS:  # ID 6*: 1.5× the preset's budget
        fields["iterations"] = round(fields["iterations"] * losses.IDS[args.loss].iterations
                                     / 30_000)
    try:
        return RunConfig(**{**fields, "dataset": str(Path(args.dataset).resolve()),
                            "n_crops": args.crops, "loss_id": args.loss,
                            "loss_options": _loss_options(args), "seed": args.seed,
                            "checkpoint_every": args.checkpoint_every})
    except ValueError as err:
        raise GeolossError(_as_flags(str(err))) from None


def _as_flags(message: str) -> str:
    """A :class:`RunConfig` error in the CLI's words: ``RunConfig.n_crops`` → ``--crops``."""
    flags = {"n_crops": "crops", "loss_id": "loss"}
    for name in sorted(RunConfig.__dataclass_fields__, key=len, reverse=True):
        flag = "--" + flags.get(name, name).replace("_", "-")
        message = message.replace(f"RunConfig.{name}", flag)
    return message


def _cmd_train(args: argparse.Namespace) -> int:
    from geoloss import regimes
    from geoloss.train import read_log, run_lock

    config = run_config(args)
    out = Path(args.out) if args.out else default_run_dir(args.dataset, config.regime,
                                                          config.backbone, args.loss, args.seed)
    if out.exists() and not out.is_dir():
        raise GeolossError(f"{out}: --out is a file, not a run folder")
    table = read_dataset(args.dataset)
    fresh = not out.exists()
    try:
        with run_lock(out):  # everything this run reads or writes in `out`, its log included
            there = {item.name for item in out.iterdir()}
            try:
                ckpt = regimes.train_run(config, out, table, resume=args.resume,
                                         progress=not args.quiet)
            except BaseException:
                # a run that failed or was interrupted before its first checkpoint leaves
                # nothing behind (its lock goes last, so that no other run starts in between)
                if not (out / "checkpoint.pt").exists():
                    _remove_new(out, there)
                raise
            log = read_log(out)
    finally:
        if fresh:  # the folder this run made for its lock, if nothing else is in it
            try:
                out.rmdir()
            except OSError:
                pass
    last = f", final loss {log['loss'].iloc[-1]:.4g}" if len(log) else ""
    print(f"{ckpt} (loss {args.loss}, {args.preset}: {config.regime}, {config.backbone}, "
          f"{config.head} head, {config.iterations} iterations{last})")
    return 0


def _remove_new(out: Path, there: set[str]) -> None:
    """Remove what a failed run made in ``out`` (entries not in ``there``; not the lock)."""
    from geoloss.train import LOCK

    for item in out.iterdir():
        if item.name in there or item.name == LOCK:
            continue
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item, ignore_errors=True)
        else:
            item.unlink(missing_ok=True)


def _format_summary(table: pd.DataFrame) -> str:
    shown = table.copy()
    for col in shown.columns:
        if col.startswith("within_"):
            shown[col] = (100 * shown[col]).map(lambda v: f"{v:.1f}%")
    shown["median_position_m"] = shown["median_position_m"].map(lambda v: f"{v:.3f}")
    shown["median_rotation_deg"] = shown["median_rotation_deg"].map(lambda v: f"{v:.2f}")
    return shown.to_string()


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from geoloss import evaluate as ev
    from geoloss import regimes

    frames, info = regimes.evaluate_run(args.checkpoint, args.dataset, args.split, args.batch_size,
                                        progress=not args.quiet)
    ckpt = Path(args.checkpoint)
    name = (ckpt if ckpt.is_dir() else ckpt.parent).resolve().name
    print(f"{name}: {info['regime']}, {info['backbone']}, split {args.split}")
    print(_format_summary(ev.summary_table({name: frames})), flush=True)
    if args.csv:  # after the summary: a bad --csv path does not cost the evaluation
        ev.write_csv(frames, args.csv)
    return 0


def add_subcommand(subparsers: Any) -> None:
    """Add ``geoloss train`` and ``geoloss evaluate`` to the CLI."""
    p = subparsers.add_parser("train", help="train a loss ID on a scene (heads or finetune)")
    p.add_argument("dataset", metavar="DATASET_PATH", help="scene folder (any layout)")
    p.add_argument("--loss", required=True,
                   help=f"loss ID of the thesis' table: 0-9 or 6*; {LEARNED}: learned weighting "
                        "(Kendall & Cipolla 2017); reprojection: their reprojection loss (Geometric "
                        "PoseNet; needs depth maps or a COLMAP model)")
    p.add_argument("--theta", choices=["view", "position"], default=None,
                   help="reading of the thesis' p in θ and α (default: the loss's, view)")
    p.add_argument("--reduction", choices=["batch_norm", "mean"], default=None,
                   help="batch reduction of the norms (default: the loss's, batch_norm)")
    add_regime_flags(p)
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--crops", type=positive_int, default=1,
                   help="heads regime: crops per training frame (1 = centre only)")
    p.add_argument("--checkpoint-every", type=positive_int, default=500)
    p.add_argument("--out", default=None, help="run folder (default: <data root>/runs/<name>)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the run folder's checkpoint (same settings)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_train)

    p = subparsers.add_parser("evaluate", help="median errors and threshold shares of a run")
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="checkpoint.pt or its run folder")
    p.add_argument("--dataset", default=None, help="scene folder (default: the run's)")
    p.add_argument("--split", choices=["test", "train", "all"], default="test")
    p.add_argument("--batch-size", type=positive_int, default=32)
    p.add_argument("--csv", default=None, help="also write the per-frame errors here")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_evaluate)

