"""Extractor registry: name -> callable(image) -> features dict."""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..preset_map import EXTRACTOR_PRESET

Extractor = Callable[[np.ndarray], dict]


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) image, uint8 or float in [0, 1] -> (H, W) uint8."""
    import cv2

    image = np.asarray(image)
    if image.ndim == 3:
        if image.shape[2] == 4:
            image = image[..., :3]
        if image.dtype != np.uint8:
            image = to_uint8(image)
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.ndim != 2:
        raise ValueError(f"expected a (H, W) or (H, W, 3) image, got shape {image.shape}")
    return to_uint8(image) if image.dtype != np.uint8 else image


def to_uint8(image: np.ndarray) -> np.ndarray:
    if np.issubdtype(image.dtype, np.floating):
        return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    return np.clip(image, 0, 255).astype(np.uint8)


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
