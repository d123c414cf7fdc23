"""The loss' geometry (chapters 2.0 and 2.1): the thesis' ``fig:geolossdiag``, how each loss
of ``tab:lossforms`` pulls a position prediction, and PoseNet's position / rotation trade-off."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_beta_tradeoff", "plot_iteration_curve", "plot_loss_balance", "plot_loss_geometry",
           "plot_loss_pull"]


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
                   n: int = 21, view_deg: float = 90.0, **loss_options):
    """How each loss pulls a position prediction: ``−∂L/∂p̂_3`` (arrows) and ``L`` (shading)
    over predictions ``p̂_3`` in the x–z plane around the ground truth at the origin, the camera
    looking along ``view_deg`` (degrees from +x in the x–z plane); rotation predictions exact.

    One sample (the two reductions agree); all three regressors predict the same ``p̂``.
    ``loss_options`` go to every loss but ID 0's θ (e.g. ``gamma=(γ_θ, γ_d)`` of IDs 5 and 6,
    ``omega`` of the default terms).
    """
    import inspect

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
        accepted = inspect.signature(losses._FUNCTIONS[loss_id]).parameters
        opts.update({k: v for k, v in loss_options.items() if k in accepted})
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


def plot_loss_balance(position_error_m: float = 0.3, rotation_error_deg: float = 7.0,
                      betas=(1.0, 10.0, 100.0, 150.0, 250.0, 500.0, 1000.0), omega: float = 1.0):
    """PoseNet's trade-off (ID 0's final regressor): the position term ``ω‖p̂ − p‖`` against the
    rotation term ``β‖q̂ − q‖`` for a prediction ``position_error_m`` and ``rotation_error_deg``
    off, over ``betas`` (unit quaternions φ apart: ``‖q̂ − q‖ = 2 sin(φ/4)``). Where the bars
    cross, a step that halves either error lowers the loss as much."""
    import matplotlib.pyplot as plt

    betas = np.asarray(betas, float)
    position = np.full_like(betas, omega * position_error_m)
    rotation = betas * 2 * np.sin(np.radians(rotation_error_deg) / 4)
    fig, ax = plt.subplots(figsize=(6, 3.4))
    x = np.arange(len(betas))
    ax.bar(x - 0.2, position, 0.4, label=f"ω‖p̂ − p‖ ({position_error_m:g} m, ω = {omega:g})")
    ax.bar(x + 0.2, rotation, 0.4, label=f"β‖q̂ − q‖ ({rotation_error_deg:g}°)")
    ax.set_xticks(x, [f"{b:g}" for b in betas])
    ax.set_yscale("log")
    ax.set_xlabel("β")
    ax.set_ylabel("term of the loss")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _curve_panels(table, x: str, xlabel: str, title: str, marks=()):
    """Median position and rotation error (mean over seeds, 95 % bars) against ``x``, a line per
    loss ID; ``marks``: ``(x value, label)`` drawn as dashed verticals."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, metric, ylabel in zip(axes, ("median_position_m", "median_rotation_deg"),
                                  ("median position error (m)", "median rotation error (°)"), strict=True):
        for loss_id, rows in table.groupby("loss_id", sort=False):
            rows = rows.sort_values(x)
            ax.errorbar(rows[x], rows[f"{metric}_mean"], yerr=rows[f"{metric}_ci95"].fillna(0),
                        marker="o", capsize=3, label=f"ID {loss_id}")
        for value, label in marks:
            ax.axvline(value, color="grey", linestyle="--", linewidth=1)
            ax.annotate(label, (value, 1.0), xycoords=("data", "axes fraction"), rotation=90,
                        va="top", ha="right", fontsize=8, color="grey")
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_beta_tradeoff(table, preset_scale: float | None = None, beta_3: float = 500.0):
    """PoseNet's β figure: median errors against the final regressor's rotation weight
    β₃ = k·500 (log axis), a line per loss ID (``table``: :func:`geoloss.experiments.weights.curve_table`);
    dashed: the thesis' β₃ and the preset's."""
    marks = [(beta_3, "thesis' β")]
    if preset_scale is not None and preset_scale != 1:
        marks.append((preset_scale * beta_3, "preset's β"))
    return _curve_panels(table, "beta_3", "β₃ (rotation weight of the final regressor)",
                         "The β trade-off: one trunk, two errors", marks)


def plot_iteration_curve(table, at: int | None = None):
    """Median errors against the training budget (iterations, log axis), a line per loss ID
    (``table``: :func:`geoloss.experiments.weights.curve_table` by ``iterations``); dashed: the
    chapter's budget ``at``."""
    marks = [(at, "the chapter's budget")] if at else []
    return _curve_panels(table, "iterations", "training iterations", "The learning curve", marks)
