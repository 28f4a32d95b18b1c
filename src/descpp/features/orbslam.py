"""ORB-SLAM2's ORB extractor (ORBextractor.cc) on OpenCV and numpy.

Per pyramid level (8 levels, factor 1.2, features in proportion to level area): FAST on a grid of
~30 px cells with threshold 20, falling back to 7 in cells where nothing fires; a quad-tree keeps
the strongest corner of each node so that corners spread over the image; orientation by the
intensity centroid over a radius-15 disc; rotated BRIEF on the 7x7 Gaussian-blurred level (the
256-pair pattern OpenCV and ORB-SLAM share, computed by OpenCV). Keypoint size is
31 * 1.2^level and octave the level, as ORB-SLAM sets them.
"""
from __future__ import annotations

import math

import numpy as np

from .image import to_gray
from .opencv import features_from_cv2

EDGE_THRESHOLD = 19
PATCH_SIZE = 31
HALF_PATCH = 15
CELL = 30


def features_per_level(n_features: int, n_levels: int, scale_factor: float) -> list[int]:
    """ORB-SLAM's split of ``n_features`` over the levels, proportional to level area."""
    factor = 1.0 / scale_factor
    per = n_features * (1 - factor) / (1 - factor ** n_levels)
    counts, total = [], 0
    for _ in range(n_levels - 1):
        counts.append(int(round(per)))
        total += counts[-1]
        per *= factor
    counts.append(max(n_features - total, 0))
    return counts


def _disc_offsets() -> tuple[np.ndarray, np.ndarray]:
    """Pixel offsets (du, dv) of ORB-SLAM's radius-15 orientation disc (its umax table)."""
    vmax = int(math.floor(HALF_PATCH * math.sqrt(2) / 2 + 1))
    vmin = int(math.ceil(HALF_PATCH * math.sqrt(2) / 2))
    umax = [0] * (HALF_PATCH + 1)
    for v in range(vmax + 1):
        umax[v] = int(round(math.sqrt(HALF_PATCH ** 2 - v * v)))
    v0 = 0
    for v in range(HALF_PATCH, vmin - 1, -1):
        while umax[v0] == umax[v0 + 1]:
            v0 += 1
        umax[v] = v0
        v0 += 1
    du, dv = [], []
    for v in range(-HALF_PATCH, HALF_PATCH + 1):
        for u in range(-umax[abs(v)], umax[abs(v)] + 1):
            du.append(u)
            dv.append(v)
    return np.array(du), np.array(dv)


_DU, _DV = _disc_offsets()


def ic_angles(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Intensity-centroid orientation (degrees in [0, 360)) of integer keypoints ``xy`` (N, 2)."""
    x = np.rint(xy[:, 0]).astype(np.int64)[:, None] + _DU[None]
    y = np.rint(xy[:, 1]).astype(np.int64)[:, None] + _DV[None]
    vals = image[y, x].astype(np.float64)
    m10 = (vals * _DU[None]).sum(1)
    m01 = (vals * _DV[None]).sum(1)
    return np.degrees(np.arctan2(m01, m10)) % 360.0


class _Node:
    __slots__ = ("x0", "x1", "y0", "y1", "idx")

    def __init__(self, x0, x1, y0, y1, idx):
        self.x0, self.x1, self.y0, self.y1, self.idx = x0, x1, y0, y1, idx

    def split(self, pts):
        cx, cy = 0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)
        p = pts[self.idx]
        right, below = p[:, 0] >= cx, p[:, 1] >= cy
        quads = [(self.x0, cx, self.y0, cy, ~right & ~below), (cx, self.x1, self.y0, cy, right & ~below),
                 (self.x0, cx, cy, self.y1, ~right & below), (cx, self.x1, cy, self.y1, right & below)]
        return [_Node(a, b, c, d, self.idx[m]) for a, b, c, d, m in quads if m.any()]


def distribute_quadtree(pts: np.ndarray, response: np.ndarray, bounds, n: int) -> np.ndarray:
    """ORB-SLAM's DistributeOctTree: indices of at most ~``n`` corners spread over ``bounds``.

    Nodes are split into four until there are at least ``n`` nodes (largest nodes first once the
    next round would overshoot) or no node holds more than one corner; each node keeps its
    strongest corner.
    """
    if len(pts) == 0 or n <= 0:
        return np.zeros(0, np.int64)
    x0, x1, y0, y1 = bounds
    n_ini = max(1, int(round((x1 - x0) / max(y1 - y0, 1e-9))))
    w = (x1 - x0) / n_ini
    nodes = []
    col = np.clip(((pts[:, 0] - x0) / w).astype(np.int64), 0, n_ini - 1)
    for i in range(n_ini):
        idx = np.nonzero(col == i)[0]
        if len(idx):
            nodes.append(_Node(x0 + i * w, x0 + (i + 1) * w, y0, y1, idx))
    while len(nodes) < n:
        splittable = [nd for nd in nodes if len(nd.idx) > 1]
        if not splittable:
            break
        done = [nd for nd in nodes if len(nd.idx) == 1]
        if len(nodes) + 3 * len(splittable) > n:
            # Final round: split the most populated nodes only, until the target is reached.
            splittable.sort(key=lambda nd: len(nd.idx), reverse=True)
            rest = list(nodes)
            for nd in splittable:
                rest.remove(nd)
                children = nd.split(pts)
                rest.extend(children)
                if len(rest) >= n:
                    break
            nodes = rest
            break
        nodes = done + [c for nd in splittable for c in nd.split(pts)]
    return np.array([nd.idx[np.argmax(response[nd.idx])] for nd in nodes], np.int64)


class ORBSlamExtractor:
    """ORB-SLAM2-style ORB: ``extractor(image) -> features dict`` (see the package docstring)."""

    def __init__(self, n_features: int = 1000, scale_factor: float = 1.2, n_levels: int = 8,
                 ini_th_fast: int = 20, min_th_fast: int = 7):
        import cv2

        self.n_features = n_features
        self.scale_factor = scale_factor
        self.n_levels = n_levels
        self.scales = [scale_factor ** i for i in range(n_levels)]
        self.per_level = features_per_level(n_features, n_levels, scale_factor)
        self.fast_hi = cv2.FastFeatureDetector_create(ini_th_fast, True)
        self.fast_lo = cv2.FastFeatureDetector_create(min_th_fast, True)
        self.orb = cv2.ORB_create(nfeatures=max(n_features, 1), scaleFactor=scale_factor,
                                  nlevels=n_levels, edgeThreshold=EDGE_THRESHOLD,
                                  patchSize=PATCH_SIZE)

    def pyramid(self, gray: np.ndarray) -> list[np.ndarray]:
        import cv2

        h, w = gray.shape
        levels = [gray]
        for s in self.scales[1:]:
            size = (int(round(w / s)), int(round(h / s)))
            levels.append(cv2.resize(levels[-1], size, interpolation=cv2.INTER_LINEAR))
        return levels

    def _level_corners(self, img: np.ndarray, n_target: int):
        """FAST on the cell grid, quad-tree distribution: (K, 2) level pixels, (K,) responses.

        ORB-SLAM runs FAST per cell (threshold 20, else 7). Running both thresholds once over the
        detection area and choosing per cell gives the same corners without per-cell calls (and
        without the duplicates ORB-SLAM's overlapping cell windows can produce).
        """
        min_x = min_y = EDGE_THRESHOLD - 3
        max_x, max_y = img.shape[1] - EDGE_THRESHOLD + 3, img.shape[0] - EDGE_THRESHOLD + 3
        width, height = max_x - min_x, max_y - min_y
        if width <= 6 or height <= 6 or n_target <= 0:
            return np.zeros((0, 2)), np.zeros(0)
        n_cols, n_rows = max(1, width // CELL), max(1, height // CELL)
        w_cell, h_cell = int(math.ceil(width / n_cols)), int(math.ceil(height / n_rows))
        area = img[min_y:max_y, min_x:max_x]
        found = []
        for det in (self.fast_hi, self.fast_lo):
            kps = det.detect(area)
            pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
            resp = np.array([k.response for k in kps], np.float64)
            cell = (np.minimum(pts[:, 1] // h_cell, n_rows - 1) * n_cols
                    + np.minimum(pts[:, 0] // w_cell, n_cols - 1)).astype(np.int64)
            found.append((pts, resp, cell))
        (p_hi, r_hi, c_hi), (p_lo, r_lo, c_lo) = found
        has_hi = np.zeros(n_rows * n_cols, bool)
        has_hi[c_hi] = True
        use_lo = ~has_hi[c_lo]
        pts = np.concatenate([p_hi, p_lo[use_lo]])
        resp = np.concatenate([r_hi, r_lo[use_lo]])
        if len(pts) == 0:
            return np.zeros((0, 2)), np.zeros(0)
        keep = distribute_quadtree(pts, resp, (0, width, 0, height), n_target)
        return pts[keep] + (min_x, min_y), resp[keep]

    def __call__(self, image: np.ndarray) -> dict:
        import cv2

        gray = to_gray(image)
        kps = []
        for level, (img, n_target) in enumerate(zip(self.pyramid(gray), self.per_level)):
            pts, resp = self._level_corners(img, n_target)
            if len(pts) == 0:
                continue
            angles = ic_angles(img, pts)
            s = self.scales[level]
            for (x, y), a, r in zip(pts, angles, resp):
                kps.append(cv2.KeyPoint(float(x * s), float(y * s), PATCH_SIZE * s, float(a),
                                        float(r), level, len(kps)))
        size = (gray.shape[1], gray.shape[0])
        if not kps:
            return features_from_cv2([], None, size, "orb")
        # OpenCV computes rotated BRIEF from the provided keypoints on its own pyramid of the
        # same geometry; it may drop points too close to the border, so rows are matched back.
        out_kps, desc = self.orb.compute(gray, kps)
        order = np.argsort([k.class_id for k in out_kps], kind="stable")
        kept = [kps[out_kps[i].class_id] for i in order]
        return features_from_cv2(kept, desc[order], size, "orb")
