"""Small building blocks shared by the models: conv+BN+ReLU, MC dropout, state-dict reading."""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geoloss.errors import DataError

__all__ = ["BasicConv2d", "MCDropout", "mc_dropout", "read_state_dict"]


class BasicConv2d(nn.Module):
    """Conv (no bias) → BatchNorm (eps 1e-3) → ReLU: torchvision GoogLeNet's ``BasicConv2d``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 1,
                 stride: int = 1, padding: int = 0) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, stride, padding, bias=False)
        self.bn = nn.BatchNorm2d(out_channels, eps=1e-3)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.bn(self.conv(x)))


class MCDropout(nn.Dropout):
    """Dropout that stays on in eval mode while ``always_on`` is set (Monte-Carlo dropout)."""

    always_on: bool = False

    def forward(self, x: Tensor) -> Tensor:
        return F.dropout(x, self.p, training=self.training or self.always_on)


@contextmanager
def mc_dropout(module: nn.Module, enabled: bool = True) -> Iterator[nn.Module]:
    """Within the block, every :class:`MCDropout` under ``module`` samples even in eval mode."""
    layers = [m for m in module.modules() if isinstance(m, MCDropout)]
    previous = [m.always_on for m in layers]
    for m in layers:
        m.always_on = enabled
    try:
        yield module
    finally:
        for m, before in zip(layers, previous, strict=True):
            m.always_on = before


def read_state_dict(path: str | Path, what: str) -> dict[str, Tensor]:
    """A plain ``{name: tensor}`` state dict from ``path`` (``{"state_dict": ...}`` unwrapped).

    Raises :class:`~geoloss.errors.DataError` naming the file when it cannot be read.
    """
    path = Path(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as e:
        raise DataError(f"cannot read {what} weights: {str(e).splitlines()[0]}", path=path) from e
    if isinstance(data, dict) and isinstance(data.get("state_dict"), dict):
        data = data["state_dict"]
    if not isinstance(data, dict) or not all(isinstance(v, Tensor) for v in data.values()):
        raise DataError(f"not a state dict of tensors ({what} weights expected)", path=path)
    return data
