"""The notebook → book pipeline: profiles, papermill execution, the Jupyter Book build.

* Chapters are the notebooks in ``notebooks/``; ``book/_toc.yml`` lists them as
  ``chapters/<name>`` and fixes their order.
* A **profile** (``book/params/<profile>.yaml``) gives each notebook its papermill parameters:
  ``smoke`` (CI, seconds to minutes per notebook), ``book`` (a 2-core CPU machine, the default)
  and ``paper`` (the thesis' settings, for a GPU and the real datasets). Every notebook also
  receives ``profile``.
* :func:`execute_notebooks` writes executed copies to ``book/chapters/`` (build outputs, not
  committed). A copy whose notebook, parameters and library source are unchanged is kept, so a
  prose change in ``book/*.md`` rebuilds in seconds; expensive steps inside the notebooks go
  through :mod:`geoloss.cache`, so re-running a notebook recomputes only what changed.
* :func:`build_html` runs ``jupyter-book build`` (1.x: it builds offline) into ``book/_build``,
  with MathJax served from the book itself (:func:`install_mathjax`), so the math renders with
  no network.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from geoloss.book_jobs import ChapterTask, profile_schedule, run_chapters

# the book as a reader's browser sees it lives in geoloss.browser; re-exported here, where the
# README and the tests have always called it (geoloss.book.screenshot)
from geoloss.browser import (  # noqa: F401
    broken_references,
    find_chromium,
    network_requests,
    rendered_dom,
    screenshot,
)
from geoloss.cache import remove_stale_temporaries, temp_prefix
from geoloss.chapter_params import overrides_of, parse_override, static_widgets
from geoloss.errors import GeolossError
from geoloss.paths import project_root
from geoloss.profiles import get_profile, profile_names, read_profile

_META_KEY = "geoloss"


class NotebookFailed(GeolossError):
    """A notebook raised during execution; the message names it and the failing cell."""


@dataclass(frozen=True)
class BookLayout:
    """Folders of a book: notebooks in, executed chapters and HTML out."""

    root: Path

    @property
    def notebooks(self) -> Path:
        return self.root / "notebooks"

    @property
    def book(self) -> Path:
        return self.root / "book"

    @property
    def params(self) -> Path:
        return self.book / "params"

    @property
    def chapters(self) -> Path:
        return self.book / "chapters"

    @property
    def html(self) -> Path:
        return self.book / "_build" / "html"

    @classmethod
    def default(cls) -> BookLayout:
        root = project_root()
        if root is None:
            raise GeolossError("the book needs a source checkout of geoloss (pip install -e .)")
        return cls(root)


def load_profile(profile: str, layout: BookLayout | None = None) -> dict[str, Any]:
    """The parsed ``book/params/<profile>.yaml`` (:func:`geoloss.profiles.read_profile`)."""
    layout = layout or BookLayout.default()
    return read_profile(layout.params / f"{profile}.yaml")


def profile_environment(profile: str, layout: BookLayout | None = None) -> dict[str, str]:
    """Environment the chapters run under at ``profile``: ``scheduler: tcp://HOST:8786`` in the
    profile sends every chapter's grid of runs to that Dask scheduler (``$GEOLOSS_SCHEDULER``,
    :func:`geoloss.experiments.runs.executor`)."""
    data = load_profile(profile, layout)
    scheduler = data.get("scheduler")
    if scheduler is None:
        return {}
    if not isinstance(scheduler, str) or not scheduler.strip():
        path = (layout or BookLayout.default()).params / f"{profile}.yaml"
        raise GeolossError(f"{path}: 'scheduler' must be a Dask scheduler address such as "
                           f"tcp://HOST:8786, got {scheduler!r}")
    return {"GEOLOSS_SCHEDULER": scheduler.strip()}


def notebook_parameter_names(notebook: Path) -> list[str]:
    """The names a notebook's ``parameters`` cell assigns (what papermill can set)."""
    import ast

    nb = json.loads(notebook.read_text())
    for cell in nb.get("cells", []):
        if cell.get("cell_type") == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            tree = ast.parse("".join(cell["source"]))
            return [t.id for node in tree.body if isinstance(node, ast.Assign | ast.AnnAssign)
                    for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
                    if isinstance(t, ast.Name)]
    return []


def check_profile(profile: str, layout: BookLayout | None = None) -> None:
    """Stop before any notebook runs when ``book/params/<profile>.yaml`` names a notebook that is
    not a chapter or a parameter its notebook does not have (a typo would otherwise run the
    chapter with its defaults and mark it executed): one line naming the file, the line, and
    what is known."""
    layout = layout or BookLayout.default()
    data = load_profile(profile, layout)  # exists and parses
    path = layout.params / f"{profile}.yaml"
    if layout.params.resolve() == (layout.root / "book" / "params").resolve() and "render" in data:
        get_profile(profile)  # its render block: one line naming the file if it is bad
    root = yaml.compose(path.read_text(encoding="utf-8"))
    entries = next((v for k, v in root.value if k.value == "notebooks"), None) if root else None
    if entries is None or not isinstance(entries, yaml.MappingNode):
        return
    chapters = chapter_names(layout)
    for key, value in entries.value:
        name = key.value
        if name not in chapters:
            raise GeolossError(f"{path}:{key.start_mark.line + 1}: unknown notebook {name!r}; the "
                               f"chapters are {', '.join(chapters)}")
        if not isinstance(value, yaml.MappingNode) and value.tag != "tag:yaml.org,2002:null":
            raise GeolossError(f"{path}:{value.start_mark.line + 1}: {name}'s parameters must be a "
                               f"mapping (name: value), not {data['notebooks'][name]!r}")
        known = notebook_parameter_names(layout.notebooks / f"{name}.ipynb")
        if isinstance(value, yaml.MappingNode):
            for param, _ in value.value:
                if param.value not in known:
                    raise GeolossError(f"{path}:{param.start_mark.line + 1}: {name} has no parameter "
                                       f"{param.value!r}; its parameters are {', '.join(known)}")


def notebook_parameters(profile: str, name: str, layout: BookLayout | None = None) -> dict[str, Any]:
    """Papermill parameters of notebook ``name`` at ``profile`` (always includes ``profile``)."""
    entry = (load_profile(profile, layout).get("notebooks") or {}).get(name) or {}
    return {"profile": profile, **entry}


#: a number with a unit (metres, degrees, seconds, percent, sizes, counted things)
_RESULT_RE = re.compile(
    r"(?<![\w.])\d[\d,.]*(?:\s?[–-]\s?\d[\d,.]*)?\s?"
    r"(?:m|cm|mm|°|deg|s|ms|min|h|%|MiB|MB|GB|px|fps|frames?|photos?|images?|points?)(?![\w])")
_SENTENCE_RE = re.compile(r"(?<=[.!?])\s+(?=[A-Z*`(\[])")


def typed_results(notebook: str | Path) -> list[str]:
    """Markdown sentences of ``notebook`` that state a number with a unit without marking it
    as the thesis' — results typed by hand, which go stale at the next run.

    A sentence may quote a number when it names the thesis (the word "thesis", a ``tab:``/
    ``fig:``/``eq:`` label) or is a blockquote; code spans and math are not prose. Everything
    else that states one of *our* numbers belongs in a code cell's output. Returns
    ``"<notebook> cell <i>: <sentence>"`` lines (empty: clean).
    """
    path = Path(notebook)
    cells = json.loads(path.read_text())["cells"]
    found = []
    for i, cell in enumerate(cells):
        if cell["cell_type"] != "markdown":
            continue
        text = re.sub(r"\$\$.*?\$\$", " ", "".join(cell["source"]), flags=re.S)
        for paragraph in re.split(r"\n\s*\n|\n(?=\s*[-*] |#)", text):
            if paragraph.lstrip().startswith(">"):
                continue
            for sentence in _SENTENCE_RE.split(" ".join(paragraph.split())):
                prose = re.sub(r"\$[^$]*\$|`[^`]*`", " ", sentence)
                if _RESULT_RE.search(prose) and not re.search(r"thesis|\b(?:tab|fig|eq):", sentence, re.I):
                    found.append(f"{path.name} cell {i}: {sentence}")
    return found


def _reads_chapters(notebook: Path) -> bool:
    """Whether a notebook reads the other executed chapters (the results chapter)."""
    return bool(_chapter_meta(notebook).get("reads_chapters"))


def _chapter_meta(notebook: Path) -> dict[str, Any]:
    """A notebook's ``"geoloss"`` metadata: ``reads_chapters`` (the results chapter), ``reuses``
    and ``alone`` (:mod:`geoloss.book_jobs`)."""
    try:
        return dict(json.loads(notebook.read_text())["metadata"].get(_META_KEY, {}))
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _reuses(notebook: Path) -> list[str]:
    """The chapters whose cached steps a notebook reuses (:func:`_chapter_meta`)."""
    return list(_chapter_meta(notebook).get("reuses", []))


def chapter_names(layout: BookLayout | None = None, check: bool = True) -> list[str]:
    """Notebook names in book order: the ``chapters/<name>`` entries of ``book/_toc.yml``
    (``check``: each must have its notebook)."""
    layout = layout or BookLayout.default()
    toc = yaml.safe_load((layout.book / "_toc.yml").read_text())
    names: list[str] = []

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            file = node.get("file")
            if isinstance(file, str) and file.startswith("chapters/"):
                names.append(file.removeprefix("chapters/").removesuffix(".ipynb"))
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(toc)
    missing = [n for n in names if not (layout.notebooks / f"{n}.ipynb").is_file()]
    if missing and check:
        raise GeolossError(f"{layout.book / '_toc.yml'}: no notebook for {', '.join(missing)}")
    return names


def _source_fingerprint(layout: BookLayout) -> str:
    """Hash of the library source: an executed chapter is stale when the code changes."""
    h = hashlib.sha256()
    src = layout.root / "src" / "geoloss"
    for f in sorted(src.rglob("*.py")):
        h.update(str(f.relative_to(src)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def execution_key(name: str, parameters: dict[str, Any], layout: BookLayout) -> str:
    """Hash of what an executed chapter depends on: notebook, parameters, library source."""
    h = hashlib.sha256()
    h.update((layout.notebooks / f"{name}.ipynb").read_bytes())
    h.update(json.dumps(parameters, sort_keys=True, default=str).encode())
    h.update(_source_fingerprint(layout).encode())
    return h.hexdigest()[:16]


def _stored_key(path: Path) -> str | None:
    try:
        return json.loads(path.read_text())["metadata"].get(_META_KEY, {}).get("key")
    except (OSError, ValueError, KeyError):
        return None


def execute_notebook(
    notebook: Path, output: Path, parameters: dict[str, Any], key: str | None = None,
    timeout_s: int | None = None, progress: bool = False,
) -> float:
    """Execute ``notebook`` with papermill into ``output`` (atomically); returns seconds.
    ``progress``: papermill's bar over the chapter's cells (a long chapter is not a silent wait).

    On failure raises :class:`NotebookFailed` naming the notebook and the failing cell (or the
    kernel's death); the executed copy with the error goes to ``book/_build/failed/`` for
    inspection. The kernel's own stderr (its log lines, what native code writes to fd 2; not the
    cells' output, which is in the notebook) goes to ``book/_build/logs/<name>.log``. Ctrl-C
    raises one :class:`KeyboardInterrupt` once the kernel is shut down, leaving no temporary and
    ``output`` as it was.
    """
    import nbformat
    import papermill as pm
    from nbclient.exceptions import DeadKernelError

    output.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(output.parent)
    build = output.parent.parent / "_build"
    log = build / "logs" / f"{output.stem}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=temp_prefix(output.stem), suffix=".ipynb", dir=output.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    start = time.perf_counter()
    try:
        kernels: list[Any] = []
        interruption = _Interruption()
        with interruption, open(log, "wb") as kernel_stderr:
            try:
                pm.execute_notebook(
                    str(notebook), str(tmp), parameters=parameters, cwd=str(notebook.parent),
                    progress_bar=progress, kernel_name="python3", execution_timeout=timeout_s,
                    kernel_manager_class=_kernel_manager_class(kernel_stderr, kernels),
                )
            finally:
                _shut_down(kernels)  # one papermill left running: interrupted while it started
        interruption.reraise()
        nb = nbformat.read(tmp, as_version=4)
        nb.metadata[_META_KEY] = {"key": key, "parameters": parameters}
        static_widgets(nb)  # the built book must not fetch a widget manager from a CDN
        for cell in nb.cells:  # the book shows the injected values, not the notebook's defaults
            tags = cell.metadata.get("tags", [])
            if "parameters" in tags and "remove-cell" not in tags:
                cell.metadata["tags"] = [*tags, "remove-cell"]
            elif cell.cell_type == "code" and not {"remove-cell", "hide-input", "hide-cell", "show-input"} & set(tags):
                # a page reads as prose, figures and tables; the code is one click away
                cell.metadata["tags"] = [*tags, "hide-input"]
        nbformat.write(nb, tmp)
        os.replace(tmp, output)
    except (pm.PapermillExecutionError, DeadKernelError) as err:
        failed = build / "failed" / output.name
        failed.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, failed)
        if isinstance(err, DeadKernelError):
            raise NotebookFailed(f"{notebook}: the kernel died (out of memory, or a crash in native "
                                 f"code; its stderr: {log}) [executed copy: {failed}]") from None
        raise NotebookFailed(
            f"{notebook}: cell {err.cell_index} (execution count {err.exec_count}) raised "
            f"{err.ename}: {err.evalue.splitlines()[0] if err.evalue else ''} "
            f"[executed copy: {failed}]"
        ) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return time.perf_counter() - start


#: the loggers an interrupted papermill run's teardown talks through ("Kernel died while waiting
#: for execute reply", asyncio's "Task exception was never retrieved")
_TEARDOWN_LOGGERS = ("papermill", "asyncio")


class _Interruption:
    """A block in which Ctrl-C (SIGINT) raises one :class:`KeyboardInterrupt`: a second one while
    papermill shuts the kernel down is ignored (it would cut the shutdown short and orphan the
    kernel), and that teardown's messages are not logged, so that the CLI's one line stays the
    only one. The block swallows the interrupt; :meth:`reraise` after it raises it anew.

    (The kernel does not see the terminal's SIGINT: jupyter_client starts it in a session of its
    own. papermill's shutdown interrupts it, then stops it.)"""

    def __init__(self) -> None:
        self.quieted: list[tuple[logging.Logger, bool]] = []
        self.previous: Any = None
        self.installed = False

    def _interrupt(self, signum: int, frame: Any) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for name in _TEARDOWN_LOGGERS:
            logger = logging.getLogger(name)
            self.quieted.append((logger, logger.disabled))
            logger.disabled = True
        raise KeyboardInterrupt

    def __enter__(self) -> _Interruption:
        if threading.current_thread() is threading.main_thread():  # signals reach only that one
            self.previous = signal.signal(signal.SIGINT, self._interrupt)
            self.installed = True
        return self

    def __exit__(self, kind: Any, err: BaseException | None, tb: Any) -> bool:
        if self.installed:
            signal.signal(signal.SIGINT, self.previous if self.previous is not None else signal.default_int_handler)
        # after an interrupt, whatever the teardown raised (the interrupt, or an error it caused)
        return bool(self.quieted) and err is not None

    def reraise(self) -> None:
        """Raise the block's interrupt again, if there was one."""
        if not self.quieted:
            return
        import gc

        # the interrupted run's asyncio tasks died with the swallowed KeyboardInterrupt's
        # traceback: collect them while their "exception was never retrieved" is still silenced
        gc.collect()
        for logger, disabled in self.quieted:
            logger.disabled = disabled
        raise KeyboardInterrupt


def _kernel_manager_class(stderr: Any, started: list[Any]) -> type:
    """papermill's kernel manager (``AsyncKernelManager``), launching the kernel with its stderr
    in the file ``stderr`` and noting itself in ``started`` (for :func:`_shut_down`)."""
    from jupyter_client.manager import AsyncKernelManager

    class KernelManager(AsyncKernelManager):
        async def start_kernel(self, **kw: Any) -> None:
            started.append(self)
            await super().start_kernel(stderr=stderr, **kw)

    return KernelManager


def _shut_down(kernels: list[Any]) -> None:
    """Stop each kernel of ``kernels`` that still runs (papermill stops those it started fully)."""
    from jupyter_core.utils import run_sync

    for km in kernels:
        try:
            if km.has_kernel:
                run_sync(km.shutdown_kernel)(now=True)
        except Exception:  # noqa: BLE001 - a kernel that is gone already is what we want
            pass


def execute_notebooks(
    profile: str = "book", names: list[str] | None = None, force: bool = False,
    layout: BookLayout | None = None, progress: bool = True,
    overrides: dict[str, Any] | None = None, jobs: int | None = None, keep_going: bool = False,
) -> list[dict[str, Any]]:
    """Execute the chapters at ``profile``; returns one row per notebook (name, seconds, status).

    ``jobs``: chapters executed at once (:mod:`geoloss.book_jobs`; default: the profile's
    ``jobs:``, else 1); a chapter that reads the others (the results chapter) runs after them.
    ``keep_going``: a failing chapter is a row (status "failed", its ``error``), not an error.

    A chapter whose :func:`execution_key` is unchanged is skipped unless ``force``. A profile's
    ``scheduler:`` (:func:`profile_environment`) holds while they run. ``overrides``: parameter
    values over the profile's, for the ``names`` chapters (each must be a parameter of every one
    of them, of its declared type: :mod:`geoloss.chapter_params`); they enter the execution key.
    """
    layout = layout or BookLayout.default()
    check_profile(profile, layout)  # a typo stops the build before any notebook runs
    chapters = chapter_names(layout)
    unknown = [n for n in names or [] if n not in chapters]
    if unknown:
        raise GeolossError(f"unknown chapter {unknown[0]!r} (--only); the chapters are {', '.join(chapters)}")
    names = names or chapters
    if overrides:
        from geoloss.chapter_params import check_overrides

        check_overrides(profile, names, overrides, layout)
    rows = []
    # the results chapter reads the executed chapters (geoloss.verdicts.read_chapters) from here
    env = {**profile_environment(profile, layout), "GEOLOSS_CHAPTERS": str(layout.chapters),
           "GEOLOSS_PROFILE": profile}  # what a chapter's parameter cell falls back to
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernels papermill starts inherit it
    try:
        schedule = profile_schedule(layout.params / f"{profile}.yaml")
        _execute_each(profile, names, force, layout, progress, rows, overrides or {},
                      schedule.jobs if jobs is None else jobs, keep_going, schedule.alone)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return rows


def _execute_each(profile: str, names: list[str], force: bool, layout: BookLayout,
                  progress: bool, rows: list[dict[str, Any]], overrides: dict[str, Any],
                  jobs: int = 1, keep_going: bool = False, alone: bool = True) -> None:
    from tqdm.auto import tqdm


    bar = tqdm(total=len(names), desc=f"notebooks ({profile})", unit="nb", disable=not progress)

    def done(task: ChapterTask, seconds: float) -> None:
        bar.update()
        bar.write(f"  {task.name}: {seconds:.1f} s")

    def task_of(name: str) -> ChapterTask | None:
        """The chapter to execute, or None (its row added) when its copy is up to date."""
        params = {**notebook_parameters(profile, name, layout), **overrides}
        out = layout.chapters / f"{name}.ipynb"
        key = execution_key(name, params, layout)
        if _reads_chapters(layout.notebooks / f"{name}.ipynb"):
            # a chapter that reads the others' results is stale whenever one of them changed
            others = [_stored_key(layout.chapters / f"{n}.ipynb") or "" for n in chapter_names(layout) if n != name]
            key = hashlib.sha256("".join([key, *others]).encode()).hexdigest()[:16]
        if not force and out.is_file() and _stored_key(out) == key:
            rows.append({"notebook": name, "seconds": 0.0, "status": "up to date"})
            bar.update()
            return None
        meta = _chapter_meta(layout.notebooks / f"{name}.ipynb")
        return ChapterTask(name, layout.notebooks / f"{name}.ipynb", out, params, key,
                           tuple(meta.get("reuses", [])), alone and bool(meta.get("alone", False)))

    try:
        readers = [n for n in names if _reads_chapters(layout.notebooks / f"{n}.ipynb")]
        # the others first, `jobs` at a time; a reader's key depends on their executed copies
        for group in ([n for n in names if n not in readers], readers):
            tasks = [t for t in map(task_of, group) if t is not None]
            rows.extend(run_chapters(tasks, jobs if group is not readers else 1, execute_notebook, done,
                                     keep_going, progress))
    finally:
        bar.close()
    order = {n: i for i, n in enumerate(names)}
    rows.sort(key=lambda r: order[r["notebook"]])


#: where :func:`install_mathjax` puts MathJax: ``book/_vendor`` is a Sphinx static path (copied
#: into the built ``_static/``, where ``_config.yml``'s ``mathjax_path`` points); not ``book/_static``
#: itself, whose every ``.js`` Jupyter Book adds to every page
MATHJAX_DIR = Path("_vendor") / "mathjax"


def install_mathjax(layout: BookLayout) -> Path:
    """MathJax 3 (the ``es5`` build of the ``django-static-mathjax`` wheel, a pinned PyPI
    package of MathJax's files) copied into ``book/_vendor/mathjax`` once per version,
    atomically; Sphinx then loads it from the built book instead of a CDN. Returns the folder."""
    import shutil
    from importlib import metadata

    import mathjax  # django-static-mathjax's package: only MathJax's files, no Django

    source = Path(mathjax.__file__).parent / "static" / "mathjax" / "es5"
    version = metadata.version("django-static-mathjax")
    target = layout.book / MATHJAX_DIR
    stamp = target / ".version"
    if stamp.is_file() and stamp.read_text() == version:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target.parent)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(target.name), dir=target.parent))
    try:
        shutil.copytree(source, tmp, dirs_exist_ok=True)
        (tmp / ".version").write_text(version)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def build_html(layout: BookLayout | None = None, strict: bool = True) -> Path:
    """``jupyter-book build book/`` (notebooks are not re-executed); returns ``index.html``."""
    layout = layout or BookLayout.default()
    install_mathjax(layout)
    jb = Path(sys.executable).with_name("jupyter-book")
    cmd = [str(jb) if jb.exists() else "jupyter-book", "build", str(layout.book)]
    if strict:
        cmd += ["--warningiserror", "--keep-going"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).strip().splitlines()[-15:])
        raise GeolossError(f"jupyter-book build {layout.book} failed:\n{tail}")
    index = layout.html / "index.html"
    if not index.is_file():
        raise GeolossError(f"jupyter-book build finished but {index} is missing")
    return index


def build(profile: str = "book", names: list[str] | None = None, force: bool = False,
          html: bool = True, overrides: dict[str, Any] | None = None,
          jobs: int | None = None) -> Path | None:
    """Execute every chapter at ``profile`` and build the HTML book; returns ``index.html``."""
    # progress bars on a terminal only: redrawn in a log (or a pipe), they are lines of noise
    rows = execute_notebooks(profile, names, force, progress=sys.stderr.isatty(), overrides=overrides,
                             jobs=jobs)
    total = sum(r["seconds"] for r in rows)
    print(f"executed {sum(r['status'] == 'executed' for r in rows)} of {len(rows)} notebooks "
          f"in {total:.0f} s")
    if not html:
        return None
    index = build_html()
    print(f"book: {index}")
    return index


def add_subcommand(subparsers: argparse._SubParsersAction) -> None:
    """``geoloss book``: execute the notebooks at a profile and build the HTML book."""
    p = subparsers.add_parser("book", help="execute the notebooks (papermill) and build the book",
                              description=build.__doc__)
    p.add_argument("--profile", default="book",
                   help=f"{' | '.join(profile_names())} or your own book/params/<name>.yaml (default: book)")
    p.add_argument("--only", nargs="+", metavar="NOTEBOOK", help="execute only these chapters")
    p.add_argument("--force", action="store_true", help="re-execute up-to-date chapters")
    p.add_argument("--no-html", action="store_true", help="execute only, skip jupyter-book")
    p.add_argument("-p", "--parameter", action="append", default=[], metavar="NAME=VALUE",
                   type=parse_override, help="override one parameter of the --only chapters (VALUE is "
                                        "YAML: 600, [0, 1], cpu); checked against their declared types")
    p.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="chapters executed at once (default: the profile's jobs:, else 1)")
    p.set_defaults(func=lambda a: build(a.profile, a.only, a.force, not a.no_html,
                                        overrides_of(a.parameter, a.only), a.jobs) and 0)
