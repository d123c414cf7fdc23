"""Content-addressed step cache: expensive steps (rendering, SfM, training) run once per input.

A step's output folder is ``<cache_root>/<step>/<name>-<key>``, where ``key`` is a hash of the
step's name, its config (any JSON-able dict) and the contents' fingerprints of its input files.
The folder is built under a temporary name and renamed into place when ``build`` returns, so a
crash or Ctrl-C never leaves a half-written entry, and a finished entry is never rebuilt unless
``overwrite=True``; of several processes filling one entry at once, the first to finish
installs it and the others discard theirs (a complete entry is never removed under a reader).
Writers reserve their space first (:func:`preallocate`), so a full disk is a one-line
:class:`~geoloss.errors.DiskFullError`, never a SIGBUS or a half-written file. Every temporary
that geoloss writes (here, :func:`atomic_write_bytes`, the frame cache, downloads) is named
``.<name>.tmp-<pid>-<random>`` (:func:`temp_prefix`), so that one left by a killed process
(SIGKILL, power loss) is recognised and removed by the next run that writes there
(:func:`remove_stale_temporaries`). A changed parameter gives a new key, so only what depends
on it recomputes.

>>> out = cached_dir("render", {"scene": "chess", "n": 10}, build=lambda d: ...)  # doctest: +SKIP
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from geoloss.errors import DataError, DiskFullError, is_disk_full, reporting_disk_full
from geoloss.paths import cache_root, make_cache_dir

#: bump to invalidate every cache entry (a change of the cache format itself)
CACHE_VERSION = 1
_DONE = ".complete.json"
#: the lock file of a step folder, held while an entry is renamed into place
_LOCK = ".install.lock"
#: errnos of ``posix_fallocate`` on a filesystem that cannot reserve space (then: no reservation)
_NO_FALLOCATE = (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)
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

    Several processes may fill the same entry at once: the first to finish installs its
    folder, the others discard theirs and return it, so a complete entry (one with its
    done-marker) is never removed under a reader; only an incomplete one, or any with
    ``overwrite=True``, is replaced. A full disk is a one-line
    :class:`~geoloss.errors.DiskFullError` naming the entry; the temporary is removed.
    """
    base = Path(root) if root is not None else cache_root()
    key = step_key(step, config, inputs)
    final = base / step / f"{name or step}-{key}"
    if (final / _DONE).is_file() and not overwrite:
        _trace("hit", final)
        return final
    _trace("build", final)
    make_cache_dir(final.parent)
    remove_stale_temporaries(final.parent)
    what = f"the {step!r} step's output"
    with reporting_disk_full(what, final):
        tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(final.name), dir=final.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700 folders; give the usual mode
        try:
            build(tmp)
            manifest = {"step": step, "config": config, "key": key}
            (tmp / _DONE).write_text(json.dumps(manifest, indent=1, sort_keys=True, default=str))
        except DiskFullError as err:  # a writer inside build named its temporary file
            raise DiskFullError(err.what, _in_final(err.path, tmp, final), err.needed) from None
        except OSError as err:
            if not is_disk_full(err):
                raise
            written = _bytes_in(tmp)
            raise DiskFullError(f"{what} ({written / 1e6:.1f} MB written when the disk filled)",
                                final) from None
        _install(tmp, final, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def _trace(what: str, entry: Path) -> None:
    """One line per cache lookup (``hit`` / ``build`` and the entry) appended to the file
    ``$GEOLOSS_CACHE_TRACE`` when it is set, after the chapter executing (``$GEOLOSS_CHAPTER``):
    which chapter reuses which chapter's steps
    (the ``reuses`` of :mod:`geoloss.book_jobs`, checked by a test from a traced smoke book)."""
    trace = os.environ.get("GEOLOSS_CACHE_TRACE")
    if trace:
        with open(trace, "a", encoding="utf-8") as f:  # one short write: lines do not interleave
            chapter = os.environ.get("GEOLOSS_CHAPTER", "-")
            f.write(f"{chapter} {what} {entry.parent.name}/{entry.name}\n")


def _in_final(path: Path, tmp: Path, final: Path) -> Path:
    """``path`` inside the temporary ``tmp`` as it will be inside ``final`` (what a user can
    recognise; the temporary is gone by the time they read the message)."""
    try:
        return final / Path(path).relative_to(tmp)
    except ValueError:
        return Path(path)


def _bytes_in(folder: Path) -> int:
    total = 0
    for f in folder.rglob("*"):
        try:
            total += f.lstat().st_size if f.is_file() else 0
        except OSError:
            continue
    return total


@contextmanager
def _install_lock(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder/.install.lock`` while an entry is installed, so that
    checking for a complete entry and renaming one into place are one step between processes
    (on any host that shares the cache, where the filesystem supports locks). Held for two
    renames only, never while a step builds."""
    try:
        fd = os.open(folder / _LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:  # e.g. a read-only cache with a complete entry: the renames alone
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # a filesystem without locks
            pass
        yield
    finally:
        os.close(fd)  # releases the lock


def _install(tmp: Path, final: Path, overwrite: bool) -> None:
    """Rename the finished ``tmp`` to ``final``, race-safely. A complete ``final`` stays (``tmp``
    is discarded) unless ``overwrite``; one to replace is renamed aside first, the new one
    renamed in, then the aside deleted, so ``final`` is never a half-deleted folder."""
    aside = None
    with _install_lock(final.parent):
        if (final / _DONE).is_file() and not overwrite:
            # another process finished the same entry first: keep theirs (readers may be in it)
            shutil.rmtree(tmp, ignore_errors=True)
            return
        if final.exists() or final.is_symlink():  # an unfinished or overwritten entry
            aside = final.parent / f"{temp_prefix(final.name)}old-{secrets.token_hex(4)}"
            os.rename(final, aside)
        try:
            os.rename(tmp, final)
        except BaseException:
            if aside is not None:
                os.rename(aside, final)  # put the old one back
            raise
    if aside is not None:
        if aside.is_dir() and not aside.is_symlink():
            shutil.rmtree(aside, ignore_errors=True)
        else:
            aside.unlink(missing_ok=True)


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


def preallocate(fd: int, size: int, what: str, path: str | Path, hint: str | None = None) -> None:
    """Reserve ``size`` bytes on disk for the file open on ``fd`` (``os.posix_fallocate``).

    A file written through a memory map is sparse until its pages are written, and a page
    that finds the disk full kills the process with SIGBUS (exit 135, no message); reserved
    first, a full disk is a one-line :class:`~geoloss.errors.DiskFullError` (``what``,
    ``path``, ``size``) before anything is written. Does nothing where the platform or the
    filesystem cannot reserve space. The caller removes its half-made file. ``hint``: what the
    message tells the user to try (default: free space or move ``GEOLOSS_CACHE``).
    """
    if size <= 0 or not hasattr(os, "posix_fallocate"):
        return
    try:
        with reporting_disk_full(what, path, size, hint):
            os.posix_fallocate(fd, 0, size)
    except DiskFullError:
        raise
    except OSError as err:
        if err.errno not in _NO_FALLOCATE:
            raise


def atomic_write_bytes(path: str | Path, data: bytes, *, what: str | None = None,
                       hint: str | None = None) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``.

    The space is reserved first (:func:`preallocate`); a full disk is a one-line
    :class:`~geoloss.errors.DiskFullError` naming ``path``, ``what`` (default: the file's
    name) and the size (``hint``: what to try), and the temporary is removed (an existing
    ``path`` is left as it was).
    """
    path = Path(path)
    what = what or path.name
    with reporting_disk_full(what, path, len(data), hint):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), dir=path.parent)
    try:
        with reporting_disk_full(what, path, len(data), hint):
            with os.fdopen(fd, "wb") as fh:
                preallocate(fh.fileno(), len(data), what, path, hint)
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual mode
            os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
