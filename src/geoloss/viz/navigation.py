"""The navigation chapters' plots (3.1, 3.2, 0.4): floor maps, regressed paths, AMCL, drives."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes

__all__ = ["animate_episode", "plot_amcl_traces", "plot_compound_path", "plot_compound_paths", "plot_episodes",
           "plot_floor_map", "plot_line_paths", "plot_spin_paths"]

_GREY = {0: 1.0, 1: 0.0, 2: 0.8}  # FREE white, OCCUPIED black, UNKNOWN light grey


def plot_floor_map(floor, ax: Axes | None = None, paths: Mapping[str, np.ndarray] | None = None,
                   title: str | None = None):
    """The occupancy grid drawn as ``fig:floormap`` (black occupied, white free, grey unknown),
    x right and z down in metres, with optional labelled paths (K×2 floor points)."""
    import matplotlib.pyplot as plt

    if ax is None:
        h, w = floor.shape
        _, ax = plt.subplots(figsize=(min(12.0, max(4.0, 6.0 * w / max(h, 1))), 6.0 if w < 2 * h else 3.0))
    image = np.vectorize(_GREY.get, otypes=[float])(floor.cells)
    x0, z0 = floor.origin
    extent = (x0, x0 + floor.shape[1] * floor.resolution, z0 + floor.shape[0] * floor.resolution, z0)
    ax.imshow(image, cmap="gray", vmin=0, vmax=1, extent=extent, interpolation="nearest")
    for name, xz in (paths or {}).items():
        xz = np.asarray(xz).reshape(-1, 2)
        ax.plot(xz[:, 0], xz[:, 1], lw=1.5)
        ax.annotate(name, xz[0], fontsize=9, weight="bold")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal")
    ax.set_title(title or f"floor map, {1 / floor.resolution:.3f} px/m")
    return ax.figure


def _yaw_hist(ax, yaw_deg, true_deg=None):
    ax.hist(np.mod(yaw_deg, 360), bins=36, range=(0, 360), color="C0")
    if true_deg is not None:
        ax.hist(np.mod(true_deg, 360), bins=36, range=(0, 360), histtype="step", color="k", lw=1, label="true")
    ax.set_xlim(0, 360)
    ax.set_xlabel("yaw (°)")
    ax.set_ylabel("samples per bin")


def plot_spin_paths(regressed: Mapping[str, pd.DataFrame], floor=None):
    """``tab:turtlebotspin``: per in-place rotation the 36-bin histogram of the regressed yaw
    (the true yaw's outline: a perfect network fills it evenly) and the regressed (x, z) with
    their mean (black) beside the true position (red cross)."""
    import matplotlib.pyplot as plt

    keys = list(regressed)
    fig, axes = plt.subplots(len(keys), 2, figsize=(9, 2.6 * len(keys)), squeeze=False)
    for (ax_h, ax_p), key in zip(axes, keys, strict=True):
        df = regressed[key]
        _yaw_hist(ax_h, df.yaw_hat_deg, df.yaw_deg if "yaw_deg" in df else None)
        ax_h.set_title(f"({key}) regressed yaw")
        if floor is not None:
            plot_floor_map(floor, ax_p, title=f"({key}) regressed (x, z)")
        ax_p.scatter(df.x_hat, df.z_hat, s=4, alpha=0.6, label="regressed")
        ax_p.scatter([df.x_hat.mean()], [df.z_hat.mean()], c="k", s=40, label="mean")
        if "x" in df:
            ax_p.scatter([df.x.iloc[0]], [df.z.iloc[0]], c="r", marker="x", s=60, label="true")
        ax_p.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return fig


def plot_line_paths(regressed: Mapping[str, pd.DataFrame], floor=None):
    """``tab:turtlebotline``: per straight drive the regressed (x, z) with their least-squares
    line (and the true path, red) and the histogram of the regressed yaw."""
    import matplotlib.pyplot as plt

    from geoloss.navigation.pathstats import line_residuals

    keys = list(regressed)
    fig, axes = plt.subplots(len(keys), 2, figsize=(9, 2.6 * len(keys)), squeeze=False)
    for (ax_p, ax_h), key in zip(axes, keys, strict=True):
        df = regressed[key]
        if floor is not None:
            plot_floor_map(floor, ax_p, title=f"({key}) regressed (x, z)")
        xz = df[["x_hat", "z_hat"]].to_numpy()
        ax_p.scatter(xz[:, 0], xz[:, 1], s=4, alpha=0.6, c=df.t, cmap="viridis", label="regressed")
        residuals, c, d = line_residuals(xz)
        s = (xz - c) @ d
        ends = c + np.outer([s.min(), s.max()], d)
        ax_p.plot(ends[:, 0], ends[:, 1], "k-", lw=1.5, label="least-squares line")
        if "x" in df:
            ax_p.plot(df.x, df.z, "r-", lw=1, label="true path")
        ax_p.legend(fontsize=7, loc="upper right")
        _yaw_hist(ax_h, df.yaw_hat_deg, df.yaw_deg if "yaw_deg" in df else None)
        ax_h.set_title(f"({key}) regressed yaw")
    fig.tight_layout()
    return fig


def plot_compound_path(df: pd.DataFrame, floor=None, every: int = 16, ax: Axes | None = None,
                       title: str | None = None):
    """``tab:turtlebotadv``: the regressed (x, z) of a compound path and, for every ``every``
    poses, an arrow of their mean regressed yaw (black) at their mean position; the true path
    in red."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    if floor is not None:
        plot_floor_map(floor, ax, title=title)
    ax.scatter(df.x_hat, df.z_hat, s=3, alpha=0.5, c=df.t, cmap="viridis")
    if "x" in df:
        ax.plot(df.x, df.z, "r-", lw=1, label="true path")
    for start in range(0, len(df) - every + 1, every):
        chunk = df.iloc[start:start + every]
        a = np.radians(chunk.yaw_hat_deg.to_numpy())
        mean = math.atan2(np.sin(a).mean(), np.cos(a).mean())
        ax.annotate("", xy=(chunk.x_hat.mean() + 0.25 * math.sin(mean), chunk.z_hat.mean() + 0.25 * math.cos(mean)),
                    xytext=(chunk.x_hat.mean(), chunk.z_hat.mean()),
                    arrowprops={"arrowstyle": "->", "color": "k", "lw": 1.2})
    ax.set_title(title or "")
    return ax.figure


def plot_compound_paths(regressed: Mapping[str, pd.DataFrame], floor=None, every: int = 16):
    """:func:`plot_compound_path` for each drive, side by side."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(regressed), figsize=(6 * len(regressed), 6), squeeze=False)
    for ax, (key, df) in zip(axes.ravel(), regressed.items(), strict=True):
        plot_compound_path(df, floor, every=every, ax=ax, title=f"{key}: regressed poses")
    fig.tight_layout()
    return fig


def plot_episodes(episodes, floor, ncols: int = 3, max_episodes: int = 6):
    """Closed-loop drives: per episode the true path (solid) and the believed one (dotted),
    start ○, goal ★, green when it succeeded and red when not."""
    import matplotlib.pyplot as plt

    episodes = list(episodes)[:max_episodes]
    nrows = max(1, math.ceil(len(episodes) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4 * ncols, 4.5 * nrows), squeeze=False)
    for ax, ep in zip(axes.ravel(), episodes, strict=False):
        plot_floor_map(floor, ax, title=f"{ep.localiser}: {'success' if ep.success else 'failure'}, SPL {ep.spl:.2f}")
        colour = "g" if ep.success else "r"
        ax.plot(ep.truth[:, 0], ep.truth[:, 1], "-", c=colour, lw=1.5)
        ax.plot(ep.estimate[:, 0], ep.estimate[:, 1], ":", c="C0", lw=1)
        ax.plot(*ep.start[:2], "o", c="k")
        ax.plot(*ep.goal[:2], "*", c="gold", ms=14, mec="k")
        ax.title.set_fontsize(8)
    for ax in axes.ravel()[len(episodes):]:
        ax.axis("off")
    fig.tight_layout()
    return fig


def plot_amcl_traces(traces: Mapping[str, pd.DataFrame]):
    """Experiment 0.4: AMCL's pose error and particle spread over time per drive (log scale),
    with the network's error on the same frames where it was measured, and any camera
    localiser's trace (:func:`geoloss.experiments.navigation.camera_trace`) beside them."""
    import matplotlib.pyplot as plt

    fig, (ax_e, ax_s) = plt.subplots(1, 2, figsize=(11, 3.8))
    for i, (name, df) in enumerate(traces.items()):
        # a camera localiser's trace (camera_trace) has no clusters: its name says what it is
        ax_e.plot(df.t, df.error_m, c=f"C{i}", label=f"AMCL, {name}" if "clusters" in df else name)
        if "network_error_m" in df:
            ax_e.plot(df.t, df.network_error_m, c=f"C{i}", ls=":", lw=1, label=f"network, {name}")
        ax_s.plot(df.t, df.spread_m, c=f"C{i}", label=name)
    for ax, label in ((ax_e, "pose error (m)"), (ax_s, "particle spread (m)")):
        ax.set_yscale("log")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def animate_episode(episode, floor, path: str | Path, fps: int = 10, every: int = 2) -> Path:
    """An episode as a GIF (Pillow): the robot's true pose (arrow), its belief (blue), the goal;
    ``every`` control steps a frame. Returns the path written."""
    import matplotlib.pyplot as plt
    from matplotlib import animation

    path = Path(path)
    fig, ax = plt.subplots(figsize=(4.5, 5))
    plot_floor_map(floor, ax, title=f"{episode.localiser}")
    ax.plot(*episode.goal[:2], "*", c="gold", ms=14, mec="k")
    true_line, = ax.plot([], [], "g-", lw=1.5)
    belief_dot, = ax.plot([], [], "o", c="C0", ms=5)
    arrow = ax.annotate("", xy=(0, 0), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "k", "lw": 2})
    idx = list(range(0, len(episode.t), every))

    def draw(k):
        i = idx[k]
        x, z, h = episode.truth[i]
        true_line.set_data(episode.truth[:i + 1, 0], episode.truth[:i + 1, 1])
        belief_dot.set_data([episode.estimate[i, 0]], [episode.estimate[i, 1]])
        arrow.xy, arrow.xyann = (x + 0.3 * math.sin(h), z + 0.3 * math.cos(h)), (x, z)
        return true_line, belief_dot, arrow

    anim = animation.FuncAnimation(fig, draw, frames=len(idx), blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.gif")
    anim.save(tmp, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)
    tmp.replace(path)
    return path
