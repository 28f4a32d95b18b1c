"""Z-order (Morton) serialisation of keypoints.

Keypoints are quantised to ``floor(coord * scale)`` (clamped at 0), their bits interleaved with x in
the even and y in the odd positions (32 bits per axis -> a 64-bit key), and stably sorted by key.
"""
from __future__ import annotations

import numpy as np

_MASKS = ((16, 0x0000FFFF0000FFFF), (8, 0x00FF00FF00FF00FF), (4, 0x0F0F0F0F0F0F0F0F),
          (2, 0x3333333333333333), (1, 0x5555555555555555))


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Insert a zero bit above each of the 32 low bits of ``v`` (uint64)."""
    v = v & np.uint64(0xFFFFFFFF)
    for shift, mask in _MASKS:
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def morton_codes(xy: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Morton keys of (N, 2) pixel coordinates: (N,) uint64."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"expected (N, 2) coordinates, got shape {xy.shape}")
    if not np.isfinite(xy).all():
        raise ValueError("keypoint coordinates contain NaN or inf")
    q = np.clip(np.floor(xy * scale), 0, 2**32 - 1).astype(np.uint64)
    return _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1))


def zorder_permutation(xy: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Stable permutation ``perm`` such that ``xy[perm]`` is in Z-order: (N,) int64."""
    return np.argsort(morton_codes(xy, scale), kind="stable").astype(np.int64)


def inverse_permutation(perm: np.ndarray) -> np.ndarray:
    """``inv`` with ``sorted[inv] == original`` for ``sorted = original[perm]``."""
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm), dtype=perm.dtype)
    return inv
