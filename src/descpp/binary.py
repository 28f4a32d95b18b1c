"""Packed binary descriptors (OpenCV layout) <-> ±1 vectors.

OpenCV packs bit i of a descriptor into byte i // 8 at position i % 8 (least significant first),
so bits unpack with ``bitorder="little"``. Bit 1 maps to +1, bit 0 to -1; values >= 0 pack to 1.
"""
from __future__ import annotations

import numpy as np


def unpack_bits(packed: np.ndarray) -> np.ndarray:
    """(N, B) uint8 -> (N, 8B) float32 in {-1, +1}."""
    if packed.dtype != np.uint8:
        raise TypeError(f"packed binary descriptors must be uint8, got {packed.dtype}")
    bits = np.unpackbits(packed, axis=1, bitorder="little")
    return bits.astype(np.float32) * 2.0 - 1.0


def pack_bits(values: np.ndarray) -> np.ndarray:
    """(N, 8B) real values -> (N, B) uint8, bit = value >= 0."""
    if values.shape[-1] % 8:
        raise ValueError(f"binary width must be a multiple of 8, got {values.shape[-1]}")
    return np.packbits(np.asarray(values) >= 0, axis=1, bitorder="little")
