"""Chapter 0.1: train on images rendered from a laser scan's mesh, test on the real thing.

Every *source* of training images is a dataset folder in the 7Scenes layout whose training
sequences are rendered from one model of the scene at the suite dataset's own training poses,
and whose test sequences are the suite dataset's photoreal test frames (hard links): the
networks trained on different sources see the same poses and are tested on the same frames, so
their difference is the images' alone. A source is a step of the cache (``"lidar-sets"``).
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss import datasets
from geoloss.cache import cached_dir
from geoloss.scenes import lidar, suite
from geoloss.verdicts import Verdict

__all__ = ["PHOTOREAL", "THESIS_PIPELINE", "Source", "THESIS_LIDAR", "sources", "cloud_preview", "factor_table", "factor_verdict",
           "gap_verdict", "reconstruction_mesh", "source_dataset", "source_table", "structure_verdict"]

_VERSION = 1
#: the thesis' result (line 539): LessMore trained on the mesh renders, tested on real images
THESIS_LIDAR = {"median position (m)": 1.26, "median rotation (°)": 21.7, "line": 539}


@dataclass(frozen=True)
class Source:
    """One way to make training images: ``surface`` ``"true"`` (the scene's own triangles) or
    ``"poisson"`` (the scan's mesh at octree ``depth``); ``colour`` ``"render"`` (the photoreal
    renderer: the suite's own frames), ``"points"`` (the scan's colours: vertex colours of the
    mesh, or the nearest point's on the true surface) or ``"photos"`` (the scanner's photos
    projected on the surface); ``scan``: the scanner's options."""

    surface: str = "poisson"
    colour: str = "points"
    depth: int = 8
    scan: lidar.ScanOptions = lidar.ScanOptions()


def sources(stations: int = 6, face_px: int = 160, photo_px: int = 480, depth: int = 8) -> dict[str, Source]:
    """The chapter's sources: the photoreal reference, the thesis' pipeline (a scan from
    ``stations`` at ``face_px`` a view, meshed at ``depth``), and one factor changed at a time —
    a sparser scan (a third of the stations, half the resolution), colour from the scanner's
    ``photo_px`` photos, the true surface instead of the mesh, a coarser octree (depth − 2)."""
    scan = lidar.ScanOptions(stations=stations, face_px=face_px, photo_px=photo_px)
    sparse = replace(scan, stations=max(1, stations // 3), face_px=max(8, face_px // 2))
    return {
        "photoreal (the true scene)": Source(surface="true", colour="render", scan=scan),
        "Poisson mesh, scan colours": Source(depth=depth, scan=scan),
        "Poisson mesh, sparse scan": Source(depth=depth, scan=sparse),
        "Poisson mesh, photo colours": Source(colour="photos", depth=depth, scan=scan),
        "true surface, scan colours": Source(surface="true", scan=scan),
        f"Poisson mesh, depth {depth - 2}": Source(depth=depth - 2, scan=scan),
    }


#: the labels of :func:`sources`' reference and the thesis' pipeline
PHOTOREAL, THESIS_PIPELINE = "photoreal (the true scene)", "Poisson mesh, scan colours"


@functools.lru_cache(maxsize=4)
def _scan(scene_name: str, options: lidar.ScanOptions) -> lidar.Scan:
    return lidar.scan(suite.build_scene(scene_name), options)


@functools.lru_cache(maxsize=4)
def _mesh(scene_name: str, options: lidar.ScanOptions, depth: int) -> lidar.Mesh:
    return lidar.poisson_mesh(_scan(scene_name, options), depth=depth)


def reconstruction_mesh(scene_name: str, scan: lidar.ScanOptions, depth: int) -> lidar.Mesh:
    """The Poisson mesh (octree ``depth``, scan colours) of suite scene ``scene_name`` scanned
    with ``scan``: the model a refiner renders in place of the true scene (kept in memory)."""
    return _mesh(scene_name, scan, depth)


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:  # another filesystem
        shutil.copy2(src, dst)


def source_dataset(scene_name: str, profile: str, source: Source, seed: int = 0,
                   progress: bool = True) -> Path:
    """The dataset folder of ``source`` (see the module; cached). The photoreal source is the
    suite dataset itself. The folder's ``lidar.json`` holds the scan's and the mesh's statistics."""
    from tqdm.auto import tqdm

    from geoloss.experiments import data

    base = data.resolve_dataset(scene_name, profile, seed=seed)
    if source.colour == "render":
        return base
    table = datasets.read_dataset(base)
    key = {"scene": scene_name, "profile": profile, "seed": seed, "source": asdict(source),
           "base": base.name, "version": _VERSION}

    def build(folder: Path) -> None:
        scene = suite.build_scene(scene_name, seed=seed)
        camera = suite.camera_for(scene_name, profile)
        cloud = _scan(scene_name, source.scan)
        stats: dict[str, Any] = {"scan points": len(cloud.points), "stations": len(cloud.station_xyz)}
        if source.surface == "poisson":
            mesh = _mesh(scene_name, source.scan, source.depth)
            stats.update(lidar.surface_error(mesh, scene))
            vertices, triangles = mesh.vertices, mesh.triangles
        else:
            vertices, triangles = scene.vertices, scene.triangles
        if source.colour == "photos":
            renderer = lidar.SurfaceRenderer(vertices, triangles, camera, colour_at=lidar.photo_colours(cloud))
        elif source.surface == "poisson":
            renderer = lidar.SurfaceRenderer(vertices, triangles, camera, colours=mesh.colours)
        else:
            renderer = lidar.SurfaceRenderer(vertices, triangles, camera, colour_at=lidar.nearest_point_colours(cloud))
        train = table[table["split"] == "train"]
        seqs = {s: k + 1 for k, s in enumerate(sorted(train["sequence"].unique()))}
        for row in tqdm(list(train.itertuples()), desc="mesh renders", unit="frame", disable=not progress):
            rgb, depth = renderer.render(np.array([row.px, row.py, row.pz]), np.array([row.qw, row.qx, row.qy, row.qz]))
            index = int(Path(row.image).name.split("-")[1].split(".")[0])
            datasets.write_7scenes_frame(folder, seqs[row.sequence], index, rgb,
                                         np.array([row.px, row.py, row.pz]), np.array([row.qw, row.qx, row.qy, row.qz]))
        test = table[table["split"] == "test"]
        test_seqs = {s: len(seqs) + k + 1 for k, s in enumerate(sorted(test["sequence"].unique()))}
        for src_seq, n in test_seqs.items():  # the photoreal test frames, as they are
            for f in sorted((base / src_seq).iterdir()):
                _link(f, folder / f"seq-{n:02d}" / f.name)
        datasets.write_7scenes_splits(folder, train=list(seqs.values()), test=list(test_seqs.values()))
        (folder / "lidar.json").write_text(json.dumps(stats, indent=1))

    name = f"{scene_name}-{profile}-{source.surface}-{source.colour}"
    return cached_dir("lidar-sets", key, build, name=name)


def cloud_preview(scene_name: str, source: Source | None = None, max_points: int = 60_000,
                  seed: int = 0) -> tuple[lidar.Scan, lidar.Mesh]:
    """The scan (``max_points`` of it) and its Poisson mesh, for ``fig:pointcloudmesh``."""
    source = source or sources()[THESIS_PIPELINE]
    cloud = _scan(scene_name, source.scan)
    mesh = _mesh(scene_name, source.scan, source.depth)
    if len(cloud.points) > max_points:
        cloud = lidar.subsample(cloud, max_points / len(cloud.points), seed=seed)
    return cloud, mesh


def source_table(results: pd.DataFrame, sets: dict[str, Path]) -> pd.DataFrame:
    """Per source: the scan and mesh statistics, the network's medians (mean ± 95 % over seeds)
    and the thesis' figure beside the thesis' own pipeline's row."""
    from geoloss.experiments import stats

    agg = stats.aggregate(results, "source").set_index("source")
    rows = []
    for label, folder in sets.items():
        meta_path = Path(folder) / "lidar.json"
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        a = agg.loc[label]
        rows.append({"source": label, "scan points": meta.get("scan points"),
                     "mesh triangles": meta.get("triangles"),
                     "mesh error, median (mm)": 1000 * meta["median error (m)"] if "median error (m)" in meta else None,
                     "median position (m)": a["median_position_m_mean"], "± (m)": a["median_position_m_ci95"],
                     "median rotation (°)": a["median_rotation_deg_mean"], "± (°)": a["median_rotation_deg_ci95"],
                     "seeds": int(a["n_seeds"])})
    out = pd.DataFrame(rows).set_index("source")
    out.loc["thesis: LessMore on the mesh renders", ["median position (m)", "median rotation (°)"]] = (
        THESIS_LIDAR["median position (m)"], THESIS_LIDAR["median rotation (°)"])
    return out


def gap_verdict(results: pd.DataFrame, reference: str, mesh: str, mean_pose_m: float | None = None) -> Verdict:
    """The domain gap (claim ``lidar-renders``): the thesis' pipeline's network against the
    photoreal one, seed by seed. **confirmed** when both intervals of mesh − photoreal lie above
    zero; **refuted** when one lies below zero and none above (the mesh-trained network is
    better); else **inconclusive** — a difference that is not significant neither confirms nor
    refutes. ``mean_pose_m``: the mean training pose's median position error on the test split;
    a photoreal network not below 90 % of it learned nothing, and its gap is no evidence."""
    from geoloss.experiments import stats

    comp = stats.paired_comparison(results, mesh, reference, key="source").set_index("metric")
    pos, rot = comp.loc["median_position_m"], comp.loc["median_rotation_deg"]
    ref = results[results["source"] == reference][["median_position_m", "median_rotation_deg"]].mean()
    lo = [r["mean_difference"] - r["ci95"] for r in (pos, rot)]
    hi = [r["mean_difference"] + r["ci95"] for r in (pos, rot)]
    learned = mean_pose_m is None or ref["median_position_m"] < 0.9 * mean_pose_m
    numbers = (f"Trained on the mesh renders, the network's medians are {pos['mean_difference']:+.3f} m and "
               f"{rot['mean_difference']:+.2f}° from the photoreal network's ({ref['median_position_m']:.3f} m, "
               f"{ref['median_rotation_deg']:.2f}°; mean of the paired differences over {int(pos['n_seeds'])} "
               f"seeds ± {pos['ci95']:.3f} m and ± {rot['ci95']:.2f}°, 95 %).")
    extra = {"position_difference_m": pos["mean_difference"], "position_ci95_m": pos["ci95"],
             "rotation_difference_deg": rot["mean_difference"], "rotation_ci95_deg": rot["ci95"]}
    if not learned:
        return Verdict.of("lidar-renders", "inconclusive", numbers + " The structure-based column below is the "
                          "evidence.", why=(f"the photoreal network's {ref['median_position_m']:.3f} m is at the mean "
                                            f"training pose's level ({mean_pose_m:.3f} m): it learned nothing here"),
                          extra=extra)
    if not (math.isfinite(pos["ci95"]) and math.isfinite(rot["ci95"])):
        word, why = "inconclusive", "fewer than two paired seeds"
    elif all(x > 0 for x in lo):
        word, why = "confirmed", "both intervals of mesh − photoreal lie above zero"
    elif any(x < 0 for x in hi) and not any(x > 0 for x in lo):
        word, why = "refuted", "the mesh-trained network is better in an error and worse in none"
    else:
        word, why = "inconclusive", "an interval includes zero"
    return Verdict.of("lidar-renders", word, numbers, why=why + " (network)", extra=extra)


def structure_verdict(rows: pd.DataFrame, reference: str, thesis_pipeline: str) -> Verdict | None:
    """The structure-based localiser (the LessMore column) per source (claim ``lidar-renders``):
    where it localises (a finite median: most queries succeed), against the thesis' 1.26 m /
    21.7°. **confirmed** when mapped on the thesis' pipeline's renders it fails or is more than
    10× the photoreal map's median position error, else **refuted**; None without its rows."""
    found = rows[rows["method"] == "active_search"].set_index("scene")
    if found.empty or reference not in found.index or thesis_pipeline not in found.index:
        return None

    def says(label: str) -> str:
        r = found.loc[label]
        if not np.isfinite(r["median_position_m"]):
            return f"{label}: fails on most queries"
        return f"{label}: {r['median_position_m']:.3f} m / {r['median_rotation_deg']:.2f}°"

    others = [s for s in found.index if s != reference]
    ok = [s for s in others if np.isfinite(found.loc[s, "median_position_m"])]
    ref = found.loc[reference]
    text = (f"Mapped on the photoreal training frames the SIFT + PnP localiser places the test frames "
            f"{ref['median_position_m']:.3f} m / {ref['median_rotation_deg']:.2f}° from the truth; mapped on the "
            "other sets: " + "; ".join(says(s) for s in others) + ". ")
    text += f"The sets it works on: {', '.join(ok)}." if ok else "It works on none of the mesh sets."
    mine = found.loc[thesis_pipeline, "median_position_m"]
    broken = not np.isfinite(mine) or mine > 10 * ref["median_position_m"]
    return Verdict.of("lidar-renders", "confirmed" if broken else "refuted", text,
                      why=("SIFT + PnP localiser: " + ("it fails, or is over 10× the photoreal map's error, on the "
                                                        "mesh renders" if broken else
                                                        "within 10× of the photoreal map's error on the mesh renders")))


def factor_table(results: pd.DataFrame, thesis: str, changes: dict[str, str]) -> pd.DataFrame:
    """Each factor of the thesis' hypothesis changed alone (``{factor: source}``) against the
    thesis' pipeline (``thesis``): the mean paired difference in median errors with its 95 %
    interval (negative: the change helps)."""
    from geoloss.experiments import stats

    rows = []
    for factor, other in changes.items():
        comp = stats.paired_comparison(results, other, thesis, key="source").set_index("metric")
        for metric, unit in (("median_position_m", "m"), ("median_rotation_deg", "°")):
            r = comp.loc[metric]
            rows.append({"factor": factor, "source": other, "error": f"{metric.split('_')[1]} ({unit})",
                         "change": r["mean_difference"], "95 % low": r["mean_difference"] - r["ci95"],
                         "95 % high": r["mean_difference"] + r["ci95"], "seeds": int(r["n_seeds"])})
    return pd.DataFrame(rows).set_index(["factor", "error"])


#: the thesis' two suspected causes, and how each changed factor of :func:`sources` bears on
#: them: the sign of the change (changed − thesis' pipeline) that supports the cause
_CAUSES = {"true surface": ("mesh artefacts", -1), "depth": ("mesh artefacts", +1),
           "sparse scan": ("the scan's sparsity", +1)}


def factor_verdict(table: pd.DataFrame | None, why: str = "one seed or no variant trained") -> Verdict:
    """Which factors measurably matter (claim ``lidar-causes``, on the median position error):
    the true surface helping or a coarser mesh hurting supports *mesh artefacts*, a sparser scan
    hurting supports *sparsity*. **confirmed** when every cause tested is supported, **refuted**
    when a cause's factor moves the other way (significantly) and none is supported, else
    **inconclusive**. ``table`` None: *not tested here*, ``why``."""
    if table is None:
        return Verdict.of("lidar-causes", "not tested here", why=why)
    helps, no = [], []
    support: dict[str, list[int]] = {}
    for factor, g in table.groupby(level="factor", sort=False):
        pos = g.iloc[0]  # the position row
        (helps if pos["95 % high"] < 0 else no).append(f"{factor} ({pos['change']:+.3f} m)")
        for key, (cause, sign) in _CAUSES.items():
            if str(factor).startswith(key):
                lo, hi = sign * pos["95 % low"], sign * pos["95 % high"]
                lo, hi = min(lo, hi), max(lo, hi)
                support.setdefault(cause, []).append(1 if lo > 0 else -1 if hi < 0 else 0)
    text = "Changing " + (", ".join(helps) + " lowers the median position error measurably"
                          if helps else "no single factor lowers the median position error measurably")
    if no:
        text += "; " + ", ".join(no) + (" does" if len(no) == 1 else " do") + " not (its interval includes zero or lies above)"
    text += "."
    if not support:
        return Verdict.of("lidar-causes", "not tested here", text, why="no factor of the mesh or the scan's density was trained")
    backed = {c: max(v) == 1 for c, v in support.items()}
    against = {c: min(v) == -1 and max(v) < 1 for c, v in support.items()}
    if all(backed.values()):
        word = "confirmed"
    elif any(against.values()) and not any(backed.values()):
        word = "refuted"
    else:
        word = "inconclusive"
    why = "; ".join(f"{c}: " + ("supported" if backed[c] else "contradicted" if against[c] else "no significant effect")
                    for c in support)
    return Verdict.of("lidar-causes", word, text, why=why)
