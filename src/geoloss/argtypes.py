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

__all__ = ["nonnegative_float", "nonnegative_int", "positive_float", "positive_int"]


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
