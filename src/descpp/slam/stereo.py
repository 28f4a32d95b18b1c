"""Stereo matching of a rectified pair, as ORB-SLAM2's ``Frame::ComputeStereoMatches``: along rows by
Hamming distance, then sub-pixel refinement of the disparity by SAD on a patch."""
from __future__ import annotations

import numpy as np

from ..matching import hamming_distances


def stereo_match(fl: dict, fr: dict, left: np.ndarray, right: np.ndarray, fx: float,
                 max_distance: float) -> np.ndarray:
    """Right-image x (N,) of every left keypoint, nan when unmatched.

    ``fl`` / ``fr``: ORB features of the left / right image (``keypoints`` (N, 2), packed
    ``descriptors``, ``scales``, ``octaves``); ``left`` / ``right``: the (H, W) uint8 images; ``fx``
    bounds the disparity (a point one baseline away); candidates must lie within two scales of the
    row, at most one octave apart, and closer than ``max_distance`` bits.
    """
    kl, kr = fl["keypoints"], fr["keypoints"]
    ur = np.full(len(kl), np.nan)
    if len(kl) == 0 or len(kr) == 0:
        return ur
    dist = hamming_distances(fl["descriptors"], fr["descriptors"]).astype(np.float64)
    band = 2.0 * fl["scales"][:, None]
    dx = kl[:, 0:1] - kr[None, :, 0]
    ok = (np.abs(kl[:, 1:2] - kr[None, :, 1]) <= band) & (dx >= 0) & (dx <= fx) & \
        (np.abs(fl["octaves"][:, None] - fr["octaves"][None]) <= 1)
    dist[~ok] = np.inf
    j = dist.argmin(1)
    best = dist[np.arange(len(kl)), j]
    for i in np.nonzero(best < max_distance)[0]:
        ur[i] = refine_disparity(left, right, kl[i], kr[j[i], 0])
    return ur


def refine_disparity(left: np.ndarray, right: np.ndarray, pl: np.ndarray, xr: float, w: int = 5,
                     search: int = 5) -> float:
    """Sub-pixel right x for left keypoint ``pl`` (2,) near ``xr``: the SAD minimum of a
    (2w+1)^2 patch over ±``search`` pixels and a parabola through it; nan near the border or
    when the minimum lies on the edge of the search."""
    x, y = int(round(pl[0])), int(round(pl[1]))
    xr0 = int(round(xr))
    h, wid = left.shape
    if y - w < 0 or y + w >= h or x - w < 0 or x + w >= wid or xr0 - w - search < 0 or xr0 + w + search >= wid:
        return np.nan
    patch = left[y - w:y + w + 1, x - w:x + w + 1].astype(np.float32)
    patch = patch - patch[w, w]
    sads = []
    for d in range(-search, search + 1):
        c = right[y - w:y + w + 1, xr0 + d - w:xr0 + d + w + 1].astype(np.float32)
        sads.append(np.abs(patch - (c - c[w, w])).sum())
    k = int(np.argmin(sads))
    if k == 0 or k == 2 * search:
        return np.nan
    s0, s1, s2 = sads[k - 1], sads[k], sads[k + 1]
    denom = 2 * (s0 + s2 - 2 * s1)
    delta = (s0 - s2) / denom if denom > 0 else 0.0
    if abs(delta) > 1:
        return np.nan
    return xr0 + (k - search) + delta
