"""The thesis' baselines besides PoseNet: Bayesian PoseNet and LSTM PoseNet.

Both are :class:`~geoloss.models.regressor.PoseRegressor` presets on either backbone
(GoogLeNet by default, as in the papers), with PoseNet's two auxiliary regressors kept so the
same losses apply.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import Tensor

from geoloss.models.googlenet import load_googlenet_weights
from geoloss.models.heads import MCPrediction
from geoloss.models.regressor import PoseRegressor

__all__ = ["MC_SAMPLES", "BayesianPoseNet", "LSTMPoseNet"]

#: Kendall & Cipolla (ICRA 2016) average 40 dropout samples.
MC_SAMPLES = 40


def _googlenet_weights(model: PoseRegressor, weights: str | Path | None) -> None:
    if weights is not None:
        load_googlenet_weights(model, weights)


class BayesianPoseNet(PoseRegressor):
    """Bayesian PoseNet: dropout p = 0.5 on the pooled final features ("after the last inception
    module") and after FC 2048, kept on at test time.

    :meth:`sample` (40 samples by default) returns the mean pose (quaternion: normalised mean of
    the samples sign-aligned to the first) and the traces of the sample covariances of position
    (m²) and of the unit quaternion. ``weights``: a torchvision GoogLeNet state dict (googlenet
    backbone only).
    """

    def __init__(self, backbone: str = "googlenet", weights: str | Path | None = None,
                 dropout: float = 0.5, **kwargs: Any) -> None:
        pretrained = kwargs.pop("pretrained", False if backbone == "googlenet" else None)
        super().__init__(backbone, "bayesian", pretrained=pretrained, dropout=dropout, **kwargs)
        _googlenet_weights(self, weights)

    def sample(self, x_N3HW: Tensor, n_samples: int = MC_SAMPLES) -> MCPrediction:
        """MC-dropout estimate from ``n_samples`` passes of the final head."""
        return super().sample(x_N3HW, n_samples)


class LSTMPoseNet(PoseRegressor):
    """LSTM PoseNet (Walch et al. 2017): the final regressor reads the FC-2048 feature through
    row- and column-wise bidirectional LSTMs (:class:`~geoloss.models.heads.LSTMPoseHead`,
    ``lstm_hidden`` 128 by default as in the thesis).
    """

    def __init__(self, backbone: str = "googlenet", weights: str | Path | None = None,
                 lstm_hidden: int = 128, **kwargs: Any) -> None:
        pretrained = kwargs.pop("pretrained", False if backbone == "googlenet" else None)
        super().__init__(backbone, "lstm", pretrained=pretrained, lstm_hidden=lstm_hidden,
                         **kwargs)
        _googlenet_weights(self, weights)
