"""Downloading official archives, only when asked: streamed, checked (SHA-256, zip slip), atomic."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path

from geoloss.cache import remove_stale_temporaries, temp_prefix
from geoloss.datasets.sevenscenes import SEVEN_SCENES, SEVEN_SCENES_URL
from geoloss.errors import DataError
from geoloss.paths import data_root

__all__ = ["KNOWN_SHA256", "fetch", "safe_extract"]

#: SHA-256 of official archives, where known (none is recorded yet: pass ``sha256=`` to check)
KNOWN_SHA256: dict[tuple[str, str], str] = {}
_SAFE_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def _member_is_symlink(info: zipfile.ZipInfo) -> bool:
    return stat.S_ISLNK(info.external_attr >> 16)


def safe_extract(archive: str | Path, dest: str | Path, label: str | Path | None = None) -> list[Path]:
    """Extract a zip into ``dest`` after checking *every* member (nothing is written otherwise).

    A member whose resolved path is not inside ``dest`` (``../x``, ``/x``, ``C:x``), or a symbolic
    link, raises DataError naming the member and the archive as ``label`` (default: its path;
    :func:`fetch` passes the URL, not its temporary download). Returns the extracted files.
    """
    archive, dest = Path(archive), Path(dest)
    name_of = label if label is not None else archive
    base = dest.resolve()
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as err:
        raise DataError(f"not a readable zip archive ({err})", path=name_of) from None
    with zf:
        infos = zf.infolist()
        for info in infos:
            name = info.filename
            target = (base / name).resolve()
            if (name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or "\\" in name
                    or not target.is_relative_to(base)):
                raise DataError(f"archive member {name!r} would be written outside the target folder",
                                path=name_of)
            if _member_is_symlink(info):
                raise DataError(f"archive member {name!r} is a symbolic link", path=name_of)
        try:
            zf.extractall(dest)
        except (zipfile.BadZipFile, OSError, EOFError) as err:
            raise DataError(f"cannot extract archive ({err})", path=name_of) from None
    return [dest / i.filename for i in infos if not i.is_dir()]


def _extract_nested(folder: Path, label: str, depth: int = 3) -> None:
    """Extract zips inside ``folder`` (7Scenes' ``seq-01.zip``) next to themselves, then drop
    them; errors name ``label`` and the nested archive's path inside it."""
    for _ in range(depth):
        nested = sorted(folder.rglob("*.zip"))
        if not nested:
            return
        for z in nested:
            safe_extract(z, z.parent, label=f"{label} › {z.relative_to(folder)}")
            z.unlink()


def _download(url: str, dest: Path, progress: bool) -> str:
    """Stream ``url`` into ``dest``; returns the SHA-256 hex digest of the bytes."""
    import urllib.error
    import urllib.request

    from tqdm import tqdm

    h = hashlib.sha256()
    try:
        with urllib.request.urlopen(url, timeout=60) as resp, open(dest, "wb") as fh:
            total = resp.headers.get("Content-Length")
            with tqdm(total=int(total) if total else None, unit="B", unit_scale=True,
                      desc=Path(url).name or "download", disable=not progress) as bar:
                for chunk in iter(lambda: resp.read(1 << 20), b""):
                    fh.write(chunk)
                    h.update(chunk)
                    bar.update(len(chunk))
    except (urllib.error.URLError, OSError, ValueError) as err:
        reason = getattr(err, "reason", None) or err
        raise DataError(f"download failed ({reason})", path=url) from None
    return h.hexdigest()


def _scene_url(dataset: str, scene: str, url: str | None) -> str:
    if url:
        return url
    if dataset == "7scenes":
        if scene not in SEVEN_SCENES:
            raise DataError(f"unknown 7Scenes scene {scene!r} (known: {', '.join(SEVEN_SCENES)}); "
                            "pass --url to fetch another archive")
        return SEVEN_SCENES_URL.format(scene=scene)
    raise DataError(f"no stable download URL is known for Cambridge Landmarks scene {scene!r}: "
                    "download the zip from the University of Cambridge repository and pass "
                    "its link with --url")


def fetch(
    dataset: str,
    scene: str,
    root: str | Path | None = None,
    url: str | None = None,
    sha256: str | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Download and extract a scene archive to ``<root>/<dataset>/<scene>``; returns that folder.

    ``dataset``: ``"7scenes"`` (official Microsoft archive unless ``url``) or ``"cambridge"``
    (needs ``url``). The archive is streamed to a temporary file, checked against ``sha256``
    (or a known digest), checked for members escaping the target (zip slip), extracted with its
    nested zips into a temporary folder and renamed into place; on any error nothing is left.
    An existing scene folder is returned as it is unless ``overwrite``.
    """
    dataset = dataset.lower()
    if dataset not in ("7scenes", "cambridge"):
        raise DataError(f"unknown dataset {dataset!r} (expected 7scenes or cambridge)")
    if not _SAFE_NAME_RE.match(scene) or scene in (".", ".."):
        raise DataError(f"invalid scene name {scene!r}")
    base = (Path(root) if root is not None else data_root()) / dataset
    target = base / scene
    if target.exists() and not overwrite:
        return target
    src = _scene_url(dataset, scene, url)
    expected = (sha256 or KNOWN_SHA256.get((dataset, scene)) or "").lower() or None
    created = not base.exists()
    base.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(base)
    fd, tmp_zip_name = tempfile.mkstemp(prefix=temp_prefix(f"{scene}.zip"), dir=base)
    os.close(fd)
    tmp_zip = Path(tmp_zip_name)
    tmp_dir = Path(tempfile.mkdtemp(prefix=temp_prefix(scene), dir=base))
    try:
        digest = _download(src, tmp_zip, progress)
        if expected is not None and digest != expected:
            raise DataError(f"SHA-256 mismatch: expected {expected}, got {digest}", path=src)
        safe_extract(tmp_zip, tmp_dir, label=src)
        tmp_zip.unlink()
        _extract_nested(tmp_dir, src)
        entries = [e for e in tmp_dir.iterdir() if e.name != "__MACOSX"]
        content = entries[0] if len(entries) == 1 and entries[0].is_dir() else tmp_dir
        if target.exists():
            shutil.rmtree(target)
        os.replace(content, target)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        tmp_zip.unlink(missing_ok=True)
        if created:
            shutil.rmtree(base, ignore_errors=True)
        raise
    finally:
        tmp_zip.unlink(missing_ok=True)
    shutil.rmtree(tmp_dir, ignore_errors=True)
    return target
