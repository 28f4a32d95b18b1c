"""Random homographies and photometric changes, shared by training pairs and synthetic HPatches."""
from __future__ import annotations

import math

import numpy as np


def random_homography(rng: np.random.Generator, width: int, height: int, strength: float = 1.0,
                      max_rotation_deg: float = 30.0, scale_range=(0.7, 1.4),
                      max_perspective: float = 0.25) -> np.ndarray:
    """A 3x3 homography about the image centre: scale, rotation and perspective corner shifts.

    ``strength`` in [0, 1] scales every component; 1 is about HPatches' strongest viewpoint change.
    """
    cx, cy = width / 2.0, height / 2.0
    angle = math.radians(rng.uniform(-1, 1) * max_rotation_deg * strength)
    lo, hi = scale_range
    scale = math.exp(rng.uniform(math.log(lo), math.log(hi)) * strength)
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64)
    shift = rng.uniform(-1, 1, (4, 2)) * max_perspective * strength * np.array([width, height])
    import cv2

    persp = cv2.getPerspectiveTransform(corners.astype(np.float32), (corners + shift).astype(np.float32))
    c, s = math.cos(angle) * scale, math.sin(angle) * scale
    rot = np.array([[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy], [0, 0, 1]])
    H = rot @ persp
    return H / H[2, 2]


def warp_points(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply homography ``H`` to (N, 2) points."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    p = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ np.asarray(H, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[:, :2] / p[:, 2:3]


def warp_image(image: np.ndarray, H: np.ndarray, size=None) -> np.ndarray:
    """``image`` seen through ``H`` (output pixel x = H applied to input pixel), zero outside."""
    import cv2

    h, w = image.shape[:2]
    size = (w, h) if size is None else tuple(int(v) for v in size)
    return cv2.warpPerspective(image, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def photometric(image: np.ndarray, rng: np.random.Generator, strength: float = 1.0,
                motion_blur: bool = False) -> np.ndarray:
    """Gamma, contrast/brightness, colour cast, smooth shadows, blur, noise on a uint8 image.

    ``strength`` in [0, 1]; 1 is about HPatches' strongest illumination change (day to dusk,
    strong cast shadows).
    """
    import cv2

    img = image.astype(np.float32) / 255.0
    h, w = img.shape[:2]
    if img.ndim == 3:
        cast = np.exp(rng.uniform(-0.35, 0.35, 3) * strength).astype(np.float32)
        img = img * cast
    gamma = math.exp(rng.uniform(-0.9, 0.9) * strength)
    img = np.clip(img, 0, 1) ** gamma
    contrast = math.exp(rng.uniform(-0.6, 0.4) * strength)
    img = (img - 0.5) * contrast + 0.5 + rng.uniform(-0.2, 0.2) * strength
    # Non-uniform illumination: a smooth random field plus an occasional hard-edged shadow.
    field = rng.standard_normal((4, 4)).astype(np.float32)
    field = cv2.resize(field, (w, h), interpolation=cv2.INTER_CUBIC)
    illum = np.exp(0.5 * strength * field)
    if rng.random() < 0.5 * strength:
        yy, xx = np.mgrid[0:h, 0:w]
        a, b = rng.uniform(-1, 1, 2)
        edge = (a * (xx - w * rng.random()) + b * (yy - h * rng.random())) > 0
        illum = illum * np.where(edge, rng.uniform(0.3, 0.7), 1.0).astype(np.float32)
    img = img * (illum[..., None] if img.ndim == 3 else illum)
    sigma = rng.uniform(0, 1.5) * strength
    if sigma > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if motion_blur and rng.random() < 0.5:
        k = int(rng.integers(3, 10))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2] = 1.0 / k
        rot = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), rng.uniform(0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (k, k))
        img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))
    img = img + rng.standard_normal(img.shape).astype(np.float32) * rng.uniform(0, 0.03) * strength
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
