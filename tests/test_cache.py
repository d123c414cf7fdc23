"""The content-addressed step cache: build once, rebuild on a changed input, never half-written."""

import pytest

from geoloss import cache


def test_builds_once_per_config(tmp_path):
    calls = []

    def build(folder):
        calls.append(folder)
        (folder / "out.txt").write_text("hello")

    a = cache.cached_dir("render", {"scene": "chess", "n": 3}, build, root=tmp_path)
    b = cache.cached_dir("render", {"n": 3, "scene": "chess"}, build, root=tmp_path)
    assert a == b and len(calls) == 1
    assert (a / "out.txt").read_text() == "hello"
    c = cache.cached_dir("render", {"scene": "chess", "n": 4}, build, root=tmp_path)
    assert c != a and len(calls) == 2
    assert cache.is_cached("render", {"scene": "chess", "n": 4}, root=tmp_path)
    cache.cached_dir("render", {"scene": "chess", "n": 4}, build, root=tmp_path, overwrite=True)
    assert len(calls) == 3


def test_input_file_contents_are_part_of_the_key(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("v1")
    k1 = cache.step_key("s", {}, [src])
    src.write_text("v2")
    assert cache.step_key("s", {}, [src]) != k1


def test_failed_build_leaves_nothing(tmp_path):
    def build(folder):
        (folder / "partial.bin").write_bytes(b"x" * 10)
        raise RuntimeError("killed midway")

    with pytest.raises(RuntimeError):
        cache.cached_dir("train", {"seed": 0}, build, root=tmp_path)
    assert list((tmp_path / "train").iterdir()) == []
    assert not cache.is_cached("train", {"seed": 0}, root=tmp_path)


def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "sub" / "ckpt.bin"
    cache.atomic_write_bytes(target, b"old")
    cache.atomic_write_bytes(target, b"new contents")
    assert target.read_bytes() == b"new contents"
    assert [p.name for p in target.parent.iterdir()] == ["ckpt.bin"]


def test_folder_fingerprint_separates_names_from_contents(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "a").write_text("bc")
    (b / "ab").write_text("c")
    assert cache.file_fingerprint(a) != cache.file_fingerprint(b)


def test_atomic_write_gives_the_usual_file_mode(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        target = cache.atomic_write_bytes(tmp_path / "f.txt", b"x")
    finally:
        os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o644
