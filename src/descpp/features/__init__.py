"""Feature extractors with one common output: the dict :class:`descpp.Enhancer` takes.

Every extractor returns ``keypoints`` (N, 2) float32 in the OpenCV pixel convention (centre of the
top-left pixel at (0, 0)), ``descriptors``, ``image_size`` (W, H), ``scales``, ``oris`` (radians),
``keypoint_scores`` and, for ORB, ``octaves``.
"""
from .registry import EXTRACTORS, extract, get_extractor
from .opencv import features_from_cv2, features_to_cv2

__all__ = ["EXTRACTORS", "extract", "features_from_cv2", "features_to_cv2", "get_extractor"]
