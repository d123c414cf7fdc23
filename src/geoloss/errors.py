"""Errors that the CLI reports as one line (``geoloss: error: ...``) with a nonzero exit."""

from __future__ import annotations

import errno
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class GeolossError(Exception):
    """Base class: an error the user can fix (bad input, missing data, failed step)."""


class DataError(GeolossError, ValueError):
    """Bad input data. The message names the file and, where it applies, the line.

    >>> str(DataError("pose has NaN", path="seq-01/frame-000000.pose.txt", line=2))
    'seq-01/frame-000000.pose.txt:2: pose has NaN'
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        if path is None:
            where = "" if line is None else f"line {line}: "
        else:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{message}")


class SfmError(GeolossError):
    """A failed photogrammetry stage; the message names the input and the stage.

    >>> str(SfmError("no model", path="room/images", stage="sfm/mapping"))
    'room/images: [sfm/mapping] no model'
    """

    def __init__(self, message: str, path: str | Path | None = None, stage: str = "sfm"):
        self.path = None if path is None else Path(path)
        self.stage = stage
        where = f"{path}: " if path is not None else ""
        super().__init__(f"{where}[{stage}] {message}")


#: the errnos of a full disk or an exhausted quota
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def human_size(n: float) -> str:
    """Bytes as people read them, in powers of 1000: ``3.2 MB``, ``512 B``."""
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"  # pragma: no cover - the loop returns


class DiskFullError(GeolossError, OSError):
    """No space left while writing; names what was written, where, and about how much it needs.

    >>> str(DiskFullError("the frame cache", "/cache/frames.npy", needed=3_200_000))
    '/cache/frames.npy: no space left on the device writing the frame cache (needs about 3.2 MB; free some space or point GEOLOSS_CACHE elsewhere)'
    """

    def __init__(self, what: str, path: str | Path, needed: int | None = None,
                 hint: str = "free some space or point GEOLOSS_CACHE elsewhere"):
        self.what, self.path, self.needed = what, Path(path), needed
        size = f"needs about {human_size(needed)}; " if needed else ""
        super().__init__(f"{path}: no space left on the device writing {what} ({size}{hint})")


def is_disk_full(err: BaseException) -> bool:
    """Whether ``err`` is an ``OSError`` of a full disk (ENOSPC) or quota (EDQUOT)."""
    return isinstance(err, OSError) and err.errno in _DISK_FULL


@contextmanager
def reporting_disk_full(what: str, path: str | Path, needed: int | None = None,
                        hint: str | None = None) -> Iterator[None]:
    """Turn an ENOSPC/EDQUOT raised inside the block into a one-line :class:`DiskFullError`.

    The caller still removes what it half-wrote (its own ``except``/``finally``); this only
    names the write. ``needed``: the bytes the write needs, when known; ``hint``: what to try
    (default: free space or move ``GEOLOSS_CACHE``).
    """
    try:
        yield
    except DiskFullError:
        raise
    except OSError as err:
        if err.errno in _DISK_FULL:
            raise (DiskFullError(what, path, needed) if hint is None
                   else DiskFullError(what, path, needed, hint)) from None
        raise


#: why a pool of spawned worker processes breaks, and what to do (:class:`WorkersDied`)
WORKERS_DIED_HINT = (
    "worker processes cannot run it: killed for memory, or started from a script whose top-level "
    "code is not under `if __name__ == \"__main__\":` (every spawned worker imports the script and "
    "re-runs it); guard the script's code, or pass workers=1")


class WorkersDied(GeolossError):
    """A pool of spawned worker processes broke (``BrokenProcessPool``): one line naming the work
    and :data:`WORKERS_DIED_HINT`."""

    def __init__(self, what: str):
        super().__init__(f"{what}: {WORKERS_DIED_HINT}")


def require_main_guard(what: str) -> None:
    """Raise :class:`WorkersDied` before spawning worker processes from a script that has no
    top-level ``if __name__ == "__main__":``: each spawned worker imports the script and re-runs
    it, so the pool cannot start (a worker given a large initial state then hangs its parent
    instead of failing). Interactive sessions, ``-c``, notebooks and guarded scripts pass."""
    import ast
    import sys

    path = getattr(sys.modules.get("__main__"), "__file__", None)
    if not path or not str(path).endswith(".py"):
        return
    try:
        tree = ast.parse(Path(path).read_text())
    except (OSError, SyntaxError, ValueError):
        return
    for node in tree.body:
        if isinstance(node, ast.If) and "__name__" in ast.unparse(node.test) and "__main__" in ast.unparse(node.test):
            return
    raise WorkersDied(f"{what}, started from {path}")
