"""Plots of rendered models: the laser scan beside its Poisson mesh (chapter 0.1, like the
thesis' ``fig:pointcloudmesh``) and the refiners' speed / accuracy curves (chapter 4.1)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from geoloss import geometry
from geoloss.geometry import quat_to_matrix

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["plot_cloud_and_mesh", "plot_refinement_tradeoff"]


def plot_cloud_and_mesh(cloud, mesh, eye, target, size: tuple[int, int] = (480, 360), fx: float = 220.0):
    """``fig:pointcloudmesh``: the coloured scan (each point a pixel, nearest in front) beside
    its Poisson mesh (vertex colours), both seen by one pinhole camera at ``eye`` looking at
    ``target`` (m); ``cloud``: a :class:`~geoloss.scenes.lidar.Scan`, ``mesh``: a
    :class:`~geoloss.scenes.lidar.Mesh`."""
    import matplotlib.pyplot as plt

    from geoloss.scenes.cameras import Camera
    from geoloss.scenes.lidar import SurfaceRenderer

    w, h = size
    cam = Camera("overview", w, h, fx=fx, fy=fx, cx=(w - 1) / 2, cy=(h - 1) / 2)
    q = geometry.look_at(np.asarray(eye, float), np.asarray(target, float))
    Xc = (cloud.points - np.asarray(eye, float)) @ quat_to_matrix(q)
    front = Xc[:, 2] > 0.05
    Xc, colours = Xc[front], cloud.colours[front]
    col = np.rint(cam.fx * Xc[:, 0] / Xc[:, 2] + cam.cx).astype(int)
    row = np.rint(cam.fy * Xc[:, 1] / Xc[:, 2] + cam.cy).astype(int)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    order = np.argsort(-Xc[inside, 2])  # far first: the nearest point of a pixel is written last
    splat = np.full((h, w, 3), 255, np.uint8)
    splat[row[inside][order], col[inside][order]] = colours[inside][order]
    surface, _ = SurfaceRenderer(mesh.vertices, mesh.triangles, cam, colours=mesh.colours).render(eye, q)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, image, title in zip(axes, (splat, surface), (f"scan: {len(cloud.points):,} points shown",
                                                         f"Poisson mesh: {len(mesh.triangles):,} triangles"), strict=True):
        ax.imshow(image)
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.tight_layout()
    return fig


def plot_refinement_tradeoff(curves: pd.DataFrame, goal_factor: float | None = 5.0,
                             goal_seconds: float | None = 1.0):
    """Chapter 4.1's speed / accuracy curves (:func:`geoloss.experiments.refinement.round_curves`):
    median position (m) and rotation (°) error against the mean seconds a query, one line per
    refinement, a marker per round (round 0: the network's estimate). Log scales; the goal (the
    network's median / ``goal_factor`` at ≤ ``goal_seconds``) shaded."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    labels = list(dict.fromkeys(curves["refinement"]))
    palette = dict(zip(labels, sns.color_palette(n_colors=max(len(labels), 1)), strict=False))
    for ax, column in zip(axes, ("median position (m)", "median rotation (°)"), strict=True):
        for label in labels:
            g = curves[curves["refinement"] == label].sort_values("round")
            ax.plot(g["seconds / query"], g[column], marker="o", markersize=3.5, color=palette[label], label=label)
        start = curves.loc[curves["round"] == 0, column].median()
        if goal_factor and goal_seconds and np.isfinite(start):
            floor = min(float(curves[column].min()), start / goal_factor) / 3
            ax.fill_between([0, goal_seconds], floor, start / goal_factor, color="0.85", zorder=0,
                            label=f"goal: ≤ 1/{goal_factor:g} of the network, ≤ {goal_seconds:g} s")
        ax.set_yscale("log")
        ax.set_xlabel("seconds a query (one core)")
        ax.set_ylabel(column)
        ax.set_xlim(left=0)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig
