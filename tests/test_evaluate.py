"""Evaluation: errors, medians and threshold shares with failures, histograms, timing, memory."""

import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from geoloss import evaluate as ev  # noqa: E402
from geoloss import viz  # noqa: E402
from geoloss.train import FeatureSet  # noqa: E402

torch.set_num_threads(1)


def quat_z(deg):
    """Unit quaternion (w, x, y, z) of a rotation by ``deg`` degrees about z."""
    h = np.radians(deg) / 2
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def errors_df(pos, rot):
    return pd.DataFrame({"position_error_m": pos, "rotation_error_deg": rot})


# --- errors ----------------------------------------------------------------------------------------


def test_errors_by_hand():
    p = np.array([[1.0, 2.0, 3.0]] * 5)
    q = np.array([quat_z(30.0)] * 5)
    p_hat = p + np.array([[0.03, 0, 0], [0, 0.3, 0.4], [0, 0, 0], [np.nan, 0, 0], [0, 0, 0]])
    q_hat = np.array([quat_z(34.0), -3.0 * quat_z(20.0), quat_z(30.0), quat_z(30.0),
                      np.zeros(4)])
    err = ev.errors(p_hat, q_hat, torch.tensor(p), q)
    np.testing.assert_allclose(err["position_error_m"][:3], [0.03, 0.5, 0.0], atol=1e-12)
    # q̂ of any norm and sign: 4° and 10° from q.
    np.testing.assert_allclose(err["rotation_error_deg"][:3], [4.0, 10.0, 0.0], atol=1e-9)
    # NaN in p̂, or q̂ = 0: a failure, infinite in both columns.
    assert np.isinf(err.loc[3:, ["position_error_m", "rotation_error_deg"]].to_numpy()).all()
    assert err["failed"].tolist() == [False, False, False, True, True]
    with pytest.raises(ValueError, match="rows"):
        ev.errors(p_hat[:2], q_hat, p, q)


# --- summary ---------------------------------------------------------------------------------------

POS = [0.005, 0.015, 0.04, 0.08, 0.5, np.inf]
ROT = [0.5, 1.5, 4.0, 4.9, 1.0, np.inf]


def test_summary_medians_and_thresholds_count_failures():
    s = ev.summary(errors_df(POS, ROT))
    assert s["median_position_m"] == pytest.approx(0.06)  # (0.04 + 0.08) / 2 of 6 frames
    assert s["median_rotation_deg"] == pytest.approx(2.75)  # (1.5 + 4.0) / 2
    assert s["within_10cm_5deg"] == pytest.approx(4 / 6)
    assert s["within_5cm_5deg"] == pytest.approx(3 / 6)
    assert s["within_2cm_2deg"] == pytest.approx(2 / 6)
    assert s["within_1cm_1deg"] == pytest.approx(1 / 6)
    assert s["n_frames"] == 6 and s["n_failed"] == 1
    # A NaN (or a `failed` flag) is the same failure, not a dropped frame.
    nan = ev.summary(errors_df(POS[:5] + [np.nan], ROT[:5] + [0.1]))
    flagged = errors_df(POS[:5] + [0.0], ROT[:5] + [0.0]).assign(failed=[False] * 5 + [True])
    pd.testing.assert_series_equal(nan, s)
    pd.testing.assert_series_equal(ev.summary(flagged), s)


def test_summary_edges():
    # Thresholds are inclusive; both errors must be within them.
    s = ev.summary(errors_df([0.05, 0.01, 0.001], [5.0, 1.0, 6.0]))
    assert s["within_5cm_5deg"] == pytest.approx(2 / 3)
    assert s["within_1cm_1deg"] == pytest.approx(1 / 3)
    # Mostly failures: the median is infinite.
    s = ev.summary(errors_df([0.1, np.inf, np.inf], [1.0, np.inf, np.inf]))
    assert np.isinf(s["median_position_m"]) and s["n_failed"] == 2
    assert np.isnan(ev.summary(errors_df([], []))["median_position_m"])


def test_summary_table():
    runs = {"posenet": errors_df(POS, ROT), "proposed": errors_df([0.01, 0.02], [1.0, 2.0])}
    table = ev.summary_table(runs)
    assert table.index.tolist() == ["posenet", "proposed"] and table.index.name == "method"
    assert table.loc["proposed", "median_position_m"] == pytest.approx(0.015)
    assert table.loc["proposed", "within_2cm_2deg"] == pytest.approx(1.0)
    assert table["n_frames"].tolist() == [6, 2] and table["n_frames"].dtype.kind == "i"


def test_cumulative_histogram():
    h = ev.cumulative_histogram(errors_df(POS, ROT), "rotation")
    np.testing.assert_array_equal(h["error"], [0.5, 1.0, 1.5, 4.0, 4.9, np.inf])
    np.testing.assert_allclose(h["fraction"], np.arange(1, 7) / 6)
    assert ev.cumulative_histogram(errors_df(POS, ROT))["error"].iloc[0] == 0.005
    with pytest.raises(ValueError, match="kind"):
        ev.cumulative_histogram(errors_df(POS, ROT), "yaw")


def test_plot_cumulative_errors():
    runs = {"posenet": errors_df(POS, ROT), "proposed": errors_df([0.01, 0.02, 0.2], [1, 2, 3])}
    ax = viz.plot_cumulative_errors(runs, kind="position")
    assert ax.get_xlabel() == "position error (m)" and ax.get_ylabel() == "fraction of frames"
    dotted = [ln for ln in ax.lines if ln.get_linestyle() == ":"]
    assert sorted(ln.get_xdata()[0] for ln in dotted) == pytest.approx([0.02, 0.06])
    assert ax.get_xlim()[1] == pytest.approx(0.5 * 1.05)
    curves = [ln for ln in ax.lines if ln.get_linestyle() != ":"]
    assert len(curves) == 2
    # The failing method's curve stays below 1 within the axis (1 of 6 frames failed).
    tops = sorted(max(y for x, y in zip(ln.get_xdata(), ln.get_ydata(), strict=True)
                      if x <= ax.get_xlim()[1]) for ln in curves)
    assert tops == pytest.approx([5 / 6, 1.0])
    _, ax2 = plt.subplots()
    assert viz.plot_cumulative_errors(runs, "rotation", ax=ax2) is ax2
    assert ax2.get_xlabel() == "rotation error (°)"
    plt.close("all")


# --- predict -----------------------------------------------------------------------------------------


class Identity(nn.Module):
    """Three regressors; the last reads the pose straight from x (N×7); dropout shows the mode."""

    def __init__(self):
        super().__init__()
        self.dropout = nn.Dropout(0.5)

    def forward(self, x):
        zeros_p, zeros_q = torch.zeros(len(x), 3), torch.zeros(len(x), 4)
        return [zeros_p, zeros_p, x[:, :3]], [zeros_q, zeros_q, self.dropout(x[:, 3:]) * 2.0]


def test_predict_table():
    p = torch.tensor([[0.0, 0, 0], [1, 1, 1], [2, 0, 0]])
    q = torch.tensor(np.array([quat_z(0.0), quat_z(90.0), quat_z(10.0)]), dtype=torch.float32)
    x = torch.cat([p + torch.tensor([0.1, 0, 0]), torch.tensor(np.array(
        [quat_z(3.0), quat_z(90.0), [np.nan] * 4]), dtype=torch.float32)], 1)
    model = Identity().train()
    out = ev.predict(model, FeatureSet(x, p, q), batch_size=2, images=["a", "b", "c"])
    assert model.training  # mode restored; predictions were made in eval mode (no dropout)
    assert out["frame"].tolist() == [0, 1, 2] and out["image"].tolist() == ["a", "b", "c"]
    np.testing.assert_allclose(out["position_error_m"][:2], [0.1, 0.1], atol=1e-6)
    np.testing.assert_allclose(out["rotation_error_deg"][:2], [3.0, 0.0], atol=1e-3)
    q_hat = out[["qw_hat", "qx_hat", "qy_hat", "qz_hat"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(q_hat[:2], axis=1), 1.0, atol=1e-6)  # normalised
    assert out["failed"].tolist() == [False, False, True] and np.isnan(q_hat[2]).all()
    np.testing.assert_allclose(out[["px", "py", "pz"]].to_numpy(), p.numpy())
    assert ev.summary(out)["n_failed"] == 1


# --- latency and memory ---------------------------------------------------------------------------


def test_latency():
    model = nn.Sequential(nn.Linear(8, 8), nn.Dropout(0.5)).train()
    out = ev.latency(model, (2, 8), n_warmup=1, n_runs=5)
    assert model.training
    assert out["batch_size"] == 2 and out["n_runs"] == 5 and out["device"] == "cpu"
    assert 0 < out["ms_per_frame_median"] <= out["ms_per_frame_p90"]
    assert out["frames_per_s"] == pytest.approx(1000 / out["ms_per_frame_median"])


_PEAK_SCRIPT = """
import json, torch
from torch import nn
from geoloss import evaluate as ev

class Big(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc = nn.Linear(8, 8)

    def forward(self, x):
        tmp = torch.ones(16 * 2**20)
        return self.fc(x) + tmp[:1]

big = ev.peak_memory(Big(), (1, 8), n_runs=2)
small = ev.peak_memory(nn.Linear(8, 8), (1, 8), n_runs=2)
print(json.dumps({"big": big, "small": small}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self")
def test_peak_memory_sees_the_temporary():
    """Measured in a fresh process, as the docstring advises: after the suite's other tests the
    pytest process may hold freed, still-resident heap that the 64 MiB temporary reuses, and then
    nothing new is touched (a CI run saw a 64 kB rise)."""
    import json
    import subprocess

    done = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-500:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    big, small = out["big"], out["small"]
    assert big["param_bytes"] == (64 + 8) * 4
    assert big["method"].startswith("VmHWM")
    assert 48 * 2**20 <= big["peak_bytes"] < 512 * 2**20
    assert big["peak_warm_bytes"] >= 48 * 2**20  # freed and newly touched again
    assert small["peak_bytes"] < 8 * 2**20
