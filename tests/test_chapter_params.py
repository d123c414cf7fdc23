"""One parameter path (issue 24): a chapter's first cell resolves exactly what ``geoloss book
--profile P`` would inject, whether it is run by plain papermill, JupyterLab or the book, and
stops at an unknown name or a wrong type with one line naming it."""

from __future__ import annotations

import pytest

from geoloss.book import BookLayout, chapter_names, notebook_parameters
from geoloss.chapter_params import ParameterError, check_value, declared, resolved_parameters

LAYOUT = BookLayout.default()
PROFILES = sorted(p.stem for p in LAYOUT.params.glob("*.yaml"))
CHAPTERS = chapter_names(LAYOUT)


def _defaults(chapter):
    return {name: d.default for name, d in declared(LAYOUT.notebooks / f"{chapter}.ipynb").items()}


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("chapter", CHAPTERS)
def test_plain_papermill_and_the_book_resolve_the_same_parameters(chapter, profile, monkeypatch):
    monkeypatch.delenv("GEOLOSS_PROFILE", raising=False)
    defaults = _defaults(chapter)
    # plain papermill: the cell's defaults, then `-p profile P` alone
    plain = resolved_parameters(chapter, {**defaults, "profile": profile}, LAYOUT)
    # geoloss book: the defaults, then everything book/params/P.yaml gives the chapter
    book = resolved_parameters(chapter, {**defaults, **notebook_parameters(profile, chapter, LAYOUT)}, LAYOUT)
    assert plain == book
    # and what the book injects is what runs (every value type-checked along the way)
    for name, value in notebook_parameters(profile, chapter, LAYOUT).items():
        assert plain[name] == check_value(value, declared(LAYOUT.notebooks / f"{chapter}.ipynb")[name].type)


def test_every_chapter_declares_typed_parameters_and_resolves_them_first():
    import json

    for chapter in CHAPTERS:
        params = declared(LAYOUT.notebooks / f"{chapter}.ipynb")
        assert "profile" in params and all(d.annotation != "Any" for d in params.values()), chapter
        cells = json.loads((LAYOUT.notebooks / f"{chapter}.ipynb").read_text())["cells"]
        first = next(i for i, c in enumerate(cells) if "parameters" in c["metadata"].get("tags", []))
        assert f"resolve(globals(), {chapter!r})" in "".join(cells[first + 1]["source"]), chapter


def test_a_wrong_type_or_an_unknown_name_stops_the_chapter_with_one_line(monkeypatch):
    monkeypatch.delenv("GEOLOSS_PROFILE", raising=False)
    chapter = "2.1-loss-formulations"
    defaults = _defaults(chapter)
    cases = {
        "seeds": (3, "parameter seeds = 3 is not list[int]"),
        "iterations": ("many", "parameter iterations = 'many' is not int"),
        "frame_scale": ("0.5", "parameter frame_scale = '0.5' is not float or None"),
    }
    for name, (value, message) in cases.items():
        with pytest.raises(ParameterError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
            resolved_parameters(chapter, {**defaults, name: value}, LAYOUT)
        assert "\n" not in str(err.value)
    with pytest.raises(ParameterError, match="2.1-loss-formulations: no parameter 'iteratons' "
                                             r"\(= 5\); its parameters: profile, scene"):
        resolved_parameters(chapter, {**defaults, "iteratons": 5}, LAYOUT)
    with pytest.raises(ParameterError, match="profile 'mine' has no book/params/mine.yaml"):
        resolved_parameters(chapter, {**defaults, "profile": "mine"}, LAYOUT)


@pytest.mark.parametrize("chapter", CHAPTERS)
def test_papermill_reads_every_declared_parameter_with_its_type(chapter):
    """``papermill --help-notebook`` and papermill's "Passed unknown parameter" warning come from
    its own reading of the parameters cell, a pattern that drops an annotation with ``|`` in it
    (``int | None``): such a parameter was missing from the help and warned about when passed.
    Papermill must find every parameter :func:`declared` finds, with the annotation as written."""
    from papermill.inspection import _infer_parameters
    from papermill.iorw import load_notebook_node

    notebook = load_notebook_node(str(LAYOUT.notebooks / f"{chapter}.ipynb"))
    seen = {p.name: p.inferred_type_name for p in _infer_parameters(notebook)}
    ours = {name: d.annotation for name, d in declared(LAYOUT.notebooks / f"{chapter}.ipynb").items()}
    assert seen == ours


def test_typing_unions_read_as_the_union_they_spell():
    from geoloss.chapter_params import Declared

    assert Declared("n", "Optional[int]", None).type == (int | None)
    assert Declared("s", "Optional[list[str]]", None).type == (list[str] | None)
    assert Declared("r", "Union[bool, list[str]]", True).type == (bool | list[str])
    assert check_value(None, Declared("n", "Optional[int]", None).type) is None
    assert check_value(["a"], Declared("r", "Union[bool, list[str]]", True).type) == ["a"]
    with pytest.raises(TypeError):
        check_value("12", Declared("n", "Optional[int]", None).type)


def test_values_are_coerced_as_yaml_and_papermill_write_them(monkeypatch):
    monkeypatch.delenv("GEOLOSS_PROFILE", raising=False)
    assert check_value(1, float) == 1.0 and isinstance(check_value(1, float), float)
    assert check_value([14, 30], tuple[float, float]) == (14.0, 30.0)
    assert check_value(None, list[str] | None) is None
    for value, tp in ((True, int), (1.5, int), ([1, 2, 3], tuple[float, float]), ("12", list[int])):
        with pytest.raises(TypeError):
            check_value(value, tp)
    # a value passed with -p that differs from the default is kept under the profile
    out = resolved_parameters("2.1-loss-formulations",
                              {**_defaults("2.1-loss-formulations"), "profile": "book", "iterations": 5}, LAYOUT)
    assert out["iterations"] == 5 and out["seeds"] == [0, 1, 2]


def test_an_interactive_run_takes_its_profile_from_the_environment(monkeypatch):
    monkeypatch.setenv("GEOLOSS_PROFILE", "book")
    out = resolved_parameters("2.1-loss-formulations", _defaults("2.1-loss-formulations"), LAYOUT)
    assert out["profile"] == "book" and out["iterations"] == 400


def test_a_copied_and_edited_profile_is_a_profile(tmp_path, monkeypatch):
    """Issue 24: ``book/params/<name>.yaml``, a copy of smoke with one value changed, renders
    as smoke does and runs a chapter with the changed value (executed for real: 2.0's figures)."""
    import json
    import os

    import yaml

    from geoloss import book, profiles

    monkeypatch.delenv("GEOLOSS_PROFILE", raising=False)
    name = f"copy-of-smoke-{os.getpid()}"
    path = LAYOUT.params / f"{name}.yaml"
    data = yaml.safe_load((LAYOUT.params / "smoke.yaml").read_text())
    data["notebooks"]["2.0-primer"] = {"view_deg": 45.0}
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    try:
        assert name in profiles.profile_names()
        copy, smoke = profiles.get_profile(name), profiles.get_profile("smoke")
        assert copy.name == name and {**vars(copy), "name": "smoke"} == vars(smoke)
        book.check_profile(name, LAYOUT)
        params = book.notebook_parameters(name, "2.0-primer", LAYOUT)
        out = tmp_path / "2.0-primer.ipynb"
        book.execute_notebook(LAYOUT.notebooks / "2.0-primer.ipynb", out, params)
        cells = json.loads(out.read_text())["cells"]
        resolved = next(c for c in cells if "resolve(globals()" in "".join(c["source"]))
        table = "".join(resolved["outputs"][0]["data"]["text/plain"])
        assert "45.0" in table and f"'{name}'" in table
        # a render block that is not one is one line naming the file
        data["render"]["frame_scale"] = "a lot"
        path.write_text(yaml.safe_dump(data, allow_unicode=True))
        with pytest.raises(Exception, match=rf"{name}\.yaml: render: frame_scale = 'a lot' is not float"):
            profiles.get_profile(name)
    finally:
        path.unlink(missing_ok=True)


def test_geoloss_book_overrides_one_value_checked_before_anything_runs(monkeypatch, tmp_path):
    from geoloss import book
    from geoloss.cli import main

    ran = []
    monkeypatch.setattr(book, "execute_notebook", lambda nb, out, params, key=None, **kw: ran.append((params, key)) or 0.0)
    monkeypatch.setattr(book, "_stored_key", lambda path: None)
    rows = book.execute_notebooks("smoke", ["2.0-primer"], layout=LAYOUT, progress=False,
                                  overrides={"view_deg": 45.0})
    assert rows[0]["status"] == "executed" and ran[0][0]["view_deg"] == 45.0
    book.execute_notebooks("smoke", ["2.0-primer"], layout=LAYOUT, progress=False)
    assert ran[1][1] != ran[0][1]  # the override is part of the execution key: cached apart
    for argv, message in (
            (["-p", "view_degs=45"], "2.0-primer has no parameter 'view_degs'"),
            (["-p", "view_deg=wide"], "parameter view_deg = 'wide' is not float"),
    ):
        with pytest.raises(Exception, match=message):
            book.execute_notebooks("smoke", ["2.0-primer"], layout=LAYOUT, progress=False,
                                   overrides=dict([book.parse_override(argv[1])]))
    assert len(ran) == 2  # neither bad override ran anything
    assert main(["book", "--profile", "smoke", "-p", "view_deg=45", "--no-html"]) != 0  # needs --only


def test_widget_outputs_become_their_text_and_the_widget_state_goes():
    import nbformat

    from geoloss.chapter_params import static_widgets

    nb = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell("for _ in tqdm(range(3)): pass")
    cell.outputs = [nbformat.v4.new_output("display_data", data={
        "application/vnd.jupyter.widget-view+json": {"model_id": "abc", "version_major": 2},
        "text/plain": "runs: 100%|██████████| 3/3"})]
    nb.cells = [cell]
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": {}}}
    static_widgets(nb)
    assert nb.cells[0].outputs[0]["data"] == {"text/plain": "runs: 100%|██████████| 3/3"}
    assert "widgets" not in nb.metadata


EXPERIMENTS = [c for c in CHAPTERS if c[0].isdigit()]


@pytest.mark.parametrize("chapter", EXPERIMENTS)
def test_every_experiment_chapter_has_exercises_with_collapsed_solutions(chapter):
    import json
    import re

    cells = json.loads((LAYOUT.notebooks / f"{chapter}.ipynb").read_text())["cells"]
    text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
    asked = len(re.findall(r"^\d+\. \*\*|^\*Exercise\.\*", text, flags=re.M))
    solved = len(re.findall(r"```\{admonition\} Solution\n:class: dropdown", text))
    assert asked >= 2 and solved >= asked, (chapter, asked, solved)


def _solution_checks() -> list[tuple[str, int, str]]:
    import json

    found = []
    for chapter in EXPERIMENTS + ["2.0-primer"]:
        cells = json.loads((LAYOUT.notebooks / f"{chapter}.ipynb").read_text())["cells"]
        for i, cell in enumerate(cells):
            if "solution-check" in cell.get("metadata", {}).get("tags", []):
                found.append((chapter, i, "".join(cell["source"])))
    return found


def test_solutions_that_are_code_have_check_cells_folded_after_them():
    """A derivation or count whose solution can be computed is checked by a code cell (tagged
    ``solution-check``, folded by ``hide-cell``) right after the exercise it checks."""
    import json

    checks = _solution_checks()
    assert {c for c, _, _ in checks} >= {"2.0-primer", "2.1-loss-formulations", "3.1-simple-paths"}
    for chapter, i, source in checks:
        cells = json.loads((LAYOUT.notebooks / f"{chapter}.ipynb").read_text())["cells"]
        before = "".join(cells[i - 1]["source"])
        assert cells[i - 1]["cell_type"] == "markdown" and "{admonition} Solution" in before, (chapter, i)
        assert "hide-cell" in cells[i]["metadata"]["tags"] and source.startswith("# Check of the solution")
        assert "assert " in source  # a check that can fail, not a printout


@pytest.mark.parametrize("chapter,index,source", _solution_checks(), ids=lambda x: str(x)[:24])
def test_a_solution_check_cell_passes_on_its_own(chapter, index, source):
    """Each check runs in a fresh namespace (it imports what it uses), so a reader can run it
    alone in JupyterLab; the book's smoke build runs it again in place."""
    exec(compile(source, f"{chapter}.ipynb cell {index}", "exec"), {"__name__": "__check__"})


#: the parameters that make a chapter's Chess runs the same runs (the step cache's key) as 2.1's
CHESS_RUN = ("iterations", "n_crops", "training", "training_options")


@pytest.mark.parametrize("profile", ["smoke", "book", "paper"])
def test_the_chapters_reusing_2_1s_chess_runs_resolve_the_same_run_parameters(profile, monkeypatch):
    """2.2 (its β curve at the preset's β), 2.3 (its Chess column) and 4.1 (the networks it
    refines) read chapter 2.1's Chess runs from the step cache: under each profile the four
    chapters must resolve the same run parameters, and the same Chess frame scale, or each
    would train its own (the book's hour) and compare other networks than 2.1's. (At ``paper``
    2.3 trains the thesis' 300 000 iterations of its Experiment 2.3, not 2.1's 30 000, on
    purpose: there its iterations are left out.)"""
    from geoloss.book import BookLayout, notebook_parameters
    from geoloss.chapter_params import declared, resolved_parameters

    monkeypatch.delenv("GEOLOSS_PROFILE", raising=False)
    layout = BookLayout.default()

    def resolved(chapter):
        defaults = {n: d.default for n, d in declared(layout.notebooks / f"{chapter}.ipynb").items()}
        return resolved_parameters(chapter, {**defaults, **notebook_parameters(profile, chapter, layout)}, layout)

    chapters = {c: resolved(c) for c in ("2.1-loss-formulations", "2.2-hyperparameters",
                                         "2.3-benchmark", "4.1-refinement")}
    runs = {c: {k: v[k] for k in CHESS_RUN
                if not (profile == "paper" and c == "2.3-benchmark" and k == "iterations")}
            for c, v in chapters.items()}
    first = runs["2.1-loss-formulations"]
    assert all(r == {k: first[k] for k in r} for r in runs.values()), runs
    scales = {c: (v["frame_scales"].get("chess") if c == "2.3-benchmark" else v["frame_scale"])
              for c, v in chapters.items()}
    assert len(set(scales.values())) == 1, scales
