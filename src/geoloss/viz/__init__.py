"""Every plot the book shows. The notebooks call these; they do not draw by hand.

Sections: training results (cumulative error histograms, grids); scenes and photogrammetry
plots follow below them; the navigation chapters' plots are in :mod:`geoloss.viz.navigation`, the rendered models' (0.1's scan and mesh, 4.1's refinement) in
:mod:`geoloss.viz.renders`, the loss' geometry (chapters 2.0, 2.1) in :mod:`geoloss.viz.losses`,
all re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from geoloss import evaluate, geometry, photogrammetry
from geoloss.errors import GeolossError
from geoloss.geometry import quat_to_matrix
from geoloss.scenes import build_scene, floor_plan
from geoloss.viz.diagrams import plot_epipolar, plot_pipeline, plot_turtlebot_dof
from geoloss.viz.losses import (
    plot_beta_tradeoff,
    plot_iteration_curve,
    plot_loss_balance,
    plot_loss_geometry,
    plot_loss_pull,
)
from geoloss.viz.navigation import (
    animate_episode,
    plot_amcl_traces,
    plot_compound_path,
    plot_compound_paths,
    plot_episodes,
    plot_floor_map,
    plot_line_paths,
    plot_spin_paths,
)
from geoloss.viz.renders import plot_cloud_and_mesh, plot_refinement_tradeoff

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes

__all__ = [
    "plot_camera_paths",
    "plot_beta_tradeoff",
    "plot_cloud_and_mesh",
    "plot_cumulative_errors",
    "plot_cumulative_errors_pair",
    "plot_cumulative_grid",
    "plot_epipolar",
    "plot_learning_curves",
    "plot_uncertainty",
    "plot_frames",
    "plot_grid_cells",
    "plot_iteration_curve",
    "plot_loss_balance",
    "plot_loss_geometry",
    "plot_loss_pull",
    "plot_pipeline",
    "plot_refinement_tradeoff",
    "plot_sfm_cloud",
    "plot_sfm_clouds",
    "plot_sfm_timing",
    "plot_sift_keypoints",
    "plot_turtlebot_dof",
    # geoloss.viz.navigation
    "animate_episode",
    "plot_amcl_traces",
    "plot_compound_path",
    "plot_compound_paths",
    "plot_episodes",
    "plot_floor_map",
    "plot_line_paths",
    "plot_spin_paths",
]


# --- training results (chapters 2.x) --------------------------------------------------------------


def plot_cumulative_errors(errors_by_method: Mapping[str, pd.DataFrame], kind: str = "position",
                           ax: Axes | None = None) -> Axes:
    """Cumulative histograms (seaborn ``ecdfplot``) of one error per method, medians dotted.

    Each method's curve is the fraction of *all* its frames with an error ≤ x (failed frames
    count, as an error beyond the axis); its median is a dotted vertical line of the same
    colour. x: position error (m) or rotation error (°); y: fraction of frames.
    """
    import matplotlib.pyplot as plt
    import pandas as pd
    import seaborn as sns


    column = evaluate._column(kind)
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 3.5))
    names = list(errors_by_method)
    palette = dict(zip(names, sns.color_palette(n_colors=max(len(names), 1)), strict=False))
    values = {name: evaluate._error_arrays(df)[0 if column == evaluate.ERROR_COLUMNS[0] else 1]
              for name, df in errors_by_method.items()}
    finite = np.concatenate([v[np.isfinite(v)] for v in values.values()] or [np.zeros(0)])
    x_max = float(finite.max()) * 1.05 if finite.size and finite.max() > 0 else 1.0
    beyond = x_max * 1e3  # failures: on the curve's denominator, off the axis
    long = pd.DataFrame({
        "method": np.concatenate([[name] * len(v) for name, v in values.items()] or [[]]),
        "error": np.concatenate([np.where(np.isfinite(v), v, beyond) for v in values.values()]
                                or [np.zeros(0)]),
    })
    if len(long):
        sns.ecdfplot(data=long, x="error", hue="method", hue_order=names, palette=palette, ax=ax)
    for name, v in values.items():
        median = float(np.median(v)) if len(v) else math.nan
        if np.isfinite(median):
            ax.axvline(median, color=palette[name], linestyle=":", linewidth=1.2)
    ax.set_xlim(0.0, x_max)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel(evaluate._AXIS_LABELS[kind])
    ax.set_ylabel("fraction of frames")
    return ax


def plot_cumulative_errors_pair(errors_by_method, title: str | None = None):
    """Position and rotation cumulative error histograms side by side (thesis' ``tab:cumhists``
    style: fraction of frames with error ≤ x, the median dotted)."""
    import matplotlib.pyplot as plt


    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    plot_cumulative_errors(errors_by_method, "position", ax=left)
    plot_cumulative_errors(errors_by_method, "rotation", ax=right)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_cumulative_grid(errors_by_scene: Mapping[str, Mapping[str, pd.DataFrame]],
                         titles: Mapping[str, str] | None = None):
    """``tab:cumhists``: for each scene a row of two cumulative histograms (position, rotation;
    :func:`plot_cumulative_errors`, medians dotted), one curve per method; ``titles``: a
    scene's label (e.g. the thesis scene it stands for)."""
    import matplotlib.pyplot as plt

    scenes = list(errors_by_scene)
    fig, axes = plt.subplots(len(scenes), 2, figsize=(10, 2.9 * max(len(scenes), 1)), squeeze=False)
    for k, scene in enumerate(scenes):
        for j, kind in enumerate(("position", "rotation")):
            ax = plot_cumulative_errors(errors_by_scene[scene], kind, ax=axes[k, j])
            ax.set_title(f"{(titles or {}).get(scene, scene)}: {kind}", fontsize=10)
            if k or j:
                legend = ax.get_legend()
                if legend is not None:
                    legend.remove()
    fig.tight_layout()
    return fig


def plot_learning_curves(logs: Mapping[str, pd.DataFrame], ax: Axes | None = None,
                         window: int = 25) -> Axes:
    """Training loss against step (a moving mean over ``window`` steps), one curve per run;
    ``logs``: a label per run → its ``log.jsonl`` (:func:`geoloss.train.read_log`). A log
    scale, since PoseNet's β-weighted rotation term starts orders of magnitude above the end."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    palette = sns.color_palette(n_colors=max(len(logs), 1))
    for colour, (label, log) in zip(palette, logs.items(), strict=False):
        smooth = log["loss"].rolling(window, min_periods=1).mean()
        ax.plot(log["step"], smooth, color=colour, label=label, linewidth=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel(f"training loss (mean of {window} steps)")
    ax.legend(fontsize=8)
    return ax


def plot_uncertainty(frames: pd.DataFrame, title: str | None = None):
    """Bayesian PoseNet's MC-dropout uncertainty against its error, one point per test frame:
    position (trace of the samples' covariance, m², against the error in m) and rotation
    (unitless trace against °), log–log, Spearman's ρ in each title."""
    import matplotlib.pyplot as plt
    from scipy import stats

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax_, (kind, err, unc, unit) in zip(axes, (
            ("position", "position_error_m", "position_uncertainty_m2", "m²"),
            ("rotation", "rotation_error_deg", "rotation_uncertainty", "")), strict=True):
        x, y = frames[unc].to_numpy(float), frames[err].to_numpy(float)
        ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
        ax_.scatter(x[ok], y[ok], s=6, alpha=0.4)
        ax_.set_xscale("log")
        ax_.set_yscale("log")
        ax_.set_xlabel(f"{kind} uncertainty" + (f" ({unit})" if unit else ""))
        ax_.set_ylabel(evaluate._AXIS_LABELS[kind])
        rho = stats.spearmanr(x[ok], y[ok]).statistic if ok.sum() > 2 else math.nan
        ax_.set_title(f"{title + ': ' if title else ''}{kind}, Spearman ρ = {rho:.2f}", fontsize=10)
    fig.tight_layout()
    return fig


def plot_grid_cells(summary, metrics=("median_position_m", "median_rotation_deg"),
                    label: str = "cell"):
    """Mean ± 95 % interval over seeds of each cell of a grid (rows of :func:`aggregate`)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 0.35 * len(summary) + 1.5),
                             sharey=True, squeeze=False)
    y = np.arange(len(summary))
    units = {"_m": "m", "_deg": "°"}
    for ax, metric in zip(axes[0], metrics, strict=True):
        mean = summary[f"{metric}_mean"].to_numpy(float)
        half = np.nan_to_num(summary[f"{metric}_ci95"].to_numpy(float))
        ax.errorbar(mean, y, xerr=half, fmt="o", capsize=3)
        unit = next((u for suffix, u in units.items() if metric.endswith(suffix)), "")
        ax.set_xlabel(f"{metric.replace('_', ' ')} ({unit}), mean ± 95 % CI")
        ax.grid(axis="x", alpha=0.3)
    axes[0, 0].set_yticks(y, summary[label])
    axes[0, 0].invert_yaxis()
    fig.tight_layout()
    return fig


# --- photogrammetry ---------------------------------------------------------------------------------


def plot_sfm_cloud(sfm_dir, sim=None, ax=None, max_points: int = 20000, frustum_m: float | None = None,
                   title: str | None = None, view: tuple[float, float] = (25.0, -60.0)):
    """The sparse cloud of an SfM run with its cameras as red frustums (like ``fig:roomvidsparse``).

    ``sim`` (a :class:`~geoloss.geometry.Sim3`, e.g. gravity + scale or the Sim(3) to ground truth)
    moves everything first, so y is up and units are metres. Points keep their colours; frustums
    are drawn ``frustum_m`` deep (default 4 % of the cloud's extent). Axes: x, z on the floor, y up.
    """
    import matplotlib.pyplot as plt

    rec = photogrammetry.load_model(sfm_dir)
    xyz, rgb = photogrammetry.model_points(rec)
    _, p, q = photogrammetry.camera_poses(rec)
    if sim is not None:
        xyz = sim.apply_points(xyz) if len(xyz) else xyz
        p, q = sim.apply_poses(p, q) if len(p) else (p, q)
    rng = np.random.default_rng(0)
    if len(xyz) > max_points:
        keep = rng.choice(len(xyz), max_points, replace=False)
        xyz, rgb = xyz[keep], rgb[keep]
    if ax is None:
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
    if len(xyz):
        lo, hi = np.percentile(xyz, [2, 98], axis=0)
        inside = np.all((xyz >= lo - 0.2 * (hi - lo)) & (xyz <= hi + 0.2 * (hi - lo)), axis=1)
        xyz, rgb = xyz[inside], rgb[inside]
        ax.scatter(xyz[:, 0], xyz[:, 2], xyz[:, 1], c=rgb / 255.0, s=0.5, depthshade=False)
    extent = float(np.linalg.norm(np.ptp(np.r_[xyz, p], axis=0))) if len(xyz) + len(p) else 1.0
    depth = frustum_m if frustum_m is not None else 0.04 * extent
    cam = next(iter(rec.cameras.values()))
    w, h = cam.width / (2 * cam.focal_length_x), cam.height / (2 * cam.focal_length_y)
    corners = np.array([[-w, -h, 1], [w, -h, 1], [w, h, 1], [-w, h, 1]]) * depth
    for pi, qi in zip(p, q, strict=True):
        c = corners @ geometry.quat_to_matrix(qi).T + pi
        for a, b in [(0, 1), (1, 2), (2, 3), (3, 0)]:
            ax.plot(*[[c[a, k], c[b, k]] for k in (0, 2, 1)], color="red", lw=0.5)
        for a in range(4):
            ax.plot(*[[pi[k], c[a, k]] for k in (0, 2, 1)], color="red", lw=0.5)
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_zlabel("y (up)")
    ax.view_init(*view)
    try:
        ax.set_box_aspect(np.ptp(np.r_[xyz, p][:, [0, 2, 1]], axis=0) + 1e-6)
    except (AttributeError, ValueError):
        pass
    ax.set_title(title or f"{rec.num_reg_images()} cameras, {rec.num_points3D()} points", fontsize=9)
    return ax


def plot_sfm_clouds(runs: Mapping, sims: Mapping | None = None, ncols: int = 3):
    """:func:`plot_sfm_cloud` for several runs side by side (``label -> sfm_dir``); a run without
    a model shows its label and "no model" (like ``tab:failedwestwing``)."""
    import matplotlib.pyplot as plt


    n = max(len(runs), 1)
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig = plt.figure(figsize=(4.2 * ncols, 3.8 * nrows))
    for k, (label, folder) in enumerate(runs.items()):
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
        try:
            plot_sfm_cloud(folder, (sims or {}).get(label), ax=ax, title=label)
        except GeolossError:
            ax.set_title(f"{label}: no model", fontsize=9)
    fig.tight_layout()
    return fig


def plot_sfm_timing(timing: pd.DataFrame, ax=None, target_s: float | None = 600.0):
    """SfM wall time (s) against the number of frames, one line per matcher (and mapper, when
    there are several), log-log axes; ``target_s`` a dashed line (the issue's 10 minutes).

    ``timing``: columns ``matcher, frames, seconds`` and optionally ``mapper`` and
    ``registered_fraction`` (printed beside each point, in %).
    """
    import matplotlib.pyplot as plt
    import seaborn as sns

    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 3.8))
    data = timing.copy()
    data["method"] = data["matcher"]
    if "mapper" in data and data["mapper"].nunique() > 1:
        data["method"] = data["matcher"] + " / " + data["mapper"]
    sns.lineplot(data=data, x="frames", y="seconds", hue="method", marker="o", ax=ax)
    if "registered_fraction" in data:
        for row in data.itertuples(index=False):
            ax.annotate(f"{100 * row.registered_fraction:.0f}%", (row.frames, row.seconds),
                        textcoords="offset points", xytext=(4, 4), fontsize=7)
    if target_s:
        ax.axhline(target_s, ls="--", color="0.5", lw=1)
        ax.annotate(f"{target_s / 60:.0f} min", (data["frames"].min(), target_s),
                    textcoords="offset points", xytext=(2, 3), fontsize=7, color="0.4")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("frames")
    ax.set_ylabel("SfM wall time (s)")
    ax.legend(title=None, fontsize=8)
    return ax


# --- scenes -----------------------------------------------------------------------------------------


def plot_frames(images, titles=None, ncols: int = 4, width: float = 3.2, fontsize: float = 8):
    """A contact sheet of frames (the thesis' sample-image tables): ``images`` are H×W×3 uint8
    arrays or image paths, laid out ``ncols`` to a row, each ``width`` inches wide, with
    ``titles`` (one per image) above them. Returns the figure."""
    import matplotlib.pyplot as plt
    from PIL import Image

    arrays = [np.asarray(Image.open(im).convert("RGB")) if not isinstance(im, np.ndarray) else im
              for im in images]
    n = len(arrays)
    if n == 0:
        raise ValueError("plot_frames needs at least one image")
    titles = list(titles) if titles is not None else [None] * n
    if len(titles) != n:
        raise ValueError(f"{n} images but {len(titles)} titles")
    ncols = max(1, min(int(ncols), n))
    nrows = math.ceil(n / ncols)
    aspect = max(a.shape[0] / a.shape[1] for a in arrays)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, (width * aspect + 0.35) * nrows),
                             squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if k < n:
            ax.imshow(arrays[k])
            if titles[k]:
                ax.set_title(titles[k], fontsize=fontsize)
    fig.tight_layout()
    return fig


def _path_parts(tables_or_poses) -> list[tuple[str, str | None, np.ndarray, np.ndarray]]:
    """``(label, split, p (N, 3), q (N, 4))`` per path from a pose table (one path per sequence),
    a :class:`~geoloss.scenes.trajectories.Trajectory`, a ``(p, q)`` pair, or a mapping (or
    list) of those."""
    import pandas as pd

    def one(label, obj):
        if isinstance(obj, pd.DataFrame):
            parts = []
            groups = obj.groupby("sequence", sort=True) if "sequence" in obj else [(label, obj)]
            for seq, df in groups:
                split = str(df["split"].iloc[0]) if "split" in df else None
                name = str(seq) if label is None else f"{label} {seq}"
                parts.append((name, split, df[["px", "py", "pz"]].to_numpy(float),
                              df[["qw", "qx", "qy", "qz"]].to_numpy(float)))
            return parts
        if hasattr(obj, "p") and hasattr(obj, "q"):
            return [(label or getattr(obj, "kind", "path"), None, np.asarray(obj.p, float),
                     np.asarray(obj.q, float))]
        p, q = obj
        return [(label or "path", None, np.asarray(p, float), np.asarray(q, float))]

    if isinstance(tables_or_poses, Mapping):
        return [part for k, v in tables_or_poses.items() for part in one(str(k), v)]
    if isinstance(tables_or_poses, list):
        return [part for k, v in enumerate(tables_or_poses) for part in one(f"path {k + 1}", v)]
    return one(None, tables_or_poses)


def plot_camera_paths(tables_or_poses, scene=None, ax: Axes | None = None, tick_every: int | None = None,
                      plan_height: float = 1.0, legend: bool = True) -> Axes:
    """Top view (x–z plane, metres) of camera paths: the camera centres as lines, with a short
    tick along each ``tick_every``-th camera's heading (its optical axis projected on the floor).

    ``tables_or_poses``: a pose table (``px..qz``; one path per ``sequence``, coloured by
    sequence, dashed when its ``split`` is ``test``), a trajectory, a ``(p, q)`` pair, or a
    mapping/list of those. ``scene``: a :class:`~geoloss.scenes.mesh.Scene` or a suite scene
    name; draws its floor plan (the mesh cut at ``plan_height`` m: walls and tall furniture,
    dark grey) and the footprints of its furniture (light grey).
    """
    import matplotlib.pyplot as plt
    import seaborn as sns
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Rectangle


    ax = ax or plt.subplots(figsize=(6, 5))[1]
    if isinstance(scene, str):
        scene = build_scene(scene)
    if scene is not None:
        for x0, z0, x1, z1 in scene.obstacles:
            ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, color="0.88", zorder=0))
        ax.add_collection(LineCollection(floor_plan(scene, plan_height), colors="0.35", linewidths=1.0,
                                         zorder=1))
    parts = _path_parts(tables_or_poses)
    palette = sns.color_palette("tab10", n_colors=max(len(parts), 1))
    extent = 1.0
    all_p = [p for _, _, p, _ in parts if len(p)]
    if all_p:
        xz = np.concatenate(all_p)[:, [0, 2]]
        extent = max(float(np.ptp(xz[:, 0])), float(np.ptp(xz[:, 1])), 0.5)
    tick = 0.04 * extent
    for colour, (label, split, p, q) in zip(palette, parts, strict=False):
        if not len(p):
            continue
        style = "--" if split == "test" else "-"
        name = label if split is None else f"{label} ({split})"
        ax.plot(p[:, 0], p[:, 2], style, color=colour, linewidth=1.2, label=name, zorder=3)
        ax.plot(p[0, 0], p[0, 2], "o", color=colour, ms=4, zorder=4)
        every = tick_every or max(1, len(p) // 40)
        fwd = quat_to_matrix(q[::every])[:, :, 2]
        h = fwd[:, [0, 2]]
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-9)
        start = p[::every][:, [0, 2]]
        ax.add_collection(LineCollection(np.stack([start, start + tick * h], 1), colors=[colour],
                                         linewidths=0.8, zorder=3))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    if legend and parts:
        if len(parts) > 6:  # many sequences: beside the plot, not over the paths
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), framealpha=0.8)
        else:
            ax.legend(fontsize=7, loc="best", framealpha=0.8)
    return ax


def plot_sift_keypoints(image, keypoints, ax: Axes | None = None, title: str | None = None,
                        max_drawn: int = 2000) -> Axes:
    """``image`` with its SIFT ``keypoints`` drawn on it — (N, 2) ``x, y`` in pixels, or (N, 4)
    with ``scale`` (pixels; circle radius = 2 scales) and ``orientation`` (radians; a radius
    line), as :func:`geoloss.photogrammetry.sift_keypoints` returns — and the count in the
    title. COLMAP's ``+0.5`` pixel-centre offset is undone for drawing."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection, LineCollection

    img = np.asarray(image)
    kp = np.asarray(keypoints, dtype=float).reshape(-1, np.shape(keypoints)[-1] if len(keypoints) else 2)
    ax = ax or plt.subplots(figsize=(6, 6 * img.shape[0] / img.shape[1]))[1]
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None)
    n = len(kp)
    shown = kp[:max_drawn]
    if len(shown):
        xy = shown[:, :2] - 0.5
        if shown.shape[1] >= 3:
            r = 2.0 * shown[:, 2]
            ax.add_collection(EllipseCollection(2 * r, 2 * r, np.zeros(len(r)), units="xy", offsets=xy,
                                                offset_transform=ax.transData, facecolors="none",
                                                edgecolors="yellow", linewidths=0.6))
            if shown.shape[1] >= 4:
                tip = xy + r[:, None] * np.c_[np.cos(shown[:, 3]), np.sin(shown[:, 3])]
                ax.add_collection(LineCollection(np.stack([xy, tip], 1), colors="yellow", linewidths=0.5))
        else:
            ax.plot(xy[:, 0], xy[:, 1], "+", color="yellow", ms=4, mew=0.7)
    ax.set_xlim(-0.5, img.shape[1] - 0.5)
    ax.set_ylim(img.shape[0] - 0.5, -0.5)
    ax.axis("off")
    ax.set_title(f"{title + ': ' if title else ''}{n} SIFT keypoints", fontsize=9)
    return ax
