"""PoseNet (Kendall, Grimes & Cipolla 2015): GoogLeNet whose three classifiers are affine regressors.

The backbone is :class:`~geoloss.models.googlenet.GoogLeNet` (torchvision's architecture, whose
state dicts load); the regressors are :class:`~geoloss.models.regressor.PoseRegressor`'s heads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from geoloss.models.googlenet import load_googlenet_weights
from geoloss.models.regressor import PoseRegressor

__all__ = ["PoseNet"]


class PoseNet(PoseRegressor):
    """PoseNet: GoogLeNet + two auxiliary regressors (after 4a, 4d) + the final regressor.

    Auxiliary: 5×5/3 average pool → 1×1 conv 128 (+BN, ReLU) → FC 1024 (+ReLU) → dropout 0.7 →
    FC 3 and FC 4. Final: global pool → FC 2048 (+ReLU) → dropout 0.5 → FC 3 and FC 4.
    ``forward(x_N3HW) -> (p_hat, q_hat)``, lists of three N×3 and N×4 (the last is the final
    regressor's), in training and in eval mode. ``weights``: a torchvision GoogLeNet state dict
    to start from (:func:`load_googlenet_weights`); None = random init (none ship here).
    """

    def __init__(self, weights: str | Path | None = None, **kwargs: Any) -> None:
        super().__init__(backbone="googlenet", head=kwargs.pop("head", "posenet"),
                         pretrained=False, **kwargs)
        if weights is not None:
            load_googlenet_weights(self, weights)
