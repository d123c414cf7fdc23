"""The step cache under concurrency, on a full disk, and at a cache root that cannot be one: a
complete entry is never removed under a reader, a full disk is one line naming the file and
the size (never a SIGBUS, never a half-written file), a bad ``GEOLOSS_CACHE`` is one line."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from geoloss import cache
from geoloss.errors import DiskFullError, GeolossError

from conftest import one_line_error as _one_line_error
from conftest import run_cli as _run
from conftest import write_tiny_scene


def _files(folder: Path) -> list[str]:
    """Every file and folder under ``folder`` (relative), hidden temporaries included."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


# --- a small filesystem of our own ---------------------------------------------------------------


def _mount_tmpfs(folder: Path, options: str) -> str | None:
    """Mount a tmpfs at ``folder``; returns None, or why it cannot be done here."""
    if os.geteuid() != 0:
        return "mounting a tmpfs needs root (CAP_SYS_ADMIN); this test runs as a user"
    if shutil.which("mount") is None:
        return "no mount command on this machine"
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if proc.returncode:
        return f"this sandbox cannot mount a tmpfs (no CAP_SYS_ADMIN?): {proc.stderr.strip()}"
    return None


def _tmpfs(folder: Path, options: str):
    folder.mkdir(parents=True)
    why = _mount_tmpfs(folder, options)
    if why:
        pytest.skip(why)
    try:
        yield folder
    finally:
        if subprocess.run(["umount", str(folder)], capture_output=True).returncode:
            subprocess.run(["umount", "-l", str(folder)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB tmpfs (root only; skipped, saying why, where mounting is not allowed)."""
    yield from _tmpfs(tmp_path / "disk", "size=2m")


@pytest.fixture
def full_disk(monkeypatch):
    """A disk that is full wherever geoloss reserves space: ``os.posix_fallocate`` fails with
    ENOSPC (runs everywhere, unlike :func:`small_disk`)."""
    calls = []

    def no_space(fd, offset, length):
        calls.append(os.readlink(f"/proc/self/fd/{fd}"))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", no_space)
    return calls


# --- two processes filling one entry ---------------------------------------------------------------

_N_PARTS = 300

#: a writer of one cache entry; the two wait for each other inside ``build`` (so both really
#: build it), then the first finishes at once and the second a second later
_WRITER = textwrap.dedent(f"""
    import sys, time
    from pathlib import Path
    from geoloss.cache import cached_dir

    root, me, other, delay = Path(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4])

    def build(folder):
        for i in range({_N_PARTS}):
            (folder / f"part-{{i:03d}}.txt").write_text(f"{{i}}\\n" * 100)
        (root.parent / f"building-{{me}}").touch()
        deadline = time.monotonic() + 60
        while not (root.parent / f"building-{{other}}").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(delay)

    print(cached_dir("race", {{"parts": {_N_PARTS}}}, build, root=root))
""")


def _entry_is_whole(final: Path) -> str | None:
    """None if ``final`` is a complete entry with all its parts; else what is wrong."""
    try:
        names = os.listdir(final)
        if ".complete.json" not in names:
            return f"no done-marker in {names[:5]}"
        if len(names) != _N_PARTS + 1:
            return f"{len(names)} files"
        for i in (0, _N_PARTS // 2, _N_PARTS - 1):
            if (final / f"part-{i:03d}.txt").read_text() != f"{i}\n" * 100:
                return f"part {i} is not whole"
    except OSError as err:
        return f"{type(err).__name__}: {err}"
    return None


def test_two_processes_filling_one_entry_never_remove_it_under_a_reader(tmp_path):
    root = tmp_path / "cache"
    final = root / "race" / f"race-{cache.step_key('race', {'parts': _N_PARTS})}"
    procs = [subprocess.Popen([sys.executable, "-c", _WRITER, str(root), me, other, delay],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for me, other, delay in (("a", "b", "0"), ("b", "a", "1.0"))]
    try:
        deadline = time.monotonic() + 120
        while not (final / ".complete.json").exists():  # the first writer has finished
            assert all(p.poll() is None for p in procs) or final.exists(), \
                [p.communicate() for p in procs]
            assert time.monotonic() < deadline, "no writer finished"
            time.sleep(0.001)
        reads, problems = 0, []
        while any(p.poll() is None for p in procs):  # read the entry until both have returned
            problem = _entry_is_whole(final)
            reads += 1
            if problem:
                problems.append(problem)
        outs = [p.communicate(timeout=60) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0, 0], outs
    assert problems == [], f"the reader saw the entry missing or partial: {problems[:3]}"
    assert reads > 10  # the reader really read it while the second writer finished
    assert [out.strip() for out, _ in outs] == [str(final)] * 2  # both return the same folder
    assert _entry_is_whole(final) is None
    # the loser's temporary is gone; only the entry (and the install lock) remain
    assert sorted(os.listdir(final.parent)) == [".install.lock", final.name]


def test_an_incomplete_entry_is_replaced_and_nothing_is_left_aside(tmp_path):
    final = tmp_path / "s" / f"s-{cache.step_key('s', {})}"
    final.mkdir(parents=True)
    (final / "stale.txt").write_text("from a build that never finished")  # no done-marker
    out = cache.cached_dir("s", {}, lambda d: (d / "new.txt").write_text("new"), root=tmp_path)
    assert out == final and sorted(os.listdir(final)) == [".complete.json", "new.txt"]
    again = cache.cached_dir("s", {}, lambda d: (d / "newer.txt").write_text("x"), root=tmp_path,
                             overwrite=True)
    assert sorted(os.listdir(again)) == [".complete.json", "newer.txt"]
    assert sorted(os.listdir(final.parent)) == [".install.lock", final.name]


def test_a_complete_entry_found_at_install_is_kept_and_the_own_build_discarded(tmp_path):
    """The race in one process: another writer installs the entry while this one builds."""
    def build(folder):
        (folder / "mine.txt").write_text("mine")
        cache.cached_dir("s", {}, lambda d: (d / "theirs.txt").write_text("theirs"),
                         root=tmp_path)  # the other writer finishes first

    out = cache.cached_dir("s", {}, build, root=tmp_path)
    assert sorted(os.listdir(out)) == [".complete.json", "theirs.txt"]
    assert sorted(os.listdir(out.parent)) == [".install.lock", out.name]


# --- a full disk --------------------------------------------------------------------------------------


def test_a_full_disk_stops_an_atomic_write_before_it_writes_and_leaves_the_old_file(
        tmp_path, full_disk):
    target = tmp_path / "run" / "checkpoint.pt"
    target.parent.mkdir()
    target.write_bytes(b"the last good checkpoint")
    with pytest.raises(DiskFullError) as err:
        cache.atomic_write_bytes(target, b"x" * 3_200_000)
    assert str(err.value) == (f"{target}: no space left on the device writing checkpoint.pt "
                              "(needs about 3.2 MB; free some space or point GEOLOSS_CACHE elsewhere)")
    assert full_disk and target.read_bytes() == b"the last good checkpoint"
    assert os.listdir(target.parent) == ["checkpoint.pt"]  # no temporary left


def test_a_full_disk_found_by_the_write_itself_is_the_same_one_line(tmp_path, monkeypatch):
    """Where nothing can be reserved (no ``posix_fallocate``), the write's ENOSPC is caught too."""
    monkeypatch.delattr(os, "posix_fallocate")

    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(DiskFullError, match=r"f\.bin: no space left .* writing the map \(needs about 12 B"):
        cache.atomic_write_bytes(tmp_path / "f.bin", b"x" * 12, what="the map")
    assert os.listdir(tmp_path) == []


def test_a_full_disk_while_a_step_builds_names_the_entry_and_removes_the_temporary(tmp_path):
    def build(folder):
        (folder / "part.bin").write_bytes(b"x" * 2_000_000)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / "more.bin"))

    with pytest.raises(DiskFullError) as err:
        cache.cached_dir("render", {"n": 1}, build, root=tmp_path)
    final = tmp_path / "render" / f"render-{cache.step_key('render', {'n': 1})}"
    assert str(err.value).startswith(f"{final}: no space left on the device writing the 'render' "
                                     "step's output (2.0 MB written when the disk filled)")
    assert _files(tmp_path / "render") == []


def test_a_full_disk_inside_a_step_names_the_final_file_not_the_temporary(tmp_path, full_disk):
    def build(folder):
        cache.atomic_write_bytes(folder / "mesh.ply", b"x" * 5000)

    with pytest.raises(DiskFullError) as err:
        cache.cached_dir("scenes", {}, build, root=tmp_path)
    final = tmp_path / "scenes" / f"scenes-{cache.step_key('scenes', {})}"
    assert str(err.value).startswith(f"{final / 'mesh.ply'}: no space left")
    assert "(needs about 5.0 KB" in str(err.value) and ".tmp-" not in str(err.value)
    assert _files(tmp_path / "scenes") == []


def _images(folder: Path, n: int, size=(64, 48)) -> list[Path]:
    from PIL import Image

    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    paths = []
    for i in range(n):
        paths.append(folder / f"frame-{i:06d}.png")
        Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(paths[-1])
    return paths


def test_a_full_disk_stops_the_frame_cache_before_its_memmap_is_written(tmp_path, full_disk):
    from geoloss.datasets.torchdata import decoded_frames

    images = _images(tmp_path / "images", 3)
    with pytest.raises(DiskFullError) as err:
        decoded_frames(images, 480, cache_dir=tmp_path / "frames")
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"{tmp_path / 'frames'}/frames-")
    # 3 frames of 640×480×3 bytes, and the .npy header
    assert ".npy: no space left on the device writing the frame cache (needs about 2.8 MB;" in line
    assert _files(tmp_path / "frames") == []  # the half-made cache file is gone


@pytest.mark.slow
def test_a_frame_cache_larger_than_the_disk_is_one_line_not_a_sigbus(small_disk, tmp_path):
    """The real thing: ``geoloss train`` with GEOLOSS_CACHE on a 2 MB filesystem, whose frame
    cache (the 4 training frames at 683×512) needs 4.2 MB. It used to die of SIGBUS (exit 135, no message,
    a run folder holding only run.json); run as a subprocess, so a SIGBUS cannot take pytest."""
    scene = tmp_path / "scene"
    write_tiny_scene(scene, 4, (64, 48))
    env = {**os.environ, "GEOLOSS_CACHE": str(small_disk), "GEOLOSS_DATA": str(tmp_path / "data")}
    proc = subprocess.run([sys.executable, "-m", "geoloss.cli", "train", str(scene), "--loss", "0",
                           "--out", str(tmp_path / "run"), "--short-side", "512", "--quiet"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    line = _one_line_error(proc.stderr)
    assert line.startswith(f"geoloss: error: {small_disk / 'frames'}/frames-")
    assert "no space left on the device writing the frame cache (needs about 4.2 MB" in line
    assert not [f for f in _files(small_disk) if "." in f]  # no cache file, whole or half
    assert not (tmp_path / "run").exists()


def test_a_step_and_a_file_larger_than_the_disk(small_disk):
    with pytest.raises(DiskFullError, match=r"big\.bin: no space left .*needs about 3\.0 MB"):
        cache.atomic_write_bytes(small_disk / "big.bin", b"x" * 3_000_000)

    def build(folder):
        with open(folder / "part.bin", "wb") as fh:
            for _ in range(30):
                fh.write(b"x" * 100_000)

    with pytest.raises(DiskFullError, match=r"writing the 'big' step's output \(\d\.\d MB written"):
        cache.cached_dir("big", {}, build, root=small_disk)
    assert _files(small_disk) == ["big"]  # the step's folder, empty


@pytest.fixture
def tiny_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "chess"
    write_tiny_scene(root, 4, (64, 48))
    return root


def test_a_full_disk_stops_the_feature_cache_and_names_the_entry(tiny_scene, tmp_path, full_disk):
    from geoloss import datasets, models
    from geoloss import features as ft
    from geoloss.datasets.torchdata import decoded_frames

    model = models.build("efficientnet-lite0", seed=0, freeze_backbone=True, pretrained=False)
    table = datasets.read_dataset(tiny_scene)
    with pytest.MonkeyPatch.context() as mp:  # the frames fit; only the features do not
        mp.setattr(os, "posix_fallocate", lambda fd, offset, length: None)
        decoded_frames(table["image"][table["split"] == "test"], 48, cache_dir=tmp_path / "frames")  # the test split's
    with pytest.raises(DiskFullError) as err:
        ft.extract_features(model, table, "test", 48, 32, progress=False, root=tmp_path)
    line = str(err.value)
    entries = tmp_path / "features"
    assert line.startswith(f"{entries}/efficientnet-lite0-test-")
    assert ".tmp-" not in line and "\n" not in line
    assert "no space left on the device writing the feature cache (needs about" in line
    assert all("/features/" in f for f in full_disk)
    assert _files(entries) == []  # neither the entry nor its temporary


def test_too_little_room_for_the_features_stops_after_the_first_batch(tiny_scene, tmp_path,
                                                                      monkeypatch):
    """Not after the backbone has run over every frame, as it did when the features were
    written at the end."""
    from geoloss import datasets, models
    from geoloss import features as ft
    from geoloss.datasets.torchdata import decoded_frames

    model = models.build("efficientnet-lite0", seed=0, freeze_backbone=True, pretrained=False)
    table = datasets.read_dataset(tiny_scene)
    decoded_frames(table["image"][table["split"] == "test"], 48, cache_dir=tmp_path / "frames")  # the test split's
    batches = []
    real = model.features
    monkeypatch.setattr(model, "features", lambda x: batches.append(len(x)) or real(x))
    monkeypatch.setattr(shutil, "disk_usage",
                        lambda path: SimpleNamespace(total=1 << 30, used=1 << 30, free=100))
    with pytest.raises(DiskFullError, match=r"efficientnet-lite0-test-[0-9a-f]+: no space left .*"
                                            r"writing the feature cache \(needs about"):
        ft.extract_features(model, table, "test", 48, 32, batch_size=1, progress=False,
                            root=tmp_path)
    assert batches == [1]  # one of the four frames
    assert _files(tmp_path / "features") == []


# --- GEOLOSS_CACHE that cannot be a cache ----------------------------------------------------------------


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder nobody may write to: a read-only tmpfs as root (permissions do not stop root),
    a 0555 folder otherwise."""
    folder = tmp_path / "ro"
    if os.geteuid() == 0:
        yield from _tmpfs(folder, "ro,size=1m")
    else:
        folder.mkdir()
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(0o755)


@pytest.mark.parametrize("where", ["a file", "under a file", "read-only"])
def test_a_cache_root_that_cannot_be_a_folder_is_one_line_naming_geoloss_cache(
        where, tmp_path, monkeypatch, capsys, request):
    a_file = tmp_path / "cache.txt"
    a_file.write_text("not a folder")
    root = {"a file": a_file, "under a file": a_file / "sub" / "cache"}.get(where)
    if root is None:
        root = request.getfixturevalue("read_only_folder") / "cache"
    monkeypatch.setenv("GEOLOSS_CACHE", str(root))
    monkeypatch.setenv("GEOLOSS_DATA", str(tmp_path / "data"))
    code, out, err = _run(["scenes", "render", "chess", "--profile", "smoke", "--quiet"], capsys)
    line = _one_line_error(err)
    assert code == 2 and out == ""
    assert line.startswith(f"geoloss: error: {root}") and f"GEOLOSS_CACHE={root}" in line
    why = {"a file": f"{a_file} is a file, not a folder", "under a file": f"{a_file} is a file",
           "read-only": "read-only file system" if os.geteuid() == 0 else "not writable"}[where]
    assert why in line
    assert a_file.read_text() == "not a folder"


def test_a_cache_root_that_cannot_be_made_is_a_geolosserror_in_the_library(tmp_path, monkeypatch):
    from geoloss.datasets.torchdata import decoded_frames

    monkeypatch.delenv("GEOLOSS_CACHE", raising=False)
    a_file = tmp_path / "f"
    a_file.write_text("x")
    images = _images(tmp_path / "images", 1)
    with pytest.raises(GeolossError, match=f"{a_file} is a file, not a folder"):
        decoded_frames(images, 48, cache_dir=a_file / "frames")
    with pytest.raises(GeolossError, match="point GEOLOSS_CACHE at a writable folder"):
        cache.cached_dir("s", {}, lambda d: None, root=a_file)
