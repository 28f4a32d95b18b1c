"""The network averaged over rolls of the keypoint frame: unchanged by a camera roll of its step."""
from __future__ import annotations

import math

import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from .inputs import roll_geometry


class RollEnsemble(nn.Module):
    """``net``'s outputs averaged over ``k`` rolls of the keypoint frame: 0, 360/k, ... degrees about
    the image centre (:func:`descpp.inputs.roll_geometry`). A camera roll by a multiple of 360/k
    degrees permutes the k terms, so the output does not depend on it (up to the keypoints the
    extractor finds again); other rolls move it less than the single network. Binary presets
    return the mean of the tanh outputs (binarised by sign as before), float presets the mean
    renormalised. k times the network's cost.

    ``net`` is any ``net(descriptors, geometry, mask=None)``: (B?, N, D), (B?, N, G) -> (B?, N, D)
    (the network itself, a quantised or compiled copy).
    """

    def __init__(self, net, config: ModelConfig, k: int):
        super().__init__()
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.net, self.config, self.k = net, config, int(k)

    def forward(self, descriptors, geometry, mask=None):
        out = sum(self.net(descriptors, roll_geometry(geometry, self.config, 2 * math.pi * i / self.k), mask)
                  for i in range(self.k)) / self.k
        return out if self.config.binary else F.normalize(out, dim=-1)


def with_roll_ensemble(net, config: ModelConfig):
    """``net`` as its weights are meant to run: a :class:`RollEnsemble` of ``config.roll_ensemble``
    rolls when that is above 1, else ``net`` itself."""
    return RollEnsemble(net, config, config.roll_ensemble) if config.roll_ensemble > 1 else net
