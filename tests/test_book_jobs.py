"""Several chapters at once (``geoloss book --jobs``): they overlap, a chapter that reuses
another's steps waits for it, a failure stops the rest cleanly, and the declared ``reuses``
name earlier chapters (test_book.py checks them against the smoke chapters' cache trace)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

from geoloss import book
from geoloss.errors import GeolossError

ROOT = Path(__file__).resolve().parents[1]

# a chapter sleeps long enough that two started together overlap whatever the kernel start costs
SLEEP = "import time\ntime.sleep(3)"


def _layout(tmp_path: Path, chapters: dict[str, dict], jobs: int | str = 2, extra: str = "") -> book.BookLayout:
    """A book of tiny chapters: name -> {"source": code, "reuses": [...], "reads": bool}."""
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "src" / "geoloss").mkdir(parents=True)
    (tmp_path / "book" / "params").mkdir(parents=True)
    toc = "".join(f"      - file: chapters/{n}\n" for n in chapters)
    (tmp_path / "book" / "_toc.yml").write_text(f"format: jb-book\nroot: intro\nparts:\n  - caption: A\n    chapters:\n{toc}")
    (tmp_path / "book" / "params" / "mine.yaml").write_text(f"jobs: {jobs}\n{extra}notebooks: {{}}\n")
    for name, spec in chapters.items():
        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_code_cell("profile = 'mine'", metadata={"tags": ["parameters"]}),
                    nbformat.v4.new_code_cell(spec.get("source", SLEEP))]
        nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
        nb.metadata["language_info"] = {"name": "python"}
        meta = {}
        if spec.get("reuses"):
            meta["reuses"] = spec["reuses"]
        if spec.get("reads"):
            meta["reads_chapters"] = True
        if spec.get("alone"):
            meta["alone"] = True
        if meta:
            nb.metadata["geoloss"] = meta
        nbformat.write(nb, tmp_path / "notebooks" / f"{name}.ipynb")
    return book.BookLayout(tmp_path)


def _overlap(a: dict, b: dict) -> bool:
    return a["started"] < b["finished"] and b["started"] < a["finished"]


@pytest.mark.slow
def test_two_chapters_run_at_once_and_one_that_reuses_another_waits_for_it(tmp_path):
    layout = _layout(tmp_path, {"one": {}, "two": {}, "three": {"reuses": ["one"]},
                                "results": {"reads": True, "source": "x = 1"}})
    rows = {r["notebook"]: r for r in book.execute_notebooks("mine", layout=layout, progress=False)}
    assert [r["status"] for r in rows.values()] == ["executed"] * 4
    assert list(rows) == ["one", "two", "three", "results"]  # book order, however they finished
    assert _overlap(rows["one"], rows["two"])  # jobs: 2
    assert rows["three"]["started"] >= rows["one"]["finished"]  # it reuses one's steps
    # the reader runs after every other chapter: its key holds theirs
    assert rows["results"]["started"] >= max(rows[n]["finished"] for n in ("one", "two", "three"))
    again = {r["notebook"]: r["status"] for r in book.execute_notebooks("mine", layout=layout, progress=False)}
    assert set(again.values()) == {"up to date"}


@pytest.mark.slow
def test_a_chapter_that_reports_wall_times_runs_with_no_other_beside_it(tmp_path):
    # two outlasts one by seconds: when one ends, three starts beside it (timed waits for idle)
    layout = _layout(tmp_path, {"one": {}, "timed": {"alone": True},
                                "two": {"source": "import time\ntime.sleep(9)"}, "three": {}})
    rows = {r["notebook"]: r for r in book.execute_notebooks("mine", layout=layout, progress=False)}
    for other in ("one", "two", "three"):
        assert not _overlap(rows["timed"], rows[other]), other
    assert _overlap(rows["two"], rows["three"])  # the others still pair up


@pytest.mark.slow
def test_a_profile_can_let_the_alone_chapters_pair_up(tmp_path):
    """``alone: false`` (smoke's: its wall times mean nothing) runs them beside the others."""
    layout = _layout(tmp_path, {"one": {}, "timed": {"alone": True}}, extra="alone: false\n")
    rows = {r["notebook"]: r for r in book.execute_notebooks("mine", layout=layout, progress=False)}
    assert _overlap(rows["one"], rows["timed"])


@pytest.mark.slow
def test_a_failing_chapter_stops_new_ones_and_lets_the_running_one_finish(tmp_path):
    layout = _layout(tmp_path, {"bad": {"source": "raise ValueError('no such scene')"},
                                "slow": {}, "later": {"reuses": ["bad"]}})
    with pytest.raises(book.NotebookFailed, match=r"bad\.ipynb: cell \d+ .*raised ValueError: no such scene"):
        book.execute_notebooks("mine", layout=layout, progress=False)
    assert (layout.chapters / "slow.ipynb").is_file()  # it was running: it finished
    assert not (layout.chapters / "later.ipynb").exists()  # it waited on the failed one
    assert not (layout.chapters / "bad.ipynb").exists()  # its executed copy is in _build/failed
    assert (layout.book / "_build" / "failed" / "bad.ipynb").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [1, 2])
def test_keep_going_runs_the_others_and_reports_the_failure_as_a_row(tmp_path, jobs):
    layout = _layout(tmp_path, {"bad": {"source": "raise ValueError('no such scene')"},
                                "fine": {"source": "x = 1"}, "later": {"reuses": ["bad"], "source": "x = 1"}})
    rows = {r["notebook"]: r for r in book.execute_notebooks("mine", layout=layout, progress=False,
                                                              jobs=jobs, keep_going=True)}
    assert rows["bad"]["status"] == "failed" and "raised ValueError: no such scene" in rows["bad"]["error"]
    assert rows["fine"]["status"] == "executed"
    assert rows["later"]["status"] == "skipped" and "reuses bad, which failed" in rows["later"]["error"]


@pytest.mark.parametrize("jobs", ["0", "two", "1.5"])
def test_a_bad_jobs_value_is_one_line_naming_the_profile(tmp_path, jobs):
    layout = _layout(tmp_path, {"one": {"source": "x = 1"}}, jobs=jobs)
    with pytest.raises(GeolossError, match=r"mine\.yaml: 'jobs' must be a whole number"):
        book.execute_notebooks("mine", layout=layout, progress=False)


def test_a_bad_alone_value_is_one_line_naming_the_profile(tmp_path):
    layout = _layout(tmp_path, {"one": {"source": "x = 1"}}, extra="alone: sometimes\n")
    with pytest.raises(GeolossError, match=r"mine\.yaml: 'alone' must be true or false"):
        book.execute_notebooks("mine", layout=layout, progress=False)


def test_reuses_form_no_cycle_and_name_chapters():
    """Every chapter's ``reuses`` names a chapter earlier in the book (so book order, which
    --jobs 1 follows, satisfies them all, and they cannot wait on each other)."""
    chapters = book.chapter_names()
    for i, name in enumerate(chapters):
        for other in book._reuses(ROOT / "notebooks" / f"{name}.ipynb"):
            assert other in chapters[:i], f"{name} reuses {other!r}, which is not an earlier chapter"
