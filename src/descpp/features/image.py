"""Image conversion shared by the extractors: every one of them reads a grey uint8 image."""
from __future__ import annotations

import numpy as np


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 1), (H, W, 3) RGB or (H, W, 4) RGBA image, uint8 or float in [0, 1] -> (H, W) uint8.

    Raises ValueError for any other shape and for an empty image (a 0-pixel side), which OpenCV's
    extractors would otherwise meet with an assertion deep inside.
    """
    import cv2

    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4))):
        raise ValueError(f"expected a (H, W), (H, W, 3) or (H, W, 4) image, got shape {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"empty image (shape {image.shape}): there is nothing to extract features from")
    if image.ndim == 3:
        image = cv2.cvtColor(to_uint8(image[..., :3]), cv2.COLOR_RGB2GRAY)
    return to_uint8(image)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Floats are read as [0, 1] and scaled to [0, 255]; integers are clipped to [0, 255]."""
    if image.dtype == np.uint8:
        return image
    if np.issubdtype(image.dtype, np.floating):
        return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    return np.clip(image, 0, 255).astype(np.uint8)
