"""Independent pipeline steps side by side, one spawned process each.

Much of the book's work runs on one core by design: COLMAP's SIFT and mapper are one-threaded
so that a reconstruction is the same on every run (:class:`geoloss.photogrammetry.sfm.SfmOptions`),
and a closed-loop drive is a sequential simulation. On a machine of two cores a chapter that runs
two such steps one after the other leaves a core idle; :func:`side_by_side` runs them at once.

A step is a picklable callable without arguments — a module-level function, or a
:func:`functools.partial` of one over picklable arguments —, run in a fresh spawned process
(open3d's and torch's thread pools do not survive a fork) with ``torch_threads`` torch threads.
The results come back in the order given, so ``rich, plain = side_by_side(f, g)`` reads like
``rich, plain = f(), g()`` and gives the same values: the steps are seeded and the cached ones
write their cache entries atomically (two processes never write the same entry: a step's result
is its cache entry, and two different steps have different keys). A step that raises re-raises
its exception here; a worker that dies is a :class:`~geoloss.errors.WorkersDied`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

from geoloss.errors import WorkersDied, require_main_guard

__all__ = ["default_workers", "side_by_side"]

T = TypeVar("T")


def default_workers() -> int:
    """``$GEOLOSS_WORKERS`` if set (1: everything in this process), else the machine's cores."""
    value = os.environ.get("GEOLOSS_WORKERS", "")
    if value:
        try:
            workers = int(value)
        except ValueError:
            raise ValueError(f"GEOLOSS_WORKERS={value!r}: a positive number of processes") from None
        if workers < 1:
            raise ValueError(f"GEOLOSS_WORKERS={value!r}: a positive number of processes")
        return workers
    return os.cpu_count() or 1


def _init(torch_threads: int) -> None:
    import torch

    torch.set_num_threads(torch_threads)


def _call(step: Callable[[], T]) -> T:
    return step()


def side_by_side(*steps: Callable[[], Any], workers: int | None = None, torch_threads: int = 1,
                 what: str = "steps side by side") -> list[Any]:
    """``[step() for step in steps]``, computed in up to ``workers`` (default
    :func:`default_workers`) spawned processes at once; with one worker or one step, in this
    process. ``what`` names the work in an error. Returns the results in the order given."""
    workers = default_workers() if workers is None else max(1, int(workers))
    if workers == 1 or len(steps) <= 1:
        return [step() for step in steps]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    what = f"{what} on {min(workers, len(steps))} processes"
    require_main_guard(what)
    # ProcessPoolExecutor's workers are not daemons, so a step may start processes of its own
    # (a capture's renderer does)
    with ProcessPoolExecutor(min(workers, len(steps)), mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init, initargs=(int(torch_threads),)) as pool:
        futures = [pool.submit(_call, step) for step in steps]
        try:
            return [future.result() for future in futures]
        except BrokenProcessPool:
            raise WorkersDied(what) from None
