"""Where data, caches and outputs live. Override with environment variables.

* ``GEOLOSS_DATA``  — datasets root (default ``<checkout>/data``): ``<root>/<dataset>/<scene>``,
  e.g. ``data/7scenes/chess``, ``data/cambridge/KingsCollege``, ``data/synthetic/chess``.
* ``GEOLOSS_CACHE`` — the content-addressed step cache (default ``<checkout>/data/cache``).

``<checkout>`` is the source tree this package was installed from (``pip install -e .``);
for a non-editable install the defaults fall back to ``~/.cache/geoloss``.
Nothing depends on the current working directory.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def project_root() -> Path | None:
    """The source checkout (the folder holding ``pyproject.toml`` above ``src/geoloss``), if any."""
    root = _PACKAGE_DIR.parents[1]
    return root if (root / "pyproject.toml").is_file() and (root / "src").is_dir() else None


def data_root() -> Path:
    """Datasets root: ``$GEOLOSS_DATA`` or ``<checkout>/data``."""
    if env := os.environ.get("GEOLOSS_DATA"):
        return Path(env).expanduser().resolve()
    root = project_root()
    return root / "data" if root else Path.home() / ".cache" / "geoloss" / "data"


def cache_root() -> Path:
    """Step cache root: ``$GEOLOSS_CACHE`` or ``<checkout>/data/cache``."""
    if env := os.environ.get("GEOLOSS_CACHE"):
        return Path(env).expanduser().resolve()
    root = project_root()
    return root / "data" / "cache" if root else Path.home() / ".cache" / "geoloss" / "cache"
