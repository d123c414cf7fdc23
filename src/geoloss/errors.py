"""Errors that the CLI reports as one line (``geoloss: error: ...``) with a nonzero exit."""

from __future__ import annotations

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
