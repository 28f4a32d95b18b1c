"""Extractor registry: name -> callable(image) -> features dict."""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..preset_map import EXTRACTOR_PRESET

Extractor = Callable[[np.ndarray], dict]


def get_extractor(name: str, **options) -> Extractor:
    """An extractor by name: ``orb`` (ORB-SLAM2), ``orb-opencv``, ``sift`` (pycolmap), ``sift-opencv``."""
    if name == "orb":
        from .orbslam import ORBSlamExtractor

        return ORBSlamExtractor(**options)
    if name == "orb-opencv":
        from .opencv import OpenCVORB

        return OpenCVORB(**options)
    if name == "sift":
        from .sift import ColmapSIFT

        return ColmapSIFT(**options)
    if name == "sift-opencv":
        from .opencv import OpenCVSIFT

        return OpenCVSIFT(**options)
    if name in ("superpoint", "alike"):
        if "features" in options and "root" in options:
            from .external import PrecomputedFeatures

            return PrecomputedFeatures(options["features"], options["root"])
        raise ValueError(f"{name} features cannot be computed here (no weights can be downloaded): "
                         "pass precomputed ones (--features FILE.h5|DIR, see descpp.features.external)")
    raise ValueError(f"unknown extractor {name!r}; choose from {sorted(EXTRACTORS)}")


EXTRACTORS = tuple(EXTRACTOR_PRESET)


def extract(image: np.ndarray, name: str = "orb", **options) -> dict:
    """Run extractor ``name`` on one image."""
    return get_extractor(name, **options)(image)
