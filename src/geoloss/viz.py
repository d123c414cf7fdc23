"""Every plot the book shows. The notebooks call these; they do not draw by hand.

Sections: training results (cumulative error histograms, grids), the loss' geometry (chapter
2.1); scenes and photogrammetry plots follow below them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes

__all__ = [
    "plot_cumulative_errors",
    "plot_cumulative_errors_pair",
    "plot_grid_cells",
    "plot_loss_geometry",
    "plot_loss_pull",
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

    from geoloss import evaluate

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


# --- loss geometry (chapter 2.1) ------------------------------------------------------------------


def plot_loss_geometry(ax=None, p=(0.0, 0.0), view_deg: float = 60.0, p_hat=(1.6, 1.4),
                       view_hat_deg: float = 45.0):
    """The thesis' ``fig:geolossdiag`` as a top view (x–z plane): ground-truth camera centre
    ``p`` and viewing direction, prediction ``p̂_3`` and its direction, ``d = p̂_3 − p``, the
    angle θ between ``d`` and the viewing direction and α between the two viewing directions."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Arc

    ax = ax or plt.subplots(figsize=(5, 4.5))[1]
    p, p_hat = np.asarray(p, float), np.asarray(p_hat, float)
    v = np.array([np.cos(np.radians(view_deg)), np.sin(np.radians(view_deg))])
    v_hat = np.array([np.cos(np.radians(view_hat_deg)), np.sin(np.radians(view_hat_deg))])
    d = p_hat - p
    theta = np.degrees(np.arccos(np.clip(d @ v / np.linalg.norm(d), -1, 1)))
    arrow = {"head_width": 0.06, "length_includes_head": True}
    ax.arrow(*p, *(1.2 * v), color="tab:blue", **arrow)
    ax.arrow(*p_hat, *(1.0 * v_hat), color="tab:orange", **arrow)
    ax.arrow(*p, *d, color="tab:red", linestyle="--", **arrow)
    ax.plot(*p, "o", color="tab:blue", ms=8)
    ax.plot(*p_hat, "o", color="tab:orange", ms=8)
    ax.annotate("p (ground truth)", p, xytext=(-10, -18), textcoords="offset points", ha="center")
    ax.annotate("p̂₃ (prediction)", p_hat, xytext=(10, -14), textcoords="offset points")
    ax.annotate("d = p̂₃ − p", p + 0.5 * d, xytext=(8, -12), textcoords="offset points",
                color="tab:red")
    ax.annotate("viewing direction\nv = R(q) e_z", p + 1.2 * v, xytext=(-60, 4),
                textcoords="offset points", color="tab:blue")
    ax.annotate("v̂₃ = R(q̂₃) e_z", p_hat + v_hat, xytext=(4, 4), textcoords="offset points",
                color="tab:orange")
    d_deg = np.degrees(np.arctan2(d[1], d[0]))
    ax.add_patch(Arc(p, 0.8, 0.8, theta1=min(d_deg, view_deg), theta2=max(d_deg, view_deg),
                     color="k"))
    mid = np.radians((d_deg + view_deg) / 2)
    ax.text(*(p + 0.5 * np.array([np.cos(mid), np.sin(mid)])), f"θ = {theta:.0f}°")
    ax.add_patch(Arc(p_hat, 0.7, 0.7, theta1=min(view_deg, view_hat_deg),
                     theta2=max(view_deg, view_hat_deg), color="tab:gray"))
    tip = p_hat + 0.8 * v  # v moved to p̂₃, to show α
    ax.plot([p_hat[0], tip[0]], [p_hat[1], tip[1]], ":", color="tab:blue")
    ax.text(*(p_hat + 0.45 * np.array([np.cos(np.radians(52)), np.sin(np.radians(52))])),
            f"α = {abs(view_deg - view_hat_deg):.0f}°", color="tab:gray")
    ax.set_aspect("equal")
    ax.set_xlim(-0.6, 3.2)
    ax.set_ylim(-0.5, 2.8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("The geometric loss' terms (top view)")
    return ax


def plot_loss_pull(loss_ids=("0", "2", "3", "6"), theta: str = "view", extent: float = 1.0,
                   n: int = 21, view_deg: float = 90.0):
    """How each loss pulls a position prediction: ``−∂L/∂p̂_3`` (arrows) and ``L`` (shading)
    over predictions ``p̂_3`` in the x–z plane around the ground truth at the origin, the camera
    looking along ``view_deg`` (degrees from +x in the x–z plane); rotation predictions exact.

    One sample (the two reductions agree); all three regressors predict the same ``p̂``.
    """
    import matplotlib.pyplot as plt
    import torch

    from geoloss import losses

    xs = np.linspace(-extent, extent, n)
    X, Z = np.meshgrid(xs, xs)
    p_hat = torch.tensor(np.c_[X.ravel(), np.zeros(X.size), Z.ravel()], requires_grad=True)
    p = torch.zeros_like(p_hat)
    yaw = np.radians(90.0 - view_deg)  # our yaw: 0 looks along +z, +90° along +x
    q = torch.tensor([[np.cos(yaw / 2), 0.0, np.sin(yaw / 2), 0.0]]).double().expand(X.size, 4)
    fig, axes = plt.subplots(1, len(loss_ids), figsize=(3.6 * len(loss_ids), 3.6),
                             sharey=True, squeeze=False)
    for ax, loss_id in zip(axes[0], loss_ids, strict=True):
        opts = {"theta": theta} if loss_id != "0" else {}
        loss = losses.get(loss_id, reduction="mean", **opts)
        value = np.empty(X.size)
        grad = np.empty((X.size, 3))
        for k in range(X.size):  # per prediction: the loss is a mean, we want each sample's own
            ph = p_hat[k:k + 1].detach().clone().requires_grad_(True)
            total, _ = loss([ph] * 3, [q[k:k + 1].clone()] * 3, p[k:k + 1], q[k:k + 1])
            (g,) = torch.autograd.grad(total, ph)
            value[k], grad[k] = total.item(), g[0].numpy()
        ax.contourf(X, Z, value.reshape(X.shape), levels=14, cmap="viridis")
        ax.quiver(X, Z, -grad[:, 0].reshape(X.shape), -grad[:, 2].reshape(X.shape),
                  color="white", scale=None, width=0.006)
        v = np.array([np.cos(np.radians(view_deg)), np.sin(np.radians(view_deg))])
        ax.arrow(0, 0, *(0.6 * extent * v), color="tab:red", head_width=0.05 * extent,
                 length_includes_head=True)
        ax.plot(0, 0, "o", color="tab:red")
        ax.set_title(f"ID {loss_id}: {losses.IDS[loss_id].description}", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
    axes[0, 0].set_ylabel("z (m)")
    fig.suptitle(f"−∂L/∂p̂₃ around the ground truth (red: viewing direction; θ reading: {theta})",
                 fontsize=10)
    fig.tight_layout()
    return fig
