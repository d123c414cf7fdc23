"""Plots of chapters 2.x: the loss geometry, the pull of each loss, grids, error histograms."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.quiver import Quiver  # noqa: E402

from geoloss import viz  # noqa: E402


def test_loss_geometry_labels_theta_with_its_value():
    ax = viz.plot_loss_geometry(p_hat=(1.0, 1.0), view_deg=90.0)
    texts = [t.get_text() for t in ax.texts]
    assert "θ = 45°" in texts  # d at 45° to a camera looking along +z (90° from +x)


def test_loss_pull_arrows_point_back_to_the_ground_truth():
    fig = viz.plot_loss_pull(["0", "6"], extent=1.0, n=5)
    assert len(fig.axes) == 2
    quiver = next(c for c in fig.axes[0].collections if isinstance(c, Quiver))
    offsets, u, v = quiver.get_offsets(), quiver.U, quiver.V
    away = np.sum(offsets * np.c_[u, v], axis=1)  # arrow · position: negative = towards p
    nonzero = np.linalg.norm(offsets, axis=1) > 0
    assert np.all(away[nonzero] < 0)


def test_grid_cells_and_error_pair():
    summary = pd.DataFrame({"cell": ["ID 6", "ID 7"], "median_position_m_mean": [0.3, 0.4],
                            "median_position_m_ci95": [0.05, np.nan],
                            "median_rotation_deg_mean": [7.0, 8.0],
                            "median_rotation_deg_ci95": [1.0, 0.5]})
    fig = viz.plot_grid_cells(summary)
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["ID 6", "ID 7"]
    errors = {"ID 0": pd.DataFrame({"position_error_m": [0.1, 0.2, np.inf],
                                    "rotation_error_deg": [1.0, 2.0, np.inf]})}
    fig = viz.plot_cumulative_errors_pair(errors, title="t")
    assert len(fig.axes) == 2
    assert "m" in fig.axes[0].get_xlabel() and "°" in fig.axes[1].get_xlabel()
