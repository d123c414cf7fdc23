"""Content-addressed step cache: expensive steps (rendering, SfM, training) run once per input.

A step's output folder is ``<cache_root>/<step>/<name>-<key>``, where ``key`` is a hash of the
step's name, its config (any JSON-able dict) and the contents' fingerprints of its input files.
The folder is built under a temporary name and renamed into place when ``build`` returns, so a
crash or Ctrl-C never leaves a half-written entry, and a finished entry is never rebuilt unless
``overwrite=True``. Every temporary that geoloss writes (here, :func:`atomic_write_bytes`, the
frame cache, downloads) is named ``.<name>.tmp-<pid>-<random>`` (:func:`temp_prefix`), so that
one left by a killed process (SIGKILL, power loss) is recognised and removed by the next run
that writes there (:func:`remove_stale_temporaries`). A changed parameter gives a new key, so only what depends on it recomputes.

>>> out = cached_dir("render", {"scene": "chess", "n": 10}, build=lambda d: ...)  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from geoloss.errors import DataError
from geoloss.paths import cache_root

#: bump to invalidate every cache entry (a change of the cache format itself)
CACHE_VERSION = 1
_DONE = ".complete.json"
_TEMP_RE = re.compile(r"^\..*\.tmp-(\d+)-")
#: temporaries named before the pid was part of the name: removed once they are this old
_LEGACY_TEMP_AGE_S = 24 * 3600


def temp_prefix(name: str) -> str:
    """Prefix of a temporary for ``name`` in a folder: ``.<name>.tmp-<pid>-`` (see the module
    docstring); pass it to :func:`tempfile.mkstemp` / :func:`tempfile.mkdtemp`."""
    return f".{name}.tmp-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporaries in ``folder`` whose writing process is gone (and those of the old
    naming, ``.tmp-*`` / ``.*.tmp``, older than a day); returns what was removed. A temporary of
    a process that is still running is left alone."""
    import time

    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for entry in entries:
        m = _TEMP_RE.match(entry.name)
        if m:
            stale = not _alive(int(m.group(1)))
        elif entry.name.startswith(".tmp-") or (entry.name.startswith(".") and entry.name.endswith(".tmp")):
            try:
                stale = time.time() - entry.lstat().st_mtime > _LEGACY_TEMP_AGE_S
            except FileNotFoundError:
                continue
        else:
            continue
        if stale:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


def file_fingerprint(path: str | Path) -> str:
    """SHA-256 of a file's bytes (for a folder: of its files' relative names and bytes)."""
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():  # length-prefixed, so that names and contents cannot run together
            name = str(f.relative_to(path)).encode()
            h.update(len(name).to_bytes(8, "little") + name)
            h.update(f.stat().st_size.to_bytes(8, "little"))
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def stat_fingerprint(paths: Iterable[str | Path], names: Iterable[str] | None = None) -> list[list[Any]]:
    """``[name, size, mtime_ns]`` of each file: a cheap fingerprint of many input images (a
    changed, replaced or touched file changes it; reading every byte would cost more than the
    step). ``names`` (default: the paths as given) label the rows, e.g. paths relative to an
    image root. A missing file is a :class:`~geoloss.errors.DataError` naming it."""
    paths = list(paths)
    labels = [str(p) for p in paths] if names is None else list(names)
    rows = []
    for path, label in zip(paths, labels, strict=True):
        try:
            st = os.stat(path)
        except OSError:
            raise DataError("image does not exist", path=path) from None
        rows.append([label, st.st_size, int(st.st_mtime_ns)])
    return rows


def step_key(step: str, config: dict[str, Any], inputs: Iterable[str | Path] = ()) -> str:
    """The 16-hex-digit key of a step: hash of its name, config and input fingerprints."""
    payload = {
        "version": CACHE_VERSION,
        "step": step,
        "config": config,
        "inputs": [file_fingerprint(p) for p in inputs],
    }
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def cached_dir(
    step: str,
    config: dict[str, Any],
    build: Callable[[Path], Any],
    inputs: Iterable[str | Path] = (),
    name: str | None = None,
    root: str | Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Return the output folder of ``step`` for ``config``, calling ``build(folder)`` if needed.

    ``build`` writes its outputs into the (temporary) folder it is given. ``name`` is a readable
    prefix for the folder (default: the step). Returns the final folder path.
    """
    base = Path(root) if root is not None else cache_root()
    key = step_key(step, config, inputs)
    final = base / step / f"{name or step}-{key}"
    if (final / _DONE).is_file() and not overwrite:
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(final.parent)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(final.name), dir=final.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700 folders; give the usual mode
    try:
        build(tmp)
        manifest = {"step": step, "config": config, "key": key}
        (tmp / _DONE).write_text(json.dumps(manifest, indent=1, sort_keys=True, default=str))
        if final.exists():  # an unfinished or overwritten entry
            shutil.rmtree(final, ignore_errors=True)
        try:
            os.replace(tmp, final)
        except OSError:
            # another process finished the same entry first: keep theirs
            if not (final / _DONE).is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def is_cached(step: str, config: dict[str, Any], inputs: Iterable[str | Path] = (),
              name: str | None = None, root: str | Path | None = None) -> bool:
    """Whether :func:`cached_dir` would return without building."""
    base = Path(root) if root is not None else cache_root()
    final = base / step / f"{name or step}-{step_key(step, config, inputs)}"
    return (final / _DONE).is_file()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
