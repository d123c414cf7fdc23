"""The library's shape: every module imports only its own stage and the stages below it, there are
no import cycles, and no module outgrows its room.

The stages, lowest first (:data:`STAGES`). The pipeline's data flows scenes → photogrammetry →
datasets → models/losses → train → evaluate → experiments → notebooks; the *imports* point the
other way, at what a stage uses: ``datasets`` is the format layer (7Scenes / Cambridge / COLMAP
readers and writers, the torch data) that the renderer and the photogrammetry export write with
and the trainer reads with, so it sits below both; ``models`` (the networks) sits below
photogrammetry, whose retrieval matching uses the pretrained EfficientNet-Lite0 as hloc uses
NetVLAD. Function-local imports count as imports.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: stage of each module prefix (the longest prefix wins), lowest first
STAGES: dict[str, int] = {
    "geoloss": 0, "geoloss.errors": 0, "geoloss.paths": 0, "geoloss.cache": 0, "geoloss.parallel": 0, "geoloss.geometry": 0,
    "geoloss.profiles": 0, "geoloss.thesis": 0, "geoloss.argtypes": 0, "geoloss.config": 0,
    "geoloss.datasets": 1,
    "geoloss.scenes": 2,
    "geoloss.models": 3,
    "geoloss.photogrammetry": 4,
    "geoloss.losses": 5,
    "geoloss.train": 6, "geoloss.features": 6,
    "geoloss.evaluate": 7, "geoloss.baselines": 7, "geoloss.regimes": 7, "geoloss.refinement": 7,
    "geoloss.navigation": 8,
    "geoloss.experiments": 9,
    "geoloss.viz": 10, "geoloss.tables": 10,
    "geoloss.training_cli": 11, "geoloss.benchmark_cli": 11, "geoloss.book": 11, "geoloss.book_jobs": 11, "geoloss.browser": 11,
    "geoloss.chapter_params": 11,
    "geoloss.cli": 11,
}
#: the one module allowed past the size limit: one cohesive class (the ray-casting renderer)
SIZE_EXEMPT = {"geoloss.scenes.render"}
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted((SRC / "geoloss").rglob("*.py")):
        name = ".".join(f.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        out[name] = f
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """The geoloss modules a file imports, anywhere in it (``from pkg import sub`` is ``pkg.sub``)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("geoloss"):
            subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in MODULES]
            found.update(subs)
            if len(subs) < len(node.names):
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("geoloss"))
    return found


def stage(module: str) -> int:
    best = max((p for p in STAGES if module == p or module.startswith(p + ".")), key=len)
    return STAGES[best]


def test_every_module_has_a_stage():
    assert all(stage(m) >= 0 for m in MODULES)
    assert "geoloss.photogrammetry.sfm" in MODULES and "geoloss.datasets.layouts" in MODULES


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_imports_a_higher_stage(module):
    higher = sorted(m for m in _imports(MODULES[module]) if stage(m) > stage(module))
    assert not higher, f"{module} (stage {stage(module)}) imports higher stages: {higher}"


def test_stages_below_the_chapter_runners_never_import_them():
    users = sorted(m for m in MODULES if stage(m) < STAGES["geoloss.experiments"]
                   and any(i.startswith("geoloss.experiments") for i in _imports(MODULES[m])))
    assert not users
    cli_users = sorted(m for m in MODULES if m != "geoloss.cli"
                       and any(i.endswith(".cli") or i == "geoloss.training_cli" for i in _imports(MODULES[m])))
    assert not cli_users, f"library modules import command-line modules: {cli_users}"


def test_there_are_no_import_cycles():
    """Between modules (a package's ``__init__`` re-exporting its own submodules is not a cycle)."""
    graph = {m: {i for i in _imports(f) if i in MODULES and i != m
                 and not (MODULES[m].name == "__init__.py" and i.startswith(m + "."))}
             for m, f in MODULES.items()}
    for m in graph:  # a submodule importing its own package means importing the package's parts
        graph[m] = {i for i in graph[m] if not m.startswith(i + ".")}
    cycle = find_cycle(graph)
    assert cycle is None, " → ".join(cycle)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` (node → successors) as ``[a, b, ..., a]``, or ``None``."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt, path)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node, [])):
            return cycle
    return None


def test_no_module_outgrew_its_room():
    big = {m: n for m, f in MODULES.items()
           if (n := len(f.read_text().splitlines())) > MAX_LINES and m not in SIZE_EXEMPT}
    assert not big, f"split these by concern: {big}"


def test_the_violations_above_would_be_caught(tmp_path):
    """The checks see function-local imports and ``from package import module``."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from geoloss import experiments\n    from geoloss.datasets import layouts\n")
    assert _imports(f) == {"geoloss.experiments", "geoloss.datasets.layouts"}
    assert stage("geoloss.photogrammetry.sfm") < stage("geoloss.experiments.sfm")
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
