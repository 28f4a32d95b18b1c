"""SIFT through pycolmap with the authors' options (first_octave 0, peak_threshold 0.01, L2)."""
from __future__ import annotations

import warnings

import numpy as np

from .image import to_gray

COLMAP_TO_OPENCV = -0.5  # COLMAP puts the top-left pixel centre at (0.5, 0.5)


def _sift_options(max_features: int):
    import pycolmap

    if hasattr(pycolmap, "FeatureExtractionOptions"):  # pycolmap >= 3.13 / 4.x
        opts = pycolmap.FeatureExtractionOptions()
        sift = opts.sift
    else:  # pycolmap 3.10 - 3.12
        opts = sift = pycolmap.SiftExtractionOptions()
    sift.first_octave = 0
    sift.peak_threshold = 0.01
    sift.max_num_features = max_features
    norm = getattr(pycolmap, "Normalization", None) or getattr(type(sift), "Normalization", None)
    if norm is not None and hasattr(norm, "L2"):
        sift.normalization = norm.L2
    return opts


class ColmapSIFT:
    """pycolmap SIFT on the CPU. Output keypoints are shifted to the OpenCV convention."""

    def __init__(self, max_features: int = 8192):
        try:
            import pycolmap
        except ImportError as exc:
            raise ImportError("the 'sift' extractor needs pycolmap: pip install 'descpp[sift]' "
                              "(or use 'sift-opencv')") from exc
        with warnings.catch_warnings():  # pycolmap 4 deprecates Sift but keeps it working
            warnings.simplefilter("ignore", DeprecationWarning)
            self.sift = pycolmap.Sift(options=_sift_options(max_features), device=pycolmap.Device.cpu)

    def __call__(self, image: np.ndarray) -> dict:
        gray = to_gray(image)
        kps, desc = self.sift.extract(gray.astype(np.float32) / 255.0)
        kps = np.asarray(kps, np.float32).reshape(-1, 4)
        desc = np.asarray(desc)
        if desc.dtype == np.uint8:  # some versions return COLMAP's uint8 quantisation
            desc = desc.astype(np.float32) / 512.0
        return {
            "keypoints": kps[:, :2] + np.float32(COLMAP_TO_OPENCV),
            "descriptors": desc.astype(np.float32).reshape(-1, 128),
            "image_size": np.array([gray.shape[1], gray.shape[0]], np.int64),
            "scales": kps[:, 2].copy(),
            "oris": kps[:, 3].copy(),
            "keypoint_scores": np.ones(len(kps), np.float32),
        }
