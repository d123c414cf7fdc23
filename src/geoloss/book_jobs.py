"""Several chapters executed at once (``geoloss book --jobs N``, a profile's ``jobs:``).

Why: a chapter uses two or three cores (the renderer's and the trainer's two worker processes,
COLMAP's threaded matching), so on a machine with more, several chapters at once finish the book
sooner. On the 2-core development machine they do not: a cold ``make book`` with ``jobs: 2``
was slower than one chapter at a time (each pair only contends; README), so ``book`` and
``smoke`` say ``jobs: 1``. What each chapter computes does not change with ``jobs`` (every step
is seeded and its thread count fixed).

A chapter that reuses another's cached steps (2.2 reads 2.1's runs, 3.3 1.1's SfM) would
compute them a second time if both ran at once (:mod:`geoloss.cache` lets two processes fill one
entry; the first to finish installs it), so it says so in its metadata (``"geoloss":
{"reuses": [...]}``) and starts only once those have finished. Each chapter runs in a process of
its own (papermill and its kernel are not thread-safe), in book order, ``jobs`` at a time, the
first whose ``reuses`` are done first. The first failure stops new chapters from starting;
those already running finish (each writes its copy atomically), then the failure is raised.

A chapter that reports wall times (an SfM table's seconds, a cost table, a timing study) says
``"alone": true``: it runs with no other chapter beside it, so that its seconds are those of
the machine, not of the machine shared with another chapter.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geoloss.errors import GeolossError
from geoloss.profiles import read_profile

__all__ = ["ChapterTask", "Schedule", "profile_schedule", "run_chapters"]


@dataclass(frozen=True)
class Schedule:
    """How a profile executes its chapters: ``jobs`` at once; ``alone``: whether a chapter
    marked ``alone`` runs with none beside it (off where wall times mean nothing: smoke)."""

    jobs: int = 1
    alone: bool = True


def profile_schedule(path: Path) -> Schedule:
    """The ``jobs:`` (default 1) and ``alone:`` (default true) of the profile file ``path``; a
    bad value is one line naming the file."""
    data = read_profile(path)
    jobs, alone = data.get("jobs", 1), data.get("alone", True)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise GeolossError(f"{path}: 'jobs' must be a whole number ≥ 1 (chapters executed at once), "
                           f"got {jobs!r}")
    if not isinstance(alone, bool):
        raise GeolossError(f"{path}: 'alone' must be true or false (whether a chapter that reports "
                           f"wall times runs with none beside it), got {alone!r}")
    return Schedule(jobs, alone)


@dataclass(frozen=True)
class ChapterTask:
    """One chapter to execute: ``execute_notebook(notebook, output, parameters, key)``."""

    name: str
    notebook: Path
    output: Path
    parameters: dict[str, Any]
    key: str
    #: chapters whose cached steps this one reuses: it starts after those of the batch
    after: tuple[str, ...] = ()
    #: it reports wall times (SfM seconds, a cost table): it runs with no other chapter beside it
    alone: bool = False


def _execute(task: ChapterTask, execute: Callable[..., float],
             progress: bool = False) -> tuple[float, float, float]:
    """``execute(notebook, output, parameters, key, progress=progress)`` for one chapter
    (:func:`geoloss.book.execute_notebook`); returns (seconds, start, end) (Unix time)."""
    start = time.time()
    previous = os.environ.get("GEOLOSS_CHAPTER")
    os.environ["GEOLOSS_CHAPTER"] = task.name  # the kernel's: names the chapter in a cache trace
    try:
        seconds = execute(task.notebook, task.output, task.parameters, task.key, progress=progress)
    finally:
        if previous is None:
            os.environ.pop("GEOLOSS_CHAPTER", None)
        else:
            os.environ["GEOLOSS_CHAPTER"] = previous
    return seconds, start, time.time()


def run_chapters(tasks: Sequence[ChapterTask], jobs: int, execute: Callable[..., float],
                 done: Callable[[ChapterTask, float], None] | None = None,
                 keep_going: bool = False, progress: bool = False) -> list[dict[str, Any]]:
    """Execute ``tasks`` ``jobs`` at a time with ``execute`` (a module-level function: it is sent
    to the workers; :func:`geoloss.book.execute_notebook`); returns one row per task in ``tasks``' order
    (``notebook``, ``seconds``, ``status`` "executed", ``started`` / ``finished`` as Unix time).
    ``done(task, seconds)`` is called as each one finishes. ``jobs`` 1 runs them here, in order,
    with papermill's bar over each chapter's cells when ``progress`` (several at once: no bars,
    they would interleave).

    A failure is raised once the running chapters have finished; with ``keep_going`` the others
    run on and it is a row instead (``status`` "failed" and its ``error``; "skipped" for the
    chapters that reuse a failed one's steps)."""
    if jobs < 1:
        raise GeolossError(f"jobs must be at least 1, got {jobs}")
    rows: dict[str, dict[str, Any]] = {}
    failed: dict[str, BaseException] = {}

    def record(task: ChapterTask, result: tuple[float, float, float] | BaseException) -> None:
        if isinstance(result, BaseException):
            if not isinstance(result, Exception):  # KeyboardInterrupt, SystemExit
                raise result
            failed[task.name] = result
            rows[task.name] = {"notebook": task.name, "seconds": 0.0, "status": "failed", "error": str(result)}
            return
        seconds, start, end = result
        rows[task.name] = {"notebook": task.name, "seconds": round(seconds, 1), "status": "executed",
                           "started": start, "finished": end}
        if done is not None:
            done(task, seconds)

    def blocked(task: ChapterTask) -> str | None:
        """A failed or skipped chapter this one reuses."""
        return next((n for n in task.after if rows.get(n, {}).get("status") in ("failed", "skipped")), None)

    def skip(task: ChapterTask, reason: str) -> None:
        rows[task.name] = {"notebook": task.name, "seconds": 0.0, "status": "skipped",
                           "error": f"not executed: it reuses {reason}, which failed"}

    queue = list(tasks)
    if jobs == 1 or len(tasks) <= 1:  # book order satisfies every chapter's `reuses`
        for task in queue:
            if failed and not keep_going:
                break
            if reason := blocked(task):
                skip(task, reason)
                continue
            try:
                record(task, _execute(task, execute, progress))
            except Exception as err:  # noqa: BLE001 - a row, or raised below
                record(task, err)
    else:
        _run_pool(queue, jobs, execute, record, blocked, skip, lambda: bool(failed) and not keep_going)
    if failed and not keep_going:
        raise next(iter(failed.values()))
    return [rows[t.name] for t in tasks if t.name in rows]


def _run_pool(queue: list[ChapterTask], jobs: int, execute: Callable[..., float], record: Callable,
              blocked: Callable, skip: Callable, stop: Callable[[], bool]) -> None:
    """:func:`run_chapters`' loop over a pool of ``jobs`` processes."""
    # spawn: a fork of a process that holds threads (tqdm's, torch's) can deadlock
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(queue)), mp_context=context) as pool:
        running: dict[Future, ChapterTask] = {}
        try:
            while queue or running:
                while queue and not stop() and len(running) < jobs:
                    if any(t.alone for t in running.values()):
                        break
                    for task in [t for t in queue if blocked(t)]:
                        queue.remove(task)
                        skip(task, blocked(task))
                    task = _next_ready(queue, pending={t.name for t in queue} | {t.name for t in running.values()},
                                       idle=not running)
                    if task is None:
                        break
                    queue.remove(task)
                    running[pool.submit(_execute, task, execute)] = task
                if not running:
                    if queue and not stop():
                        raise GeolossError(f"chapters wait on each other ('reuses' forms a cycle): "
                                           f"{', '.join(t.name for t in queue)}")
                    break
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    task = running.pop(future)
                    try:
                        result = future.result()
                    except Exception as err:  # noqa: BLE001 - recorded: a row, or raised once the others end
                        result = err
                    record(task, result)
        except KeyboardInterrupt:
            # the workers got the terminal's SIGINT too: each shuts its kernel down and ends
            for future in running:
                future.cancel()
            raise


def _next_ready(queue: list[ChapterTask], pending: set[str], idle: bool) -> ChapterTask | None:
    """The first task of ``queue`` none of whose ``after`` chapters is still ``pending`` (an
    ``alone`` one only when nothing runs: ``idle``; it waits, the others may pass it)."""
    for task in queue:
        if not pending & (set(task.after) - {task.name}) and (idle or not task.alone):
            return task
    return None
