"""The profiles: how much every chapter computes, each one file.

=========  ===============================================  ==================================
profile    for                                              rendering of the synthetic suite
=========  ===============================================  ==================================
``smoke``  CI: seconds to a couple of minutes per chapter   1/200 of the thesis' image counts
``book``   a 2-core CPU machine (what ``make book`` runs)   1/20
``paper``  a GPU and the real datasets: the thesis'         the thesis' counts, full resolution
=========  ===============================================  ==================================

Everything a profile sets lives in ``book/params/<profile>.yaml``: its ``render:`` block says what
the suite renders at it (:class:`Profile`: the share of the thesis' image counts, the minimum
frames, each camera's image scale, shadows) and its ``notebooks:`` block each chapter's papermill
parameters (:mod:`geoloss.book`). A copied and edited YAML is a new profile.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

from geoloss.errors import GeolossError

__all__ = ["Profile", "get_profile", "params_dir", "profile_names", "read_profile"]


@dataclass(frozen=True)
class Profile:
    """A profile and how much the suite renders at it: frames = thesis count × ``frame_scale``
    (at least the minimums), images at ``image_scale[camera]`` times the camera's resolution;
    ``shadows``: whether frames cast shadow rays by default."""

    name: str
    purpose: str
    frame_scale: float
    min_train: int
    min_test: int
    min_sequence: int
    image_scale: dict[str, float] = field(default_factory=dict)
    shadows: bool = False


def params_dir() -> Path:
    """Where the profiles are: the checkout's ``book/params``."""
    from geoloss.paths import project_root

    root = project_root()
    if root is None:
        raise GeolossError("the profiles live in a source checkout's book/params (pip install -e .)")
    return root / "book" / "params"


def profile_names() -> list[str]:
    """The profiles there are (one YAML each), sorted."""
    folder = params_dir()
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def read_profile(path: Path) -> dict:
    """A profile file parsed: a mapping (``render:``, ``notebooks:`` …); every way it can be
    wrong is one line naming the file (and the line)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise GeolossError(f"{path}: no such profile (known: {known})")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        line = err.object[:err.start].count(b"\n") + 1
        raise GeolossError(f"{path}:{line}: not UTF-8 text (byte 0x{err.object[err.start]:02x} at offset "
                           f"{err.start})") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        # the problem alone: the error's own text spans lines (context, a quote of the source)
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise GeolossError(f"{path}{line}: invalid YAML: {problem}") from None
    if data is None:  # an empty profile: every notebook's defaults
        data = {}
    if not isinstance(data, dict):
        raise GeolossError(f"{path}: a profile must be a mapping ('notebooks:' notebook → parameters), "
                           f"not a {type(data).__name__}")
    if not isinstance(data.get("notebooks", {}), dict):
        raise GeolossError(f"{path}: 'notebooks' must map notebook names to parameter dicts")
    return data


_TYPES = {"purpose": str, "frame_scale": float, "min_train": int, "min_test": int,
          "min_sequence": int, "image_scale": dict, "shadows": bool}
_cache: dict[tuple[str, float], Profile] = {}


def get_profile(profile: str | Profile) -> Profile:
    """The :class:`Profile` named ``profile``, read from the ``render:`` block of its YAML (a
    :class:`Profile` is returned as it is); a missing file or a bad block is one line naming
    the file."""
    if isinstance(profile, Profile):
        return profile
    path = params_dir() / f"{profile}.yaml"
    if not path.is_file():
        raise GeolossError(f"unknown profile {profile!r}; choose one of {', '.join(profile_names())} "
                           f"(or write {path})")
    key = (str(path), path.stat().st_mtime)
    if key in _cache:
        return _cache[key]
    block = read_profile(path).get("render")
    if not isinstance(block, dict):
        raise GeolossError(f"{path}: no 'render:' block (what the synthetic suite renders at this "
                           f"profile: {', '.join(_TYPES)})")
    missing = [k for k in _TYPES if k not in block and k not in ("purpose", "shadows", "image_scale")]
    unknown = sorted(set(block) - set(_TYPES))
    if missing or unknown:
        what = f"missing {', '.join(missing)}" if missing else f"unknown {', '.join(unknown)}"
        raise GeolossError(f"{path}: render: {what} (its fields: {', '.join(_TYPES)})")
    values = {}
    for f in fields(Profile):
        if f.name == "name" or f.name not in block:
            continue
        value, kind = block[f.name], _TYPES[f.name]
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool) if kind is float
              else isinstance(value, kind) and not (kind is int and isinstance(value, bool)))
        if not ok:
            raise GeolossError(f"{path}: render: {f.name} = {value!r} is not {kind.__name__}")
        values[f.name] = float(value) if kind is float else value
    values.setdefault("purpose", "")
    if "image_scale" in values:
        values["image_scale"] = {str(k): float(v) for k, v in values["image_scale"].items()}
    out = Profile(name=str(profile), **values)
    _cache[key] = out
    return out
