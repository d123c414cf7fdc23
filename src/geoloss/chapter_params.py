"""One parameter path for a chapter: however it is run, its first cell resolves the same values.

A chapter's ``parameters`` cell declares each parameter with a type and a default
(``iterations: int = 10``: papermill's ``--help-notebook`` shows them typed). The cell after it
calls :func:`resolve` with the notebook's namespace and name, which

* takes the profile: ``profile`` as given, or ``$GEOLOSS_PROFILE`` when the cell's default was
  left (a notebook opened in JupyterLab runs at the profile its environment names, ``smoke`` by
  default);
* gives every parameter left at its declared default the profile's value from
  ``book/params/<profile>.yaml`` — so plain ``papermill … -p profile book``, JupyterLab's Run
  All with ``GEOLOSS_PROFILE=book`` and ``geoloss book --profile book`` run the same values (a
  value passed with ``-p`` that differs from the default is kept);
* checks every value against its declared type (``int`` takes no ``bool``; ``float`` takes an
  ``int``; a ``tuple`` takes a list, as YAML writes one) and stops at the first wrong one, and at
  any name that is not a parameter (papermill itself only warns), with one line naming the
  parameter, the value and what it expects.

The resolved values are written back into the namespace and returned; :func:`parameters_table`
shows them as the chapter's "parameters in effect".
"""

from __future__ import annotations

import ast
import json
import os
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geoloss.errors import GeolossError

__all__ = ["Declared", "ParameterError", "check_overrides", "check_value", "declared", "overrides_of",
           "parameters_table", "parse_override", "resolve", "resolved_parameters", "static_widgets"]

#: names an IPython kernel defines before the first cell, which are not parameters
_KERNEL_NAMES = {"In", "Out", "get_ipython", "exit", "quit", "open"}


class ParameterError(GeolossError):
    """A parameter a chapter cannot run with: unknown, or of the wrong type (one line)."""


@dataclass(frozen=True)
class Declared:
    """A parameter of a chapter: its ``name``, the ``annotation`` as written, the ``default``."""

    name: str
    annotation: str
    default: Any

    @property
    def type(self) -> Any:
        return _evaluate(self.annotation)


_NAMES: dict[str, Any] = {"int": int, "float": float, "str": str, "bool": bool, "list": list, "dict": dict,
                          "tuple": tuple, "None": None, "Any": Any}


def _evaluate(annotation: str) -> Any:
    """The type an annotation writes (``Optional[list[int]]``, ``list[int] | None``), read from
    its syntax tree — never evaluated: a notebook is the user's text."""

    def build(node: ast.expr) -> Any:
        if isinstance(node, ast.Name) and node.id in _NAMES:
            return _NAMES[node.id]
        if isinstance(node, ast.Constant) and node.value is None:
            return None
        if isinstance(node, ast.Constant) and node.value is Ellipsis:
            return Ellipsis
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr):
            left, right = build(node.left), build(node.right)
            return typing.Union[left, type(None) if right is None else right]  # noqa: UP007 - built at run time
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id in ("Optional", "Union"):
            # papermill reads a parameter's annotation with a pattern that stops at "|", so the
            # chapters spell a union the typing way: Optional[int], Union[bool, list[str]]
            inner = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
            args = [type(None) if a is None else a for a in (build(e) for e in inner)]
            if node.value.id == "Optional":
                if len(args) != 1:
                    raise GeolossError(f"cannot read the annotation {annotation!r} (Optional takes one type)")
                args.append(type(None))
            return typing.Union[tuple(args)]  # noqa: UP007 - built at run time
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id in ("list", "dict", "tuple"):
            inner = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
            args = tuple(build(e) for e in inner)
            return _NAMES[node.value.id][args if len(args) > 1 else args[0]]
        raise GeolossError(f"cannot read the annotation {annotation!r} (use int, float, str, bool, "
                           "list[...], dict[...], tuple[...], Optional[...], Union[...], X | None)")

    try:
        return build(ast.parse(annotation, mode="eval").body)
    except SyntaxError:
        raise GeolossError(f"cannot read the annotation {annotation!r}") from None


def _parameters_cell(notebook: Path) -> str:
    nb = json.loads(Path(notebook).read_text(encoding="utf-8"))
    for cell in nb.get("cells", []):
        if cell.get("cell_type") == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            return "".join(cell["source"])
    raise GeolossError(f"{notebook}: no cell tagged 'parameters'")


def declared(notebook: str | Path) -> dict[str, Declared]:
    """The parameters a notebook's ``parameters`` cell declares, in order (name → :class:`Declared`);
    an unannotated one gets the type of its default."""
    source = _parameters_cell(Path(notebook))
    out: dict[str, Declared] = {}
    for node in ast.parse(source).body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
            out[node.target.id] = Declared(node.target.id, ast.get_source_segment(source, node.annotation) or "Any",
                                           _literal(node.value))
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            value = _literal(node.value)
            out[node.targets[0].id] = Declared(node.targets[0].id, _type_of(value), value)
    return out


_ARITHMETIC = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
               ast.Div: lambda a, b: a / b}


def _literal(node: ast.expr) -> Any:
    """A default's value: a literal, or arithmetic of number literals (``1 / 6``) — computed
    from the syntax tree, never evaluated."""
    if isinstance(node, ast.BinOp) and type(node.op) in _ARITHMETIC:
        left, right = _literal(node.left), _literal(node.right)
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (left, right)):
            return _ARITHMETIC[type(node.op)](left, right)
        raise GeolossError("a parameter's default must be a literal or arithmetic of numbers")
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise GeolossError("a parameter's default must be a literal or arithmetic of numbers") from None


def _type_of(value: Any) -> str:
    if value is None:
        return "Any"
    if isinstance(value, (list, tuple)) and value:
        return f"{type(value).__name__}[{type(value[0]).__name__}]"
    return type(value).__name__


def _describe(tp: Any) -> str:
    if tp is Any:
        return "anything"
    if tp is None or tp is type(None):
        return "None"
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is not None:
        args = ", ".join("..." if a is Ellipsis else _describe(a) for a in typing.get_args(tp))
        return f"{origin.__name__}[{args}]"
    return getattr(tp, "__name__", str(tp))


def check_value(value: Any, tp: Any) -> Any:
    """``value`` as type ``tp`` (an ``int`` for a ``float`` becomes one, a list for a ``tuple``
    becomes one); ``TypeError`` when it is not one."""
    if tp is Any:
        return value
    if tp is None or tp is type(None):
        if value is None:
            return None
        raise TypeError
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        for option in args:
            try:
                return check_value(value, option)
            except TypeError:
                continue
        raise TypeError
    if origin is list or tp is list:
        if not isinstance(value, (list, tuple)):
            raise TypeError
        return [check_value(v, args[0]) for v in value] if args else list(value)
    if origin is tuple or tp is tuple:
        if not isinstance(value, (list, tuple)):
            raise TypeError
        if args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise TypeError
            return tuple(check_value(v, a) for v, a in zip(value, args, strict=True))
        return tuple(check_value(v, args[0]) for v in value) if args else tuple(value)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise TypeError
        if not args:
            return dict(value)
        return {check_value(k, args[0]): check_value(v, args[1]) for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise TypeError
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise TypeError
    if tp is str:
        if isinstance(value, str):
            return value
        raise TypeError
    raise TypeError


def _candidates(namespace: Mapping[str, Any]) -> list[str]:
    """Names in a fresh kernel's namespace that a parameter cell or papermill set."""
    return [k for k, v in namespace.items() if not k.startswith("_") and k not in _KERNEL_NAMES
            and not isinstance(v, types.ModuleType) and not callable(v)]


@dataclass(frozen=True)
class _Checkout:
    """Where a checkout keeps its notebooks and profiles (what a book layout says)."""

    notebooks: Path
    params: Path


def _checkout() -> _Checkout:
    from geoloss.profiles import params_dir

    params = params_dir()
    return _Checkout(params.parents[1] / "notebooks", params)


def resolved_parameters(chapter: str, namespace: Mapping[str, Any],
                        layout: Any = None) -> dict[str, Any]:
    """The values chapter ``chapter`` runs with, from ``namespace`` (the notebook's after its
    parameters and papermill's injected cell; see the module docs), checked; ParameterError.
    ``layout``: where the notebooks and profiles are (``.notebooks``, ``.params``; default the
    checkout's)."""
    from geoloss.profiles import read_profile

    layout = layout or _checkout()
    params = declared(layout.notebooks / f"{chapter}.ipynb")
    unknown = [k for k in _candidates(namespace) if k not in params]
    if unknown:
        raise ParameterError(f"{chapter}: no parameter {unknown[0]!r} (= {namespace[unknown[0]]!r}); "
                             f"its parameters: {', '.join(params)}")
    values = {name: namespace.get(name, d.default) for name, d in params.items()}
    if "profile" in params and values["profile"] == params["profile"].default:
        values["profile"] = os.environ.get("GEOLOSS_PROFILE", values["profile"])
    profile = values.get("profile")
    entry: dict[str, Any] = {}
    if isinstance(profile, str):
        if not (layout.params / f"{profile}.yaml").is_file():
            known = ", ".join(sorted(p.stem for p in layout.params.glob("*.yaml")))
            raise ParameterError(f"{chapter}: profile {profile!r} has no book/params/{profile}.yaml "
                                 f"(known: {known})")
        entry = (read_profile(layout.params / f"{profile}.yaml").get("notebooks") or {}).get(chapter) or {}
    out = {}
    for name, d in params.items():
        value = values[name]
        if name in entry and value == d.default:
            value = entry[name]
        try:
            out[name] = check_value(value, d.type)
        except TypeError:
            where = (f" (book/params/{profile}.yaml)" if name in entry and value is entry[name]
                     else "")
            raise ParameterError(f"{chapter}: parameter {name} = {value!r}{where} is not "
                                 f"{_describe(d.type)}") from None
    return out


def resolve(namespace: dict[str, Any], chapter: str) -> dict[str, Any]:
    """:func:`resolved_parameters`, written back into ``namespace`` (a notebook's ``globals()``)."""
    out = resolved_parameters(chapter, namespace)
    namespace.update(out)
    return out


def parameters_table(values: Mapping[str, Any]) -> Any:
    """The parameters in effect as a two-column table (name, value), for a chapter's top."""
    import pandas as pd

    return pd.DataFrame({"value": [repr(v) if isinstance(v, str) else str(v) for v in values.values()]},
                        index=pd.Index(list(values), name="parameter"))


def check_overrides(profile: str, names: list[str], overrides: Mapping[str, Any], layout: Any) -> None:
    """``geoloss book -p``: each override is a parameter of each chapter ``names``, of its type
    (one line, before anything runs). ``layout``: the book's (``.notebooks``, ``.params``)."""
    from geoloss.profiles import read_profile

    for name in names:
        known = declared(layout.notebooks / f"{name}.ipynb")
        for key in overrides:
            if key not in known:
                raise ParameterError(f"-p {key}: {name} has no parameter {key!r}; its parameters: "
                                     f"{', '.join(known)}")
        entry = (read_profile(layout.params / f"{profile}.yaml").get("notebooks") or {}).get(name) or {}
        resolved_parameters(name, {**{k: d.default for k, d in known.items()}, **entry,
                                   "profile": profile, **overrides}, layout)


def parse_override(text: str) -> tuple[str, Any]:
    """``-p NAME=VALUE``: the name and the YAML value (an argparse usage error if not one)."""
    import argparse

    import yaml

    name, sep, value = text.partition("=")
    if not sep or not name.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    try:
        return name.strip(), yaml.safe_load(value)
    except yaml.YAMLError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not YAML ({str(err).splitlines()[0]})") from None


def overrides_of(pairs: list[tuple[str, Any]], only: list[str] | None) -> dict[str, Any] | None:
    """The ``-p`` pairs as a dict; they need ``--only`` chapters to apply to."""
    if pairs and not only:
        raise GeolossError("-p overrides the parameters of the --only chapters: name them")
    return dict(pairs) or None


#: a progress bar's widget view in an executed notebook (its text fallback stays)
_WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


def static_widgets(nb: Any) -> Any:
    """An executed notebook with its widget outputs as their text (a progress bar's last state)
    and no widget state: the HTML book then loads no widget manager (from a CDN) and reads
    offline. Returns ``nb``, changed in place."""
    for cell in nb.get("cells", []):
        for out in cell.get("outputs", []):
            data = out.get("data")
            if data and _WIDGET_VIEW in data:
                data.pop(_WIDGET_VIEW)
                if not data:
                    data["text/plain"] = ""
    nb.get("metadata", {}).pop("widgets", None)
    return nb
