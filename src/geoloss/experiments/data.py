"""The datasets chapter, and how every chapter turns its ``scene`` parameter into a dataset."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import pandas as pd

from geoloss import baselines, datasets, evaluate
from geoloss.errors import DataError
from geoloss.paths import data_root
from geoloss.scenes import suite

__all__ = ["data_root", "has_split", "present_datasets", "render_suite", "resolve_dataset", "split_difficulty"]


def present_datasets(root: str | Path | None = None) -> pd.DataFrame:
    """The dataset folders under the data root (``$GEOLOSS_DATA`` or ``<checkout>/data``):
    :func:`geoloss.datasets.discover`."""
    return datasets.discover(root if root is not None else data_root())


def resolve_dataset(scene: str, profile: str, seed: int = 0,
                    frame_scale: float | None = None) -> Path:
    """A chapter's ``scene`` parameter as a dataset folder: a suite scene is rendered at
    ``profile`` (cached; ``frame_scale`` overrides the profile's share of the thesis' image
    counts); anything else is a path, relative ones under the data root."""
    if scene in suite.SCENES:
        return suite.render_scene(scene, profile, seed, frame_scale=frame_scale)
    path = Path(scene).expanduser()
    path = path if path.is_absolute() else data_root() / path
    if not path.exists():
        raise DataError(f"no such scene or dataset folder (fetch it with `geoloss datasets "
                        f"fetch`, or render a suite scene: {', '.join(sorted(suite.SCENES))})",
                        path=path)
    return path


def render_suite(profile: str, names: Iterable[str] | None = None, seed: int = 0,
                 progress: bool = True, render: Iterable[str] | None = None) -> dict[str, Path | pd.DataFrame]:
    """Render the synthetic suite (or ``names`` of it) at ``profile`` through the step cache;
    returns ``{"synthetic/<name>": folder}`` (what :func:`geoloss.tables.dataset_sizes` takes).

    ``render`` (None: all) names the scenes whose frames are rendered; the others enter as the
    pose table they would have (:func:`geoloss.scenes.suite.planned_poses`: the same splits,
    counts and poses, no images), which is all a table of sizes, extents or the pose oracle reads
    — the book renders only the scenes its later chapters train on."""
    from tqdm.auto import tqdm

    names = list(names) if names is not None else list(suite.SCENES)
    rendered = set(names) if render is None else {str(n) for n in render}
    unknown = rendered - set(suite.SCENES)
    if unknown:
        raise DataError(f"render: unknown suite scene(s) {', '.join(sorted(unknown))}; known: "
                        f"{', '.join(suite.SCENES)}")
    return {f"synthetic/{name}": (suite.render_scene(name, profile, seed) if name in rendered
                                  else suite.planned_poses(name, profile, seed))
            for name in tqdm(names, desc=f"suite ({profile})", unit="scene", disable=not progress)}


def split_difficulty(folders: Mapping[str, str | Path | pd.DataFrame], retrieval: bool | Iterable[str] = True,
                     progress: bool = True) -> pd.DataFrame:
    """How hard each dataset's test split is, before any network is trained: per dataset and
    test split (``test``, and ``novel`` where there is one) the frames, the **pose oracle** (the
    nearest training pose to each test pose, :func:`geoloss.baselines.pose_oracle`: a regressor
    that interpolates between training poses has little chance below it) and, with
    ``retrieval``, nearest-image **retrieval** by the frozen EfficientNet-Lite0's pooled
    features (median position m / rotation °). The features are read from (or written to) the
    cache the spatial head trains on — the book's regime —, so the chapters that train on these
    datasets extract nothing again. ``retrieval`` may name the datasets to retrieve on (a key of
    ``folders`` or the part after its ``/``: ``"chess"`` for ``"synthetic/chess"``); the others'
    retrieval columns are NaN (extracting every frame's features costs minutes). A value may be
    a pose table instead of a folder (a suite scene not rendered: :func:`render_suite`'s
    ``render``): its oracle columns are computed, retrieval on it is an error (no images)."""
    from tqdm.auto import tqdm

    rows = []
    for name, folder in tqdm(list(folders.items()), desc="splits", unit="dataset", disable=not progress):
        table = folder if isinstance(folder, pd.DataFrame) else datasets.read_dataset(folder)
        if isinstance(folder, pd.DataFrame) and _wanted(retrieval, name):
            raise DataError(f"{name}: retrieval needs its images, and it was not rendered (only its "
                            "poses: render_suite's render); leave it out of difficulty_retrieval")
        for split in ("test", "novel"):
            if not (table["split"] == split).any():
                continue
            oracle = evaluate.summary(baselines.pose_oracle(table, split))
            row = {"dataset": name, "split": split, "train frames": int((table["split"] == "train").sum()),
                   "test frames": int((table["split"] == split).sum()),
                   "oracle m": oracle["median_position_m"], "oracle °": oracle["median_rotation_deg"]}
            if _wanted(retrieval, name):
                found = evaluate.summary(baselines.descriptor_retrieval(table, split, head="spatial"))
                row.update({"retrieval m": found["median_position_m"],
                            "retrieval °": found["median_rotation_deg"]})
            rows.append(row)
    return pd.DataFrame(rows)


def _wanted(retrieval: bool | Iterable[str], name: str) -> bool:
    if isinstance(retrieval, bool):
        return retrieval
    names = {str(n) for n in retrieval}
    return name in names or name.split("/", 1)[-1] in names


def has_split(dataset: str | Path, split: str) -> bool:
    """Whether the dataset at ``dataset`` has frames in ``split`` (e.g. the suite's ``novel``)."""
    return bool((datasets.read_dataset(dataset)["split"] == split).any())
