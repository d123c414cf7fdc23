"""GoogLeNet (Inception v1), written out so that a torchvision ``googlenet`` state dict loads.

The architecture is torchvision's (Inception v1 with BatchNorm, eps 1e-3); torchvision itself is
not needed (its wheel cannot be imported beside the CPU torch here). Module names follow
torchvision (``conv1``, ``inception4a.branch2.1.conv``, …), including its known quirk of a 3×3
(not 5×5) convolution in the "5×5" branch. :func:`load_googlenet_weights` loads its weights into
a :class:`GoogLeNet` or into a pose regressor built on one.

Input: N×3×H×W normalised as the loaded weights expect (torchvision's: ImageNet mean/std on
0..1 RGB; the thesis: PoseNet's dataset mean image subtracted). At 224×224 the auxiliary taps
(inception 4a, 4d) are 14×14 and the final map 7×7.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from geoloss.errors import DataError
from geoloss.models.layers import BasicConv2d, read_state_dict

__all__ = ["GoogLeNet", "Inception", "load_googlenet_weights"]


class Inception(nn.Module):
    """Four branches concatenated: 1×1 | 1×1→3×3 | 1×1→3×3 (torchvision's "5×5") | pool→1×1."""

    def __init__(self, in_channels: int, ch1x1: int, ch3x3red: int, ch3x3: int, ch5x5red: int,
                 ch5x5: int, pool_proj: int) -> None:
        super().__init__()
        self.branch1 = BasicConv2d(in_channels, ch1x1, 1)
        self.branch2 = nn.Sequential(BasicConv2d(in_channels, ch3x3red, 1),
                                     BasicConv2d(ch3x3red, ch3x3, 3, padding=1))
        # 3×3, not 5×5: torchvision's (documented) deviation, kept so its weights load.
        self.branch3 = nn.Sequential(BasicConv2d(in_channels, ch5x5red, 1),
                                     BasicConv2d(ch5x5red, ch5x5, 3, padding=1))
        self.branch4 = nn.Sequential(nn.MaxPool2d(3, stride=1, padding=1, ceil_mode=True),
                                     BasicConv2d(in_channels, pool_proj, 1))
        self.out_channels = ch1x1 + ch3x3 + ch5x5 + pool_proj

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat([self.branch1(x), self.branch2(x), self.branch3(x), self.branch4(x)], 1)


class GoogLeNet(nn.Module):
    """GoogLeNet's convolutional part (no classifiers): ``taps(x)`` → 4a, 4d maps and features.

    ``features(x_N3HW) -> features_NC`` (N×1024, global average pool of inception 5b).
    """

    TAP_CHANNELS: tuple[int, int] = (512, 528)
    FEATURE_DIM = 1024

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = BasicConv2d(3, 64, 7, stride=2, padding=3)
        self.maxpool1 = nn.MaxPool2d(3, stride=2, ceil_mode=True)
        self.conv2 = BasicConv2d(64, 64, 1)
        self.conv3 = BasicConv2d(64, 192, 3, padding=1)
        self.maxpool2 = nn.MaxPool2d(3, stride=2, ceil_mode=True)
        self.inception3a = Inception(192, 64, 96, 128, 16, 32, 32)
        self.inception3b = Inception(256, 128, 128, 192, 32, 96, 64)
        self.maxpool3 = nn.MaxPool2d(3, stride=2, ceil_mode=True)
        self.inception4a = Inception(480, 192, 96, 208, 16, 48, 64)
        self.inception4b = Inception(512, 160, 112, 224, 24, 64, 64)
        self.inception4c = Inception(512, 128, 128, 256, 24, 64, 64)
        self.inception4d = Inception(512, 112, 144, 288, 32, 64, 64)
        self.inception4e = Inception(528, 256, 160, 320, 32, 128, 128)
        self.maxpool4 = nn.MaxPool2d(2, stride=2, ceil_mode=True)
        self.inception5a = Inception(832, 256, 160, 320, 32, 128, 128)
        self.inception5b = Inception(832, 384, 192, 384, 48, 128, 128)

    def taps(self, x_N3HW: Tensor, pool: bool = True) -> tuple[Tensor, Tensor, Tensor]:
        """``(inception4a_N512HW, inception4d_N528HW, features_N1024)`` (``pool=False``: the
        inception-5b map, N×1024×7×7, for a spatial head)."""
        x = self.maxpool1(self.conv1(x_N3HW))
        x = self.maxpool2(self.conv3(self.conv2(x)))
        x = self.maxpool3(self.inception3b(self.inception3a(x)))
        tap1 = self.inception4a(x)
        tap2 = self.inception4d(self.inception4c(self.inception4b(tap1)))
        x = self.maxpool4(self.inception4e(tap2))
        x = self.inception5b(self.inception5a(x))
        return tap1, tap2, x.mean(dim=(2, 3)) if pool else x

    def features(self, x_N3HW: Tensor) -> Tensor:
        """Global-average-pooled inception-5b features, N×1024."""
        return self.taps(x_N3HW)[2]

    def forward(self, x_N3HW: Tensor) -> Tensor:
        return self.features(x_N3HW)


#: torchvision's classifier weights, which PoseNet replaces by regressors.
_CLASSIFIER_PREFIXES = ("fc.", "aux1.fc2.", "aux2.fc2.")


def _googlenet_key_map(model: nn.Module) -> tuple[dict[str, str], str]:
    """torchvision key → our key for the parts of ``model`` that torchvision's weights cover."""
    if isinstance(model, GoogLeNet):
        return {k: k for k in model.state_dict()}, ""
    if isinstance(getattr(model, "backbone", None), GoogLeNet):  # a PoseRegressor on a GoogLeNet
        keys = {k: f"backbone.{k}" for k in model.backbone.state_dict()}
        own = model.state_dict()
        for aux in ("aux1", "aux2"):
            # Their 1×1 conv 128 and FC 1024 are PoseNet's auxiliary regressors' first layers.
            for k in own:
                for part in ("conv.", "fc1."):
                    if k.startswith(f"heads.{aux}.{part}"):
                        keys[k.removeprefix("heads.")] = k
        return keys, "heads"
    raise TypeError(f"expected a GoogLeNet or a GoogLeNet PoseRegressor, got {type(model)}")


def load_googlenet_weights(model: nn.Module, path: str | Path) -> None:
    """Load a torchvision ``googlenet`` state dict into a :class:`GoogLeNet` or a PoseNet.

    torchvision's ``conv1…inception5b`` go to the backbone, ``aux1/aux2.conv`` and ``.fc1`` to
    the auxiliary regressors' 1×1 conv and FC 1024 (skipped for a bare GoogLeNet); the
    classifiers ``fc``, ``aux1.fc2``, ``aux2.fc2`` are ignored. Everything else is strict:
    a missing, unknown or mis-shaped key raises :class:`~geoloss.errors.DataError` (one line,
    naming the file) and nothing is loaded.
    """
    path = Path(path)
    source = read_state_dict(path, "torchvision GoogLeNet")
    key_map, aux_owner = _googlenet_key_map(model)
    own = model.state_dict()
    mapped: dict[str, Tensor] = {}
    unexpected, misshaped = [], []
    for key, value in source.items():
        if key.startswith(_CLASSIFIER_PREFIXES):
            continue
        if not aux_owner and key.startswith(("aux1.", "aux2.")):
            continue  # a bare backbone has no auxiliary heads to receive these
        target = key_map.get(key)
        if target is None:
            unexpected.append(key)
        elif own[target].shape != value.shape:
            misshaped.append(f"{key} {tuple(value.shape)} vs {tuple(own[target].shape)}")
        else:
            mapped[target] = value
    missing = sorted(k for k in key_map if k not in source)
    if unexpected or missing or misshaped:
        problems = [f"{len(v)} {name} ({', '.join(v[:2])}{', …' if len(v) > 2 else ''})"
                    for name, v in (("missing", missing), ("unexpected", unexpected),
                                    ("mis-shaped", misshaped)) if v]
        raise DataError("not a torchvision GoogLeNet state dict: " + "; ".join(problems),
                        path=path)
    model.load_state_dict(mapped, strict=False)
