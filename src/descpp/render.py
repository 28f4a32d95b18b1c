"""A ray-casting renderer of textured rectangles, shared by the stereo sequences (``slam.synth``)
and the multi-view depth scenes (``data.synth_megadepth``).

Every pixel's ray is intersected with every rectangle (closest hit wins) and the texture is sampled
bilinearly at the hit point, so images and depth are exact up to the texture interpolation.
Cameras: x right, y down, z forward.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Quad:
    origin: np.ndarray   # a corner (world)
    u: np.ndarray        # unit edge direction
    v: np.ndarray        # unit edge direction, orthogonal to u
    size: tuple          # (length along u, length along v) in metres
    texture: int         # index into the texture list; -1: low-texture surface



def render(quads, textures, K, size, c2w) -> tuple[np.ndarray, np.ndarray]:
    """Grey image (H, W) float32 in [0, 255] and depth (H, W) (z in camera, inf: no hit)."""
    import cv2

    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, c = c2w[:3, :3], c2w[:3, 3]
    rays = rays_c @ R.T
    best = np.full((h, w), np.inf)
    image = np.zeros((h, w), np.float32)
    for q in quads:
        n = np.cross(q.u, q.v)
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((q.origin - c) @ n) / denom
        hit = c + t[..., None] * rays
        a = (hit - q.origin) @ q.u
        b = (hit - q.origin) @ q.v
        eps = 1e-6  # adjacent quads share edges: no cracks from rounding along them
        ok = (t > 1e-3) & (t < best) & (a >= -eps) & (a <= q.size[0] + eps) & (b >= -eps) & (b <= q.size[1] + eps)
        if not ok.any():
            continue
        tex = textures[q.texture]
        ppm = tex.shape[1] / 4.0  # each texture tile spans 4 m
        mx = (a * ppm).astype(np.float32)
        my = (b * ppm).astype(np.float32)
        sampled = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        image[ok] = sampled[ok]
        best[ok] = t[ok]
    return image, best  # t along rays with unit camera z: t is the depth
