"""Argument types of the command line: a bad value is a one-line usage error (exit 2) before
anything runs or is written, not a traceback from deep inside a step.

>>> import argparse
>>> p = argparse.ArgumentParser(prog="geoloss train")
>>> _ = p.add_argument("--batch-size", type=positive_int)
>>> p.parse_args(["--batch-size", "0"])  # doctest: +SKIP
geoloss train: error: argument --batch-size: 0 is not a positive integer
"""

from __future__ import annotations

import argparse

from geoloss.config import BACKBONES, HEADS, LR_SCHEDULES, PRESETS, REGIMES, check_device, preset

__all__ = ["add_regime_flags", "device_arg", "nonnegative_float", "nonnegative_int", "positive_float",
           "positive_int", "regime_fields"]


def positive_int(text: str) -> int:
    """An integer ≥ 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not a positive integer")
    return value


def nonnegative_int(text: str) -> int:
    """An integer ≥ 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{value} is not a positive number")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number ≥ 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{value} is not a non-negative number")
    return value


def device_arg(text: str) -> str:
    """``--device``: a device this machine has (:func:`geoloss.config.check_device`), checked
    when the flags are parsed, before anything runs."""
    try:
        return check_device(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


#: the flags of :func:`add_regime_flags` that override a preset's field (flag dest → field)
_REGIME_FLAGS = {"regime": "regime", "backbone": "backbone", "head": "head",
                 "beta_scale": "beta_scale", "lr": "lr", "lr_schedule": "lr_schedule",
                 "weight_decay": "weight_decay", "start_at_mean": "start_at_mean",
                 "batch_size": "batch_size", "iterations": "iterations",
                 "short_side": "short_side", "crop": "crop", "device": "device"}


def add_regime_flags(p: argparse.ArgumentParser) -> None:
    """``--preset`` and the flags that override its fields (each defaults to the preset's), for
    ``geoloss train`` and ``geoloss benchmark``."""
    p.add_argument("--preset", choices=list(PRESETS), default="cpu-shared",
                   help="named training regime: cpu-shared (the book's: frozen EfficientNet-Lite0, "
                        "one trunk both outputs read, β × 0.003), cpu (two branches: the most "
                        "accurate, β cannot act), thesis (GoogLeNet fine-tuned, Adam 1e-4, "
                        "30 000 iterations); the flags below override its values")
    p.add_argument("--iterations", type=positive_int, default=None,
                   help="training steps (default: the preset's; ID 6* trains 1.5× as long)")
    p.add_argument("--batch-size", type=positive_int, default=None)
    p.add_argument("--lr", type=positive_float, default=None, help="Adam learning rate")
    p.add_argument("--beta-scale", type=positive_float, default=None,
                   help="k in β_i → k·β_i (1: PoseNet's β; losses without β ignore it)")
    p.add_argument("--regime", choices=list(REGIMES), default=None,
                   help="heads: frozen backbone, cached features (CPU); finetune: everything")
    p.add_argument("--backbone", choices=list(BACKBONES), default=None)
    p.add_argument("--head", choices=list(HEADS), default=None,
                   help="final regressor: posenet (pooled features, the thesis), spatial (7×7 "
                        "map, two branches, where β cannot act), shared (7×7 map, one trunk "
                        "both outputs read: β and ω act), bayesian, lstm")
    p.add_argument("--lr-schedule", choices=list(LR_SCHEDULES), default=None,
                   help="constant (the thesis) or cosine decay to 0")
    p.add_argument("--weight-decay", type=nonnegative_float, default=None, help="Adam's L2 penalty")
    p.add_argument("--start-at-mean", action=argparse.BooleanOptionalAction, default=None,
                   help="heads regime: the regressors start at the mean training pose")
    p.add_argument("--short-side", type=positive_int, default=None, help="resize frames to this (px)")
    p.add_argument("--crop", type=positive_int, default=None,
                   help="square crop fed to the network (px; at most --short-side)")
    p.add_argument("--device", type=device_arg, default=None,
                   help="auto (CUDA when there, else the CPU), cpu, cuda, cuda:N, mps")


def regime_fields(args: argparse.Namespace) -> dict[str, object]:
    """The :class:`RunConfig` fields of ``--preset``, overridden by every regime flag given."""
    fields = preset(args.preset)
    for dest, name in _REGIME_FLAGS.items():
        value = getattr(args, dest, None)
        if value is not None:
            fields[name] = value
    return fields
