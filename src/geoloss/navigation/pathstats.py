"""Statistics of regressed poses along a simple path (Experiment 3.1, thesis lines 1150–1204).

The thesis could not measure the TurtleBot's true poses, so it judged the *distribution* of the
regressed ones: during an in-place rotation the positions should stay put and the yaw should
fill [0, 360)° evenly (``tab:simplepathstatsspin``); along a straight line the positions should
lie on a line and the yaw stay constant (``tab:simplepathstatsline``). These functions compute
its columns; a simulated drive also has the ground truth they stand in for.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["aggstd", "circular_mean_std_deg", "line_residuals", "line_stats", "spin_stats", "xz_std",
           "yaw_bin_counts", "yaw_bin_stats"]


def aggstd(xz: np.ndarray) -> float:
    """The thesis' σ_xz (eq. ``aggstd``): ``1/(N−1) Σ √((x_i − x̄)² + (z_i − z̄)²)``.

    A mean distance from the centroid (with N − 1 for N), not a standard deviation; the thesis'
    sum runs i = 0 … N, one term too many for N samples: taken here over the N samples."""
    xz = np.asarray(xz, dtype=float).reshape(-1, 2)
    if len(xz) < 2:
        return float("nan")
    return float(np.linalg.norm(xz - xz.mean(0), axis=1).sum() / (len(xz) - 1))


def xz_std(xz: np.ndarray) -> float:
    """The standard deviation of the positions about their centroid:
    ``√(1/(N−1) Σ ((x_i − x̄)² + (z_i − z̄)²))`` (m)."""
    xz = np.asarray(xz, dtype=float).reshape(-1, 2)
    if len(xz) < 2:
        return float("nan")
    return float(np.sqrt((np.linalg.norm(xz - xz.mean(0), axis=1) ** 2).sum() / (len(xz) - 1)))


def yaw_bin_counts(yaw_deg: np.ndarray, bins: int = 36) -> np.ndarray:
    """Samples per yaw bin: ``bins`` equal bins over [0, 360)°."""
    yaw = np.mod(np.asarray(yaw_deg, dtype=float), 360.0)
    return np.histogram(yaw, bins=bins, range=(0.0, 360.0))[0]


def _iqr_keep(values: np.ndarray, k: float = 1.5) -> np.ndarray:
    q1, q3 = np.percentile(values, [25, 75])
    return (values >= q1 - k * (q3 - q1)) & (values <= q3 + k * (q3 - q1))


def yaw_bin_stats(yaw_deg: np.ndarray, bins: int = 36, iqr_k: float = 1.5) -> dict[str, float]:
    """``tab:simplepathstatsspin``'s yaw columns: mean and std (ddof 1) of the samples per bin,
    and the same over the bins left after removing outlier *bins* — counts beyond
    ``iqr_k`` · IQR of the quartiles. (The thesis' filtered mean, 2.74 against 7.69 samples a
    bin for 277 samples, is only reachable by dropping the crowded bins, not single samples.)
    A perfect spin has every bin at N / bins and a std of 0."""
    counts = yaw_bin_counts(yaw_deg, bins).astype(float)
    kept = counts[_iqr_keep(counts, iqr_k)]
    return {"per_bin_mean": float(counts.mean()), "per_bin_std": float(counts.std(ddof=1)),
            "filtered_mean": float(kept.mean()), "filtered_std": float(kept.std(ddof=1)),
            "empty_bins": int((counts == 0).sum())}


def circular_mean_std_deg(yaw_deg: np.ndarray) -> tuple[float, float]:
    """The circular mean of angles (°, in [0, 360)) and the std (ddof 1) of their deviations
    from it, wrapped to (−180, 180] — the thesis' "yaw's mean & std" of 356.77°, 3.97°."""
    a = np.radians(np.asarray(yaw_deg, dtype=float))
    mean = np.arctan2(np.sin(a).mean(), np.cos(a).mean())
    dev = np.degrees(np.angle(np.exp(1j * (a - mean))))
    std = float(dev.std(ddof=1)) if len(dev) > 1 else float("nan")
    return float(np.mod(np.degrees(mean), 360.0)), std


def line_residuals(xz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares line through the positions and each one's residual (signed orthogonal
    distance, m): returns ``(residuals, centroid, direction)``. Orthogonal (total least squares)
    rather than z-on-x regression, so a line along z fits as well as one along x."""
    xz = np.asarray(xz, dtype=float).reshape(-1, 2)
    centroid = xz.mean(0)
    _, _, vt = np.linalg.svd(xz - centroid, full_matrices=False)
    direction, normal = vt[0], vt[1] if len(vt) > 1 else np.array([-vt[0][1], vt[0][0]])
    return (xz - centroid) @ normal, centroid, direction


def spin_stats(xz: np.ndarray, yaw_deg: np.ndarray, bins: int = 36) -> dict[str, float]:
    """One row of ``tab:simplepathstatsspin`` for an in-place rotation: samples, (x, z) mean,
    σ_xz by eq. ``aggstd`` and the plain std, and the yaw samples per bin (raw and filtered)."""
    xz = np.asarray(xz, dtype=float).reshape(-1, 2)
    mean = xz.mean(0)
    return {"samples": len(xz), "x_mean": float(mean[0]), "z_mean": float(mean[1]),
            "sigma_xz_aggstd": aggstd(xz), "sigma_xz_std": xz_std(xz),
            **yaw_bin_stats(yaw_deg, bins)}


def line_stats(xz: np.ndarray, yaw_deg: np.ndarray) -> dict[str, float]:
    """One row of ``tab:simplepathstatsline`` for a straight drive: samples, the sum of squared
    residuals to the least-squares line (m²) and per sample, the yaw's circular mean and std."""
    residuals, _, direction = line_residuals(xz)
    yaw_mean, yaw_std = circular_mean_std_deg(yaw_deg)
    ssr = float((residuals ** 2).sum())
    spread = float(np.ptp(np.asarray(xz, dtype=float).reshape(-1, 2), axis=0).max()) if len(residuals) else 0.0
    heading = float(np.mod(np.degrees(np.arctan2(direction[0], direction[1])), 180.0)) if spread > 1e-9 else float("nan")
    return {"samples": len(residuals), "residuals_squared": ssr, "per_sample": ssr / max(len(residuals), 1),
            "yaw_mean_deg": yaw_mean, "yaw_std_deg": yaw_std, "line_heading_deg": heading}


def table(rows: dict[str, dict[str, float]]) -> pd.DataFrame:
    """Rows of :func:`spin_stats` / :func:`line_stats` keyed by path ID, as a DataFrame."""
    return pd.DataFrame.from_dict(rows, orient="index")
