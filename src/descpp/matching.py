"""Descriptor matchers: mutual nearest neighbours and the ratio test, float and packed binary.

All return kornia's convention: ``dists`` (M, 1) float32 and ``idxs`` (M, 2) int64 pairs
(index into the first set, index into the second).
"""
from __future__ import annotations

import numpy as np
import torch

_CHUNK = 4096


def output_change(base: np.ndarray, other: np.ndarray, binary: bool) -> float:
    """How far two network outputs (N, D) for the same keypoints differ: binary presets the fraction
    of output signs that differ, float presets (unit vectors) 1 - the mean cosine."""
    if binary:
        return float(((base > 0) != (other > 0)).mean())
    return float(1.0 - (base * other).sum(1).mean())


def hamming_distances(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """(N, B) x (M, B) packed uint8 -> (N, M) int32 Hamming distances (popcount on 64-bit words)."""
    _check_binary(d1, d2)
    if d1.shape[1] % 8:
        raise ValueError("full Hamming matrices need a width that is a multiple of 8 bytes")
    a = np.ascontiguousarray(d1).view(np.uint64)
    b = np.ascontiguousarray(d2).view(np.uint64)
    out = np.empty((len(a), len(b)), np.int32)
    for s in range(0, len(a), 256):
        out[s:s + 256] = np.bitwise_count(a[s:s + 256, None, :] ^ b[None]).sum(-1)
    return out


def _hamming_knn(d1: np.ndarray, d2: np.ndarray, k: int):
    """The ``k`` nearest rows of d2 for every row of d1 by Hamming distance (OpenCV's SIMD popcount)."""
    import cv2

    dist, idx = cv2.batchDistance(d1, d2, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=k)
    return idx.astype(np.int64), dist.astype(np.float32)


def _check_binary(d1, d2):
    for d in (d1, d2):
        if d.dtype != np.uint8 or d.ndim != 2:
            raise TypeError(f"binary descriptors must be (N, B) uint8, got {d.dtype} {d.shape}")
    if d1.shape[1] != d2.shape[1]:
        raise ValueError(f"descriptor widths differ: {d1.shape[1]} vs {d2.shape[1]} bytes")


def _two_nearest(d1: np.ndarray, d2: np.ndarray, binary: bool):
    """For every row of d1: indices and distances of its two nearest rows of d2."""
    n = len(d1)
    idx = np.zeros((n, 2), np.int64)
    dist = np.full((n, 2), np.inf, np.float32)
    if len(d2) == 0:
        return idx, dist
    k = min(2, len(d2))
    if binary:
        if n:
            idx[:, :k], dist[:, :k] = _hamming_knn(d1, d2, k)
        return idx, dist
    t2 = torch.from_numpy(np.ascontiguousarray(d2, np.float32))
    for s in range(0, n, _CHUNK):
        t1 = torch.from_numpy(np.ascontiguousarray(d1[s:s + _CHUNK], np.float32))
        sq = (t1 * t1).sum(1, keepdim=True) - 2 * t1 @ t2.T + (t2 * t2).sum(1)[None]
        dm = sq.clamp_min_(0).sqrt_().numpy()
        part = np.argpartition(dm, k - 1, axis=1)[:, :k]
        pd = np.take_along_axis(dm, part, 1)
        order = np.argsort(pd, axis=1, kind="stable")
        idx[s:s + _CHUNK, :k] = np.take_along_axis(part, order, 1)
        dist[s:s + _CHUNK, :k] = np.take_along_axis(pd, order, 1)
    return idx, dist


def match(d1, d2, binary: bool | None = None, mutual: bool = True,
          ratio: float | None = None, max_distance: float | None = None):
    """Match two descriptor sets.

    Args:
        d1, d2: (N, D) float (L2) or (N, B) packed uint8 (Hamming); numpy or torch.
        binary: force the metric; default by dtype (uint8 -> Hamming).
        mutual: keep only mutual nearest neighbours.
        ratio: Lowe's ratio test threshold (nearest / second nearest < ratio).
        max_distance: drop matches farther than this.
    Returns ``(dists (M, 1), idxs (M, 2))`` like kornia's ``match_mnn``; numpy unless given torch.
    """
    as_torch = isinstance(d1, torch.Tensor)
    a = d1.detach().cpu().numpy() if isinstance(d1, torch.Tensor) else np.asarray(d1)
    b = d2.detach().cpu().numpy() if isinstance(d2, torch.Tensor) else np.asarray(d2)
    binary = a.dtype == np.uint8 if binary is None else binary
    if binary:
        _check_binary(a, b)
    elif a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"descriptor shapes do not match: {a.shape} vs {b.shape}")
    fwd_idx, fwd_dist = _two_nearest(a, b, binary)
    keep = np.isfinite(fwd_dist[:, 0])
    if mutual and len(b):
        back_idx, _ = _two_nearest(b, a, binary)
        keep &= back_idx[fwd_idx[:, 0], 0] == np.arange(len(a))
    if ratio is not None:
        keep &= fwd_dist[:, 0] < ratio * fwd_dist[:, 1]
    if max_distance is not None:
        keep &= fwd_dist[:, 0] <= max_distance
    i = np.nonzero(keep)[0]
    idxs = np.stack([i, fwd_idx[i, 0]], axis=1).astype(np.int64).reshape(-1, 2)
    dists = fwd_dist[i, :1].astype(np.float32).reshape(-1, 1)
    if as_torch:
        return torch.from_numpy(dists), torch.from_numpy(idxs)
    return dists, idxs
