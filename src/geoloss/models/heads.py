"""Pose regression heads, usable on a backbone's live output or on cached frozen features.

A backbone's output for the heads is a :class:`Taps`: two pooled intermediate maps for the
auxiliary regressors and the globally pooled final features. These three tensors are what a
trainer caches to train heads on a frozen backbone (no parameters before them).

Every head maps its input to ``(p_hat_N3, q_hat_N4)``: a position (metres) and a quaternion
``(w, x, y, z)``, not normalised (normalise at test time, :func:`normalize_quat`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geoloss.models.layers import BasicConv2d, MCDropout, mc_dropout

__all__ = [
    "AUX_POOLED_HW",
    "AuxPoseHead",
    "FinalPoseHead",
    "LSTMPoseHead",
    "MCPrediction",
    "PoseHeads",
    "SharedSpatialPoseHead",
    "SpatialPoseHead",
    "Taps",
    "mc_sample",
    "normalize_quat",
    "pool_tap",
    "summarize_samples",
]

#: Spatial size of the auxiliary heads' pooled input: 5×5/3 pooling of a 14×14 map (224 input).
AUX_POOLED_HW = (4, 4)


class Taps(NamedTuple):
    """What the heads read: ``aux1_NC44``, ``aux2_NC44`` (pooled maps), ``features_NC``."""

    aux1_NC44: Tensor
    aux2_NC44: Tensor
    features_NC: Tensor


def pool_tap(x_NCHW: Tensor) -> Tensor:
    """PoseNet's 5×5/3 average pool (14×14 → 4×4); other map sizes are resampled to 4×4.

    Resampling (adaptive average pooling) keeps the auxiliary FC's 2048 inputs, and so
    torchvision's ``aux*.fc1`` weights, valid for inputs other than 224×224.
    """
    if min(x_NCHW.shape[-2:]) >= 5:
        x_NCHW = F.avg_pool2d(x_NCHW, kernel_size=5, stride=3)
    if tuple(x_NCHW.shape[-2:]) != AUX_POOLED_HW:
        x_NCHW = F.adaptive_avg_pool2d(x_NCHW, AUX_POOLED_HW)
    return x_NCHW


def normalize_quat(q_N4: Tensor, eps: float = 1e-12) -> Tensor:
    """``q / ‖q‖`` per row (a zero row stays zero)."""
    return q_N4 / q_N4.norm(dim=-1, keepdim=True).clamp_min(eps)


class _Regressor(nn.Module):
    """The two affine regressors PoseNet puts in place of a classifier: FC 3 and FC 4."""

    def __init__(self, in_features: int) -> None:
        super().__init__()
        self.fc_xyz = nn.Linear(in_features, 3)
        self.fc_wpqr = nn.Linear(in_features, 4)

    def regress(self, x_NC: Tensor) -> tuple[Tensor, Tensor]:
        return self.fc_xyz(x_NC), self.fc_wpqr(x_NC)


class AuxPoseHead(_Regressor):
    """PoseNet's auxiliary regressor on a pooled map ``tap_NC44``.

    1×1 conv 128 (+BN, ReLU; torchvision's ``aux.conv``) → flatten 2048 → FC 1024 (+ReLU) →
    dropout 0.7 → FC 3, FC 4.
    """

    def __init__(self, in_channels: int, dropout: float = 0.7) -> None:
        super().__init__(1024)
        self.conv = BasicConv2d(in_channels, 128, 1)
        self.fc1 = nn.Linear(128 * AUX_POOLED_HW[0] * AUX_POOLED_HW[1], 1024)
        self.dropout = MCDropout(dropout)

    def forward(self, tap_NC44: Tensor) -> tuple[Tensor, Tensor]:
        x = torch.flatten(self.conv(tap_NC44), 1)
        return self.regress(self.dropout(F.relu(self.fc1(x))))


class FinalPoseHead(_Regressor):
    """PoseNet's final regressor on ``features_NC``: FC 2048 (+ReLU) → dropout 0.5 → FC 3, FC 4.

    ``feature_dropout`` > 0 adds a dropout on the features first (Bayesian PoseNet: "after the
    last inception module"). Both dropouts are :class:`MCDropout`, so :func:`mc_sample` can keep
    them on at test time.
    """

    def __init__(self, in_features: int, hidden: int = 2048, dropout: float = 0.5,
                 feature_dropout: float = 0.0) -> None:
        super().__init__(hidden)
        self.feature_dropout = MCDropout(feature_dropout)
        self.fc = nn.Linear(in_features, hidden)
        self.dropout = MCDropout(dropout)

    def forward(self, features_NC: Tensor) -> tuple[Tensor, Tensor]:
        x = F.relu(self.fc(self.feature_dropout(features_NC)))
        return self.regress(self.dropout(x))


class _MapBranch(nn.Module):
    """1×1 conv to ``reduced`` channels (+BN, ReLU) → flatten → dropout → FC ``hidden`` (+ReLU)
    → dropout: one branch of :class:`SpatialPoseHead`, the trunk of :class:`SharedSpatialPoseHead`."""

    def __init__(self, in_channels: int, map_hw: tuple[int, int], reduced: int, hidden: int,
                 dropout: float) -> None:
        super().__init__()
        self.reduce = BasicConv2d(in_channels, reduced, 1)
        self.input_dropout = MCDropout(dropout)
        self.fc = nn.Linear(reduced * map_hw[0] * map_hw[1], hidden)
        self.dropout = MCDropout(dropout)

    def forward(self, x_NCHW: Tensor) -> Tensor:
        x = torch.flatten(self.reduce(x_NCHW), 1)
        return self.dropout(F.relu(self.fc(self.input_dropout(x))))


class SpatialPoseHead(nn.Module):
    """A final regressor on the backbone's last feature *map* (not its pooled vector), with
    separate position and rotation branches.

    Each branch: 1×1 conv to ``reduced`` channels (+BN, ReLU) → flatten ``reduced·H·W`` →
    dropout → FC ``hidden`` (+ReLU) → dropout; then FC 3 on the position branch, FC 4 on the
    rotation branch. Why: global pooling throws away where in the image a feature is, which is
    most of what a camera pose is, and a frozen backbone cannot learn to keep it; and PoseNet's
    β (500 on the final head) makes the rotation term dominate the gradient of any layer the two
    outputs share, so a shared layer learns rotation and position starves (on the synthetic
    Chess, separate branches halved the median position error of ID 0 at the same budget,
    ``benchmarks/localise.py``). Input ``features_NCHW`` (any float dtype, e.g. a float16 cache;
    resampled to ``map_hw`` when a crop other than 224 gives another size).
    """

    #: the backbone output this head reads: the unpooled map
    spatial = True

    def __init__(self, in_channels: int, map_hw: tuple[int, int] = (7, 7), reduced: int = 32,
                 hidden: int = 512, dropout: float = 0.3) -> None:
        super().__init__()
        self.map_hw = tuple(map_hw)
        self.position = _MapBranch(in_channels, self.map_hw, reduced, hidden, dropout)
        self.rotation = _MapBranch(in_channels, self.map_hw, reduced, hidden, dropout)
        self.fc_xyz = nn.Linear(hidden, 3)
        self.fc_wpqr = nn.Linear(hidden, 4)

    def forward(self, features_NCHW: Tensor) -> tuple[Tensor, Tensor]:
        x = features_NCHW.to(self.fc_xyz.weight.dtype)
        if tuple(x.shape[-2:]) != self.map_hw:
            x = F.adaptive_avg_pool2d(x, self.map_hw)
        return self.fc_xyz(self.position(x)), self.fc_wpqr(self.rotation(x))


class SharedSpatialPoseHead(_Regressor):
    """A final regressor on the unpooled feature map whose position and rotation outputs read
    the same trained layers, as PoseNet's do: the regime in which the loss' weights act.

    1×1 conv to ``reduced`` channels (+BN, ReLU) → flatten ``reduced·H·W`` → dropout → ONE FC
    ``hidden`` (+ReLU) → dropout → FC 3 and FC 4 (one :class:`_MapBranch`, then PoseNet's two
    affine regressors). Why: in :class:`SpatialPoseHead` each loss term trains its own branch,
    and Adam's step is invariant to a constant rescaling of a parameter's gradient, so β (and a
    rotation factor) cannot change what is learned; here the shared layers' gradient is
    ω·∂‖p̂ − p‖/∂h + β·∂‖q̂ − q‖/∂h, whose direction depends on the ratio β/ω (with the plain, not
    squared, norms of the losses each output pulls the trunk with a force of about its weight,
    whatever its error), so β trades position against rotation. At the thesis' β₃ = 500 the
    rotation term dominates the trunk and position starves: on the synthetic Chess (chapter
    2.1's split, 600 iterations) ID 0's median position error is about 0.46 m at the thesis' β
    and 0.23 m at β × 0.003 (``benchmarks/localise.py --regimes shared --beta-scales 1 0.003``).

    Defaults: 32 reduced channels and a shared FC of ``hidden`` 1024 (PoseNet's is 2048), dropout
    0.3 as :class:`SpatialPoseHead`'s: 1.65 M parameters, a CPU step about as fast as
    :class:`SpatialPoseHead`'s (47 against 63 ms for a batch of 75 on one core). On chapter 2.1's
    Chess at β × 0.003, ID 0 reached 0.236 m / 11.0° (two seeds) against 0.234 m / 10.5° for 64
    channels and FC 1024 (45 s a run against 25 s) and 0.234 m / 10.6° for 64 and FC 2048.
    Input ``features_NCHW`` (any float dtype; resampled to ``map_hw`` when a crop other than 224
    gives another size).
    """

    #: the backbone output this head reads: the unpooled map
    spatial = True

    def __init__(self, in_channels: int, map_hw: tuple[int, int] = (7, 7), reduced: int = 32,
                 hidden: int = 1024, dropout: float = 0.3) -> None:
        super().__init__(hidden)
        self.map_hw = tuple(map_hw)
        self.trunk = _MapBranch(in_channels, self.map_hw, reduced, hidden, dropout)

    def forward(self, features_NCHW: Tensor) -> tuple[Tensor, Tensor]:
        x = features_NCHW.to(self.fc_xyz.weight.dtype)
        if tuple(x.shape[-2:]) != self.map_hw:
            x = F.adaptive_avg_pool2d(x, self.map_hw)
        return self.regress(self.trunk(x))


class LSTMPoseHead(_Regressor):
    """LSTM PoseNet (Walch et al. 2017) on ``features_NC``.

    FC 2048 (+ReLU) → reshape to a 32×64 grid → a bidirectional LSTM over the 32 rows (inputs of
    64) and one over the 64 columns (inputs of 32) → their four final hidden states concatenated
    (4·hidden_size) → dropout → FC 3, FC 4. ``hidden_size`` 128 as in the thesis' text (public
    re-implementations use 256).
    """

    def __init__(self, in_features: int, hidden_size: int = 128, fc_dim: int = 2048,
                 grid: tuple[int, int] = (32, 64), dropout: float = 0.5) -> None:
        rows, cols = grid
        if rows * cols != fc_dim:
            raise ValueError(f"grid {rows}×{cols} does not hold the {fc_dim} features")
        super().__init__(4 * hidden_size)
        self.grid = grid
        self.fc = nn.Linear(in_features, fc_dim)
        self.lstm_rows = nn.LSTM(cols, hidden_size, batch_first=True, bidirectional=True)
        self.lstm_cols = nn.LSTM(rows, hidden_size, batch_first=True, bidirectional=True)
        self.dropout = MCDropout(dropout)

    def forward(self, features_NC: Tensor) -> tuple[Tensor, Tensor]:
        grid_NRC = F.relu(self.fc(features_NC)).reshape(-1, *self.grid)
        _, (h_rows_2NH, _) = self.lstm_rows(grid_NRC)  # sequence: the rows, top to bottom
        _, (h_cols_2NH, _) = self.lstm_cols(grid_NRC.transpose(1, 2))  # the columns
        x = torch.cat([*h_rows_2NH, *h_cols_2NH], dim=1)
        return self.regress(self.dropout(x))


class PoseHeads(nn.Module):
    """The three regressors on a :class:`Taps`: ``aux1``, ``aux2`` and ``final``.

    ``forward(taps) -> (p_hat, q_hat)``: lists ``[aux1, aux2, final]`` of N×3 and N×4, in the
    order of the thesis' i = 1, 2, 3 (so :mod:`geoloss.losses` applies unchanged).
    """

    def __init__(self, tap_channels: tuple[int, int], feature_dim: int, final: nn.Module,
                 aux_dropout: float = 0.7) -> None:
        super().__init__()
        self.aux1 = AuxPoseHead(tap_channels[0], aux_dropout)
        self.aux2 = AuxPoseHead(tap_channels[1], aux_dropout)
        self.final = final
        self.feature_dim = feature_dim

    @property
    def spatial(self) -> bool:
        """Whether the final regressor reads the unpooled feature map (:class:`SpatialPoseHead`,
        :class:`SharedSpatialPoseHead`)."""
        return bool(getattr(self.final, "spatial", False))

    @torch.no_grad()
    def start_at(self, p_3: Tensor, q_4: Tensor) -> None:
        """Set every regressor's output bias to the pose (``p_3`` m, ``q_4`` unit): an untrained
        network then predicts about that pose (e.g. the mean training pose, where a network
        that learned nothing ends anyway) instead of the origin, so the first steps are spent
        on the image and not on travelling from (0, 0, 0) to the room."""
        for head in (self.aux1, self.aux2, self.final):
            head.fc_xyz.bias.copy_(p_3)
            head.fc_wpqr.bias.copy_(q_4)

    def forward(self, taps: Taps) -> tuple[list[Tensor], list[Tensor]]:
        outputs = [self.aux1(taps.aux1_NC44), self.aux2(taps.aux2_NC44),
                   self.final(taps.features_NC)]
        return [o[0] for o in outputs], [o[1] for o in outputs]


class MCPrediction(NamedTuple):
    """Monte-Carlo dropout estimate: mean pose, uncertainties and the samples.

    ``p_N3``: mean position; ``q_N4``: normalised mean of the unit samples, each sign-aligned to
    the first sample; ``p_uncertainty_N``: trace of the positions' sample covariance (m²);
    ``q_uncertainty_N``: trace of the aligned unit quaternions' sample covariance (unitless);
    ``p_samples_SN3``, ``q_samples_SN4`` (aligned, unit).
    """

    p_N3: Tensor
    q_N4: Tensor
    p_uncertainty_N: Tensor
    q_uncertainty_N: Tensor
    p_samples_SN3: Tensor
    q_samples_SN4: Tensor


def summarize_samples(p_samples_SN3: Tensor, q_samples_SN4: Tensor) -> MCPrediction:
    """Mean pose and covariance traces of S sampled poses per row (see :class:`MCPrediction`)."""
    q_SN4 = normalize_quat(q_samples_SN4)
    # q ≡ −q: flip each sample onto the first sample's hemisphere before averaging.
    sign_SN1 = torch.where((q_SN4 * q_SN4[:1]).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    q_SN4 = q_SN4 * sign_SN1
    return MCPrediction(
        p_N3=p_samples_SN3.mean(0),
        q_N4=normalize_quat(q_SN4.mean(0)),
        p_uncertainty_N=p_samples_SN3.var(0, unbiased=True).sum(-1),
        q_uncertainty_N=q_SN4.var(0, unbiased=True).sum(-1),
        p_samples_SN3=p_samples_SN3,
        q_samples_SN4=q_SN4,
    )


@torch.no_grad()
def mc_sample(head: nn.Module, x: Tensor, n_samples: int = 40) -> MCPrediction:
    """Run ``head`` ``n_samples`` times on ``x`` with its :class:`MCDropout` layers on.

    ``head`` maps ``x`` (N×…, e.g. cached ``features_NC``) to ``(p_hat_N3, q_hat_N4)``. The
    samples are drawn in one batch of S·N rows (seed with ``torch.manual_seed``). BatchNorm
    and other layers follow the module's mode (call ``eval()`` first).
    """
    if n_samples < 2:
        raise ValueError(f"need at least 2 samples for a covariance, got {n_samples}")
    n = x.shape[0]
    with mc_dropout(head):
        p_hat, q_hat = head(x.repeat(n_samples, *([1] * (x.ndim - 1))))
    return summarize_samples(p_hat.reshape(n_samples, n, 3), q_hat.reshape(n_samples, n, 4))
