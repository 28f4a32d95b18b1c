"""Plain OpenCV extractors and ``cv2.KeyPoint`` interop."""
from __future__ import annotations

import math

import numpy as np

from .image import to_gray

ORB_PATCH = 31.0  # cv2.KeyPoint.size of an ORB keypoint at octave 0


def features_from_cv2(keypoints, descriptors, image_size, preset: str = "orb") -> dict:
    """Features dict from a ``cv2.KeyPoint`` list and its descriptor matrix.

    ``scales`` is ``size / 31`` for ORB (the octave's scale factor) and ``size / 2`` for SIFT
    (OpenCV's SIFT size is twice the keypoint's sigma, pycolmap's scale); ``oris`` is in radians.
    """
    n = len(keypoints)
    div = ORB_PATCH if preset == "orb" else 2.0
    dtype = np.uint8 if preset == "orb" else np.float32
    width = 32 if preset == "orb" else 128
    desc = np.zeros((0, width), dtype) if descriptors is None else np.asarray(descriptors)
    if desc.shape[0] != n:
        raise ValueError(f"{n} keypoints but {desc.shape[0]} descriptors")
    return {
        "keypoints": np.array([k.pt for k in keypoints], np.float32).reshape(n, 2),
        "descriptors": desc,
        "image_size": np.array(image_size, np.int64),
        "scales": np.array([k.size / div for k in keypoints], np.float32),
        "oris": np.array([math.radians(k.angle) for k in keypoints], np.float32),
        "keypoint_scores": np.array([k.response for k in keypoints], np.float32),
        "octaves": np.array([k.octave for k in keypoints], np.int32),
    }


def features_to_cv2(features: dict, preset: str = "orb"):
    """``(list[cv2.KeyPoint], descriptors)`` from a features dict (inverse of features_from_cv2)."""
    import cv2

    div = ORB_PATCH if preset == "orb" else 2.0
    n = len(features["keypoints"])
    octaves = features.get("octaves", np.zeros(n, np.int32))
    scores = features.get("keypoint_scores", np.zeros(n, np.float32))
    kps = [cv2.KeyPoint(float(x), float(y), float(s * div), float(math.degrees(o) % 360.0),
                        float(r), int(oc))
           for (x, y), s, o, r, oc in zip(features["keypoints"], features["scales"],
                                          features["oris"], scores, octaves)]
    return kps, np.asarray(features["descriptors"])


class OpenCVORB:
    """``cv2.ORB_create`` with ORB-SLAM's pyramid (8 levels, factor 1.2)."""

    def __init__(self, n_features: int = 1000, scale_factor: float = 1.2, n_levels: int = 8):
        import cv2

        self.orb = cv2.ORB_create(nfeatures=n_features, scaleFactor=scale_factor, nlevels=n_levels)

    def __call__(self, image: np.ndarray) -> dict:
        gray = to_gray(image)
        kps, desc = self.orb.detectAndCompute(gray, None)
        return features_from_cv2(kps, desc, (gray.shape[1], gray.shape[0]), "orb")


class OpenCVSIFT:
    """``cv2.SIFT_create``; descriptors L2-normalised like pycolmap's."""

    def __init__(self, n_features: int = 8192):
        import cv2

        self.sift = cv2.SIFT_create(nfeatures=n_features)

    def __call__(self, image: np.ndarray) -> dict:
        gray = to_gray(image)
        kps, desc = self.sift.detectAndCompute(gray, None)
        desc = np.zeros((0, 128), np.float32) if desc is None else desc.astype(np.float32)
        desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        feats = features_from_cv2(kps, desc, (gray.shape[1], gray.shape[0]), "sift")
        feats["octaves"] = feats["octaves"] & 0xFF
        return feats
