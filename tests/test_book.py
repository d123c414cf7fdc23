"""The notebook → book pipeline: profiles, clean notebooks, papermill execution, the HTML build."""

import json
import os
import re
import shutil
from pathlib import Path

import nbformat
import numpy as np
import pytest

from geoloss import book
from geoloss.cli import main
from geoloss.errors import GeolossError

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
LAYOUT = book.BookLayout(ROOT)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_notebook_has_no_outputs_and_a_parameters_cell(path):
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in code)
    tagged = [c for c in code if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(tagged) == 1 and "profile" in "".join(tagged[0]["source"])


def test_every_notebook_is_a_chapter_and_every_profile_loads():
    assert sorted(book.chapter_names(LAYOUT)) == sorted(p.stem for p in NOTEBOOKS)
    for profile in book.profile_names():
        data = book.load_profile(profile, LAYOUT)
        for name in data.get("notebooks", {}):
            assert (ROOT / "notebooks" / f"{name}.ipynb").is_file(), f"{profile}: {name}"
        assert book.notebook_parameters(profile, "datasets", LAYOUT)["profile"] == profile


def test_bad_profile_names_the_file_and_line(tmp_path):
    layout = book.BookLayout(tmp_path)
    layout.params.mkdir(parents=True)
    (layout.params / "broken.yaml").write_text("notebooks:\n  datasets: {a: 1\n")
    with pytest.raises(GeolossError, match=r"broken\.yaml:\d+: invalid YAML"):
        book.load_profile("broken", layout)
    with pytest.raises(GeolossError, match="no such profile"):
        book.load_profile("nope", layout)


def test_cli_help_lists_subcommands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for command in ("book", "datasets"):
        assert command in out


@pytest.fixture(scope="module")
def smoke_layout(tmp_path_factory):
    """A throw-away copy of the book whose notebooks and library are the checkout's own."""
    root = tmp_path_factory.mktemp("bookcopy")
    (root / "notebooks").symlink_to(ROOT / "notebooks")
    (root / "src").symlink_to(ROOT / "src")
    shutil.copytree(ROOT / "book", root / "book", ignore=shutil.ignore_patterns("_build", "chapters", "_vendor"))
    # every cache lookup of the chapters, after the chapter (test_chapters_sharing_cached_steps_declare_it)
    previous = os.environ.get("GEOLOSS_CACHE_TRACE")
    os.environ["GEOLOSS_CACHE_TRACE"] = str(root / "cache-trace.txt")
    yield book.BookLayout(root)
    if previous is None:
        os.environ.pop("GEOLOSS_CACHE_TRACE", None)
    else:
        os.environ["GEOLOSS_CACHE_TRACE"] = previous


@pytest.fixture(scope="module")
def smoke_chapters(smoke_layout, request) -> dict[str, dict]:
    """The smoke chapters this session selected, executed once as ``make book`` does (the
    profile's ``jobs`` at a time), a failing one a row (``keep_going``). Rows by name."""
    names = sorted({item.callspec.params["name"] for item in request.session.items
                    if getattr(item, "originalname", None) == "test_notebook_runs_at_smoke_profile"})
    ordered = [n for n in book.chapter_names(smoke_layout) if n in names]
    rows = book.execute_notebooks("smoke", ordered, layout=smoke_layout, progress=False, keep_going=True)
    return {r["notebook"]: r for r in rows}


@pytest.mark.notebooks
@pytest.mark.parametrize("name", [p.stem for p in NOTEBOOKS])
def test_notebook_runs_at_smoke_profile(smoke_layout, smoke_chapters, name):
    row = smoke_chapters[name]
    assert row["status"] in ("executed", "up to date"), row.get("error")
    executed = nbformat.read(smoke_layout.chapters / f"{name}.ipynb", as_version=4)
    errors = [o for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    assert executed.metadata["geoloss"]["parameters"]["profile"] == "smoke"
    # unchanged notebook, parameters and library: not executed again
    again = book.execute_notebooks("smoke", [name], layout=smoke_layout, progress=False)
    assert again[0]["status"] == "up to date"


@pytest.mark.notebooks
def test_chapters_sharing_cached_steps_declare_it(smoke_layout):
    """Two chapters executed at once (``geoloss book --jobs 2``) would both compute a step they
    share; so of the chapters whose cache lookups (the trace of the smoke chapters executed
    above, warm or cold: a hit counts as a build) met the same entry, every one must declare
    the first in book order in its ``reuses``, directly or through a chapter it declares: that
    one then always ends first and builds it, the others only read it."""
    trace = smoke_layout.root / "cache-trace.txt"
    if not trace.is_file():
        pytest.skip("no smoke chapter executed in this session (-k)")
    touched: dict[str, set[str]] = {}
    for line in trace.read_text().splitlines():
        chapter, _, entry = line.split(" ", 2)
        touched.setdefault(entry, set()).add(chapter)
    chapters = book.chapter_names(smoke_layout)
    declared = {n: set(book._reuses(smoke_layout.notebooks / f"{n}.ipynb")) for n in chapters}

    def closure(name: str) -> set[str]:
        out: set[str] = set()
        todo = list(declared[name])
        while todo:
            if (n := todo.pop()) not in out:
                out.add(n)
                todo.extend(declared[n])
        return out

    missing = set()
    for entry, users in touched.items():
        first, *others = sorted(users & set(chapters), key=chapters.index) or [None]
        missing |= {(other, first, entry) for other in others if first not in closure(other)}
    assert not missing, "\n".join(f"{a} shares {e} with {b}: add {b!r} to its reuses"
                                   for a, b, e in sorted(missing))


@pytest.mark.book
def test_book_builds_html(smoke_layout):
    book.execute_notebooks("smoke", layout=smoke_layout, progress=False)
    index = book.build_html(smoke_layout)
    assert index.is_file()
    html = smoke_layout.html
    math_pages = 0
    for name in book.chapter_names(smoke_layout):
        page = (html / "chapters" / f"{name}.html").read_text()
        assert "Traceback" not in page
        # MathJax comes from the book itself, not a CDN: the math renders offline
        scripts = re.findall(r'<script[^>]*src="([^"]*mathjax[^"]*)"', page, flags=re.I)
        assert all(s.startswith("../_static/mathjax/") for s in scripts), scripts
        assert not re.search(r"""https?://[^"']*mathjax""", page, flags=re.I)
        # nothing else from the network either: the progress bars' widgets are static text in
        # the executed chapters, so no widget manager or require.js comes from a CDN
        remote = re.findall(r'<(?:script|link|img|iframe)[^>]*(?:src|href)="(https?:[^"]*)"', page, flags=re.I)
        assert not remote, (name, remote)
        assert "widget-state+json" not in page and "widget-view+json" not in page
        assert "tag_hide-input" in page  # the code cells are collapsed
        math_pages += bool(scripts)
    assert math_pages >= 1  # chapter 3.1 writes eq. aggstd in LaTeX
    # 2.1's result tables keep their row labels: a reader can tell ID 0 from the mean pose
    page = (html / "chapters" / "2.1-loss-formulations.html").read_text()
    assert re.search(r"<th[^>]*>\s*ID 0\s*</th>", page) and re.search(r"<th[^>]*>\s*mean training pose\s*</th>", page)
    assert (html / "_static" / "mathjax" / "tex-chtml.js").is_file()
    assert (html / "_static" / "mathjax" / "output" / "chtml" / "fonts" / "woff-v2" / "MathJax_Main-Regular.woff").is_file()


@pytest.fixture(scope="module")
def built_book(smoke_layout):
    """The smoke book's HTML (built by :func:`test_book_builds_html` when it ran first)."""
    if not (smoke_layout.html / "index.html").is_file():
        book.execute_notebooks("smoke", layout=smoke_layout, progress=False)
        book.build_html(smoke_layout)
    return smoke_layout


@pytest.mark.book
def test_a_browser_shows_the_front_page_and_a_chapter(built_book, tmp_path):
    """Headless Chromium (offline: its proxy is unreachable) renders the front page and the
    primer; the screenshots are not blank: text, a sidebar and figures make them vary."""
    from PIL import Image

    for page in ("index.html", "chapters/2.0-primer.html"):
        png = book.screenshot(built_book.html / page, tmp_path / f"{Path(page).stem}.png", size=(1280, 900))
        with Image.open(png) as im:
            assert im.size == (1280, 900)
            grey = np.asarray(im.convert("L"), float)
        assert grey.std() > 20 and (grey < 100).mean() > 0.01, f"{page} looks blank"


@pytest.mark.book
def test_math_renders_offline_in_a_browser(built_book):
    """Every math element of the primer is typeset by the book's own MathJax with the network
    cut off (no CDN could have served it), and none is a MathJax error."""
    page = built_book.html / "chapters" / "2.0-primer.html"
    static = len(re.findall(r'class="math', page.read_text()))
    dom = book.rendered_dom(page)
    assert static >= 4
    assert len(re.findall(r"<mjx-container", dom)) >= static
    assert "<mjx-merror" not in dom


@pytest.mark.book
def test_no_page_of_the_book_requests_anything_from_the_network(built_book):
    """Every page of the built book, loaded in headless Chromium with its scripts run, asks the
    network for nothing (Chromium's net log records each request, even a failed one): the book
    reads offline, widgets, MathJax and search included."""
    pages = [p for p in sorted(built_book.html.rglob("*.html")) if "_static" not in p.parts]
    assert len(pages) >= len(book.chapter_names(built_book))
    requests = {str(p.relative_to(built_book.html)): book.network_requests(p) for p in pages}
    assert not any(requests.values()), {page: urls for page, urls in requests.items() if urls}


def test_network_requests_records_what_a_page_fetches(tmp_path):
    """The request log is not vacuous: a page with a CDN script, a remote stylesheet and a
    ``fetch`` shows all three; its local image is not a network request."""
    page = tmp_path / "p.html"
    page.write_text('<html><head><script src="https://cdn.example.org/x.js"></script>'
                    '<link rel="stylesheet" href="http://example.com/a.css"></head><body>'
                    '<img src="local.png"><script>fetch("https://api.example.net/q").catch(() => 0)</script>'
                    "</body></html>")
    assert sorted(book.network_requests(page)) == ["http://example.com/a.css", "https://api.example.net/q",
                                                   "https://cdn.example.org/x.js"]


@pytest.mark.book
def test_every_link_image_and_table_of_the_book_resolves(built_book):
    assert book.broken_references(built_book.html) == []
    for name in book.chapter_names(built_book):
        executed = nbformat.read(built_book.chapters / f"{name}.ipynb", as_version=4)
        tables = sum("<table" in "".join(o.get("data", {}).get("text/html", ""))
                     for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", []))
        images = sum("image/png" in o.get("data", {})
                     for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", []))
        page = (built_book.html / "chapters" / f"{name}.html").read_text()
        assert page.count("<table") >= tables, name
        assert len(re.findall(r"<img ", page)) >= images, name


def test_broken_references_names_the_page_and_the_target(tmp_path):
    (tmp_path / "a.html").write_text('<p id="here"><a href="b.html#there">b</a><a href="#here">x</a>'
                                     '<img src="missing.png"><img src="https://example.org/x.png">'
                                     '<a href="https://example.org">ok</a></p>')
    (tmp_path / "b.html").write_text('<p id="elsewhere"></p>')
    problems = book.broken_references(tmp_path)
    assert problems == ["a.html: link b.html#there (no #there)", "a.html: image missing.png (no missing.png)",
                        "a.html: image from the network https://example.org/x.png"]


def test_failing_notebook_names_itself_and_the_cell(tmp_path):
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell("profile = 'smoke'")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell("1 / 0")]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    src = tmp_path / "notebooks" / "broken.ipynb"
    src.parent.mkdir()
    nbformat.write(nb, src)
    out = tmp_path / "book" / "chapters" / "broken.ipynb"
    with pytest.raises(book.NotebookFailed, match=r"broken\.ipynb: cell \d+ .*ZeroDivisionError"):
        book.execute_notebook(src, out, {"profile": "smoke"})
    assert not out.exists()  # nothing half-written where the book reads chapters
    assert (tmp_path / "book" / "_build" / "failed" / "broken.ipynb").is_file()


def test_no_typed_results_in_any_chapter():
    # every number of ours in a chapter is a cell's output; markdown quotes only the thesis
    offending = [line for nb in sorted((ROOT / "notebooks").glob("*.ipynb"))
                 for line in book.typed_results(nb)]
    assert not offending, "results typed into markdown:\n" + "\n".join(offending)


def test_typed_results_catches_a_typed_number_and_spares_the_thesis(tmp_path):
    nb = {"cells": [{"cell_type": "markdown", "source": [
        "Our network reaches 0.31 m on Chess. The thesis reports 0.32 m / 8.12°.\n\n",
        "> quoted: 7.04°\n\n", "The table `tab:lossforms` lists 0.37 m. Code `1 m` is not prose."]}]}
    path = tmp_path / "x.ipynb"
    path.write_text(json.dumps(nb))
    found = book.typed_results(path)
    assert found == ["x.ipynb cell 0: Our network reaches 0.31 m on Chess."]


def test_a_profile_scheduler_sends_the_chapters_grids_to_dask(tmp_path, monkeypatch):
    from geoloss.experiments import runs

    layout = book.BookLayout(tmp_path)
    layout.params.mkdir(parents=True)
    (layout.params / "cluster.yaml").write_text("scheduler: tcp://head:8786\nnotebooks: {}\n")
    assert book.profile_environment("cluster", layout) == {"GEOLOSS_SCHEDULER": "tcp://head:8786"}
    (layout.params / "plain.yaml").write_text("notebooks: {}\n")
    assert book.profile_environment("plain", layout) == {}
    (layout.params / "bad.yaml").write_text("scheduler: 8786\n")
    with pytest.raises(GeolossError, match=r"bad.yaml: 'scheduler' must be a Dask scheduler address"):
        book.profile_environment("bad", layout)
    # the grids read it: with $GEOLOSS_SCHEDULER set, the executor is Dask's (not started here)
    monkeypatch.setenv("GEOLOSS_SCHEDULER", "tcp://head:8786")
    made = []
    monkeypatch.setattr(runs, "DaskExecutor", lambda scheduler: made.append(scheduler) or "dask")
    assert runs.executor(workers=2) == "dask" and made == ["tcp://head:8786"]
    monkeypatch.delenv("GEOLOSS_SCHEDULER")
    assert isinstance(runs.executor(workers=2), runs.LocalProcesses)


def test_mathjax_is_installed_once_and_atomically(tmp_path):
    layout = book.BookLayout(tmp_path)
    (tmp_path / "book").mkdir()
    target = book.install_mathjax(layout)
    assert (target / "tex-chtml.js").is_file() and (target / ".version").read_text().startswith("3.")
    mtime = (target / "tex-chtml.js").stat().st_mtime_ns
    assert book.install_mathjax(layout) == target  # the same version: nothing copied again
    assert (target / "tex-chtml.js").stat().st_mtime_ns == mtime
    assert [p.name for p in target.parent.iterdir()] == ["mathjax"]  # no temporary left


def test_the_results_chapter_is_stale_when_another_chapter_changed(tmp_path, monkeypatch):
    """Its execution key holds the other chapters' keys: re-executing one of them re-executes it."""
    layout = book.BookLayout(tmp_path)
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "src" / "geoloss").mkdir(parents=True)
    (tmp_path / "book" / "params").mkdir(parents=True)
    (tmp_path / "book" / "_toc.yml").write_text(
        "format: jb-book\nroot: intro\nparts:\n  - caption: A\n    chapters:\n      - file: chapters/one\n      - file: chapters/results\n")
    (tmp_path / "book" / "params" / "smoke.yaml").write_text("notebooks:\n  one: {}\n  results: {}\n")
    for name, reads in (("one", False), ("results", True)):
        nb = nbformat.v4.new_notebook()
        nb.cells = [nbformat.v4.new_code_cell("profile = 'smoke'\nvalue = 1", metadata={"tags": ["parameters"]})]
        nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
        nb.metadata["language_info"] = {"name": "python"}
        if reads:
            nb.metadata["geoloss"] = {"reads_chapters": True}
        nbformat.write(nb, tmp_path / "notebooks" / f"{name}.ipynb")
    first = {r["notebook"]: r["status"] for r in book.execute_notebooks("smoke", layout=layout, progress=False)}
    assert first == {"one": "executed", "results": "executed"}
    again = {r["notebook"]: r["status"] for r in book.execute_notebooks("smoke", layout=layout, progress=False)}
    assert again == {"one": "up to date", "results": "up to date"}
    nb = nbformat.read(tmp_path / "notebooks" / "one.ipynb", as_version=4)
    nb.cells[0].source += "\nvalue = 2"
    nbformat.write(nb, tmp_path / "notebooks" / "one.ipynb")
    third = {r["notebook"]: r["status"] for r in book.execute_notebooks("smoke", layout=layout, progress=False)}
    assert third == {"one": "executed", "results": "executed"}
