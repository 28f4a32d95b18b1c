"""Training pairs from two sources at once: each pair is drawn from the second with a given share.

Homography pairs of photos teach what a plane under a new camera and light looks like; depth pairs
(:mod:`descpp.data.synth_megadepth`, MegaDepth) add parallax and occlusion. :class:`MixedPairs`
keeps the first source's indexing (its pairs per epoch) and, pair by pair, hands a seeded share of
the indices to the second.
"""
from __future__ import annotations

import numpy as np


class MixedPairs:
    """``main`` and ``other`` (datasets with ``get(index, epoch_key)``), ``share`` of the pairs from ``other``.

    Whether pair ``index`` of an epoch comes from ``other`` is drawn from ``(seed, epoch_key, index)``,
    so a resumed run sees the same pairs. A source with a finite list of pairs per epoch (a
    ``pairs(epoch_key)`` method, as :class:`~descpp.data.megadepth.MegaDepthPairs` has) is indexed
    modulo its length; homography pairs exist for every index.
    """

    def __init__(self, main, other, share: float, seed: int = 42):
        if not 0.0 < float(share) < 1.0:
            raise ValueError(f"the second source's share of the pairs must be in (0, 1), got {share}")
        self.main, self.other, self.share, self.seed = main, other, float(share), seed

    def source_of(self, index: int, epoch_key: int = 0) -> int:
        """0 if pair ``index`` of epoch ``epoch_key`` comes from ``main``, 1 if from ``other``."""
        return int(np.random.default_rng([self.seed, epoch_key, index, 3]).random() < self.share)

    def get(self, index: int, epoch_key: int = 0, refresh: bool = False):
        if not self.source_of(index, epoch_key):
            return self.main.get(index, epoch_key=epoch_key, refresh=refresh)
        pairs = getattr(self.other, "pairs", None)
        k = index % len(pairs(epoch_key)) if pairs is not None else index
        return self.other.get(k, epoch_key=epoch_key, refresh=refresh)
