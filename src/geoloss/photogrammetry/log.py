"""Progress lines and COLMAP's log: what every photogrammetry stage prints and where glog goes."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

__all__ = ["say", "stderr_to"]


def say(progress: bool, message: str) -> None:
    """Print ``[photogrammetry] message`` when ``progress``."""
    if progress:
        print(f"[photogrammetry] {message}", flush=True)


@contextlib.contextmanager
def stderr_to(path: Path) -> Iterator[None]:
    """Append everything written to file descriptor 2 (COLMAP's glog) to ``path``."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "ab") as log:
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


