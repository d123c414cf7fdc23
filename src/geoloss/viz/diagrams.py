"""The thesis' explanatory figures that are drawings, not results: the whole pipeline
(``fig:fullpipeline``), the TurtleBot's three degrees of freedom (``fig:turtlebotdof``) and the
epipolar geometry of two views (``fig:epipolar``). Each is drawn from its definition, so a
reader can change the numbers and see the geometry move."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_epipolar", "plot_pipeline", "plot_turtlebot_dof"]

#: the thesis' chain, stage by stage: (label, what the book's chapters call it)
PIPELINE = (
    ("video of the room", "hand-held, a few minutes"),
    ("frames", "every k-th, sharpest"),
    ("SfM (COLMAP)", "SIFT, matching, mapping"),
    ("aligned labels", "gravity, metric scale"),
    ("PoseNet", "trained on the labels"),
    ("floor map", "from the reconstruction"),
    ("robot", "localise, plan, drive"),
)


def plot_pipeline(ax=None, stages=PIPELINE):
    """``fig:fullpipeline``: the chain from a video to a robot, as boxes and arrows."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    ax = ax or plt.subplots(figsize=(12, 2.4))[1]
    n = len(stages)
    for i, (title, detail) in enumerate(stages):
        x = i * 1.6
        ax.add_patch(FancyBboxPatch((x, 0), 1.3, 1.0, boxstyle="round,pad=0.05", fc="#e8f0fb", ec="#2b5b9c"))
        ax.text(x + 0.65, 0.62, title, ha="center", va="center", fontsize=9, weight="bold")
        ax.text(x + 0.65, 0.3, detail, ha="center", va="center", fontsize=7, wrap=True)
        if i < n - 1:
            ax.add_patch(FancyArrowPatch((x + 1.35, 0.5), (x + 1.6, 0.5), arrowstyle="-|>", mutation_scale=12))
    ax.set_xlim(-0.1, n * 1.6 - 0.2)
    ax.set_ylim(-0.2, 1.2)
    ax.set_axis_off()
    ax.set_title("From a video of a room to a robot that drives by its camera")
    return ax


def plot_turtlebot_dof(pose=(1.0, 0.8, 0.6), ax=None):
    """``fig:turtlebotdof``: a ground robot's pose has three degrees of freedom — the floor
    position (x, z) and the heading h (rad, from +z towards +x, the project's floor convention:
    :mod:`geoloss.navigation.robot`); its camera's height, roll and pitch are fixed by the mount."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Arc, Circle

    x, z, h = (float(v) for v in pose)
    ax = ax or plt.subplots(figsize=(4.5, 4.5))[1]
    ax.add_patch(Circle((x, z), 0.177, fc="#dddddd", ec="k"))  # a Kobuki's radius
    heading = np.array([np.sin(h), np.cos(h)])
    ax.arrow(x, z, *(0.45 * heading), width=0.012, color="tab:red", length_includes_head=True)
    ax.plot([x, x], [z, z + 0.5], "k:", lw=1)
    ax.add_patch(Arc((x, z), 0.6, 0.6, theta1=90 - np.degrees(h), theta2=90, color="tab:red"))
    ax.text(x + 0.32 * np.sin(h / 2), z + 0.32 * np.cos(h / 2) + 0.04, "h", color="tab:red")
    ax.annotate("", (x, -0.05), (0, -0.05), arrowprops={"arrowstyle": "<->"})
    ax.text(x / 2, -0.13, "x", ha="center")
    ax.annotate("", (-0.05, z), (-0.05, 0), arrowprops={"arrowstyle": "<->"})
    ax.text(-0.16, z / 2, "z", va="center")
    ax.set_xlim(-0.3, x + 0.7)
    ax.set_ylim(-0.3, z + 0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("The robot's three degrees of freedom: (x, z, h)")
    return ax


def plot_epipolar(baseline=(1.0, 0.0, 0.2), point=(0.4, 0.3, 3.0), yaw_deg: float = -15.0, f: float = 1.0,
                  axes=None):
    """``fig:epipolar``: two pinhole cameras ``baseline`` (m) apart, the second turned ``yaw_deg``
    about y; a 3-D ``point`` projects to x₁ and x₂, and x₂ lies on the epipolar line l₂ = F x₁
    (F = K⁻ᵀ [t]ₓ R K⁻¹, here K = diag(f, f, 1)). Left: the top view; right: the second image with
    the epipolar line of x₁, the epipole e₂ (the first camera's centre seen from the second) and x₂.
    Returns the two axes."""
    import matplotlib.pyplot as plt

    c1, c2, X = np.zeros(3), np.asarray(baseline, float), np.asarray(point, float)
    a = np.radians(yaw_deg)
    R2 = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])  # camera 2 → world
    K = np.diag([f, f, 1.0])

    def project(R, c, P):
        p = K @ (R.T @ (P - c))
        return p[:2] / p[2]

    x1, x2 = project(np.eye(3), c1, X), project(R2, c2, X)
    # camera 2's frame: X₂ = R2ᵀ (X − c2) = R X₁ + t with R = R2ᵀ, t = −R2ᵀ c2
    R, t = R2.T, -R2.T @ c2
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = np.linalg.inv(K).T @ tx @ R @ np.linalg.inv(K)
    line = F @ np.array([*x1, 1.0])
    e2 = project(R2, c2, c1)
    axes = axes if axes is not None else plt.subplots(1, 2, figsize=(10, 4))[1]
    top, image = axes
    for c, R_, name in ((c1, np.eye(3), "C₁"), (c2, R2, "C₂")):
        forward = R_ @ np.array([0, 0, 1.0])
        top.arrow(c[0], c[2], 0.4 * forward[0], 0.4 * forward[2], width=0.01, color="tab:blue")
        top.plot([c[0], X[0]], [c[2], X[2]], "k--", lw=1)
        top.text(c[0], c[2] - 0.2, name, ha="center")
    top.plot([c1[0], c2[0]], [c1[2], c2[2]], color="tab:orange", lw=2, label="baseline")
    top.plot(X[0], X[2], "ko")
    top.text(X[0] + 0.05, X[2], "X")
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("z (m)")
    top.set_title("Two views of one point (top view)")
    top.legend(loc="upper right")
    u = np.linspace(-1.5, 1.5, 50)
    if abs(line[1]) > 1e-12:
        image.plot(u, -(line[0] * u + line[2]) / line[1], color="tab:orange", label="epipolar line l₂ = F x₁")
    image.plot(*x2, "ko", label="x₂, the point's image")
    if np.all(np.abs(e2) < 10):
        image.plot(*e2, "x", color="tab:red", ms=10, label="epipole e₂")
    image.set_xlim(-1.5, 1.5)
    image.set_ylim(1.2, -1.2)  # image rows grow downwards
    image.set_xlabel("u (normalised)")
    image.set_ylabel("v (normalised)")
    image.set_title("The second image: x₂ lies on the line of x₁")
    image.legend(loc="lower left", fontsize=8)
    residual = float(np.array([*x2, 1.0]) @ line)
    image.text(0.02, 0.97, f"x₂ᵀ F x₁ = {residual:.1e}", transform=image.transAxes, va="top", fontsize=8)
    return axes
