"""Self-supervised training pairs from any folder of photos.

Pair ``i`` of a dataset is fully determined by ``(seed, epoch_key, i)``: a random crop of one image,
a random homography ``H`` (view A -> view B), independent photometric changes on both views and
keypoints extracted on both. Features are cached on disk per pair, so epochs that reuse the same
views (the default) do not extract again.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..features import get_extractor
from .augment import (in_front, photometric, random_homography, random_orbit_homography, random_zoom_homography,
                      warp_image, warp_points)
from .images import list_images, read_image


@dataclass(frozen=True)
class PairOptions:
    crop: int = 512
    max_keypoints: int = 2048
    extractor: str = "orb"
    homography_strength: float = 1.0
    photometric_strength: float = 1.0
    motion_blur: bool = False
    identity_fraction: float = 0.0  # pairs with no geometric change (HPatches' illumination half)
    warp: str = "corners"           # "corners": random_homography (roll ±30, zoom 0.7-1.4, corner shifts);
                                    # "orbit": random_orbit_homography with the three ranges below
    max_rotation_deg: float = 180.0
    max_zoom: float = 2.0
    max_tilt_deg: float = 70.0
    clean_reference: bool = False   # view A without photometric change (only view B changes)
    orbit_fraction: float | None = None  # share of the warped pairs drawn by the orbit, the rest by the
                                         # corners (None: all by ``warp``)
    zoom_fraction: float = 0.0      # share of the warped pairs drawn as strong zooms (random_zoom_homography)
                                    # before the rest is split by ``warp`` / ``orbit_fraction``

    def __post_init__(self):
        if self.warp not in ("corners", "orbit"):
            raise ValueError(f"warp must be 'corners' or 'orbit', got {self.warp!r}")
        if self.orbit_fraction is not None and not 0.0 <= float(self.orbit_fraction) <= 1.0:
            raise ValueError(f"orbit_fraction must be in [0, 1] (or unset), got {self.orbit_fraction}")
        if not 0.0 <= float(self.zoom_fraction) <= 1.0:
            raise ValueError(f"zoom_fraction must be in [0, 1], got {self.zoom_fraction}")

    def draws_orbit(self, rng: np.random.Generator) -> bool:
        """Whether the next warped pair is an orbit warp (draws from ``rng`` only for a mix)."""
        if self.orbit_fraction is None:
            return self.warp == "orbit"
        return bool(rng.random() < self.orbit_fraction)


@dataclass
class Pair:
    """Two views with features and the exact ground truth: ``xy_B = H(xy_A)``."""

    feats_a: dict
    feats_b: dict
    H: np.ndarray

    def warp_ab(self) -> tuple[np.ndarray, np.ndarray]:
        """View A's keypoints in view B and whether they land inside B's image: (N, 2), (N,)."""
        return _warp_valid(self.H, self.feats_a["keypoints"], self.feats_b["image_size"])

    def warp_ba(self) -> tuple[np.ndarray, np.ndarray]:
        return _warp_valid(np.linalg.inv(self.H), self.feats_b["keypoints"], self.feats_a["image_size"])


def _warp_valid(H, xy, size):
    w = warp_points(H, xy)
    ok = in_front(H, xy) & np.isfinite(w).all(1) & (w[:, 0] >= 0) & (w[:, 1] >= 0) & \
        (w[:, 0] <= size[0] - 1) & (w[:, 1] <= size[1] - 1)
    return np.nan_to_num(w, nan=-1e6, posinf=-1e6, neginf=-1e6).astype(np.float32), ok


def _random_crop(img: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if min(h, w) < size:  # upscale small images so that a full crop fits
        f = size / min(h, w)
        img = cv2.resize(img, (int(np.ceil(w * f)), int(np.ceil(h * f))), interpolation=cv2.INTER_LINEAR)
        h, w = img.shape[:2]
    y, x = int(rng.integers(0, h - size + 1)), int(rng.integers(0, w - size + 1))
    return img[y:y + size, x:x + size]


def _cap(feats: dict, k: int) -> dict:
    """Keep the ``k`` strongest keypoints (all columns)."""
    n = len(feats["keypoints"])
    if n <= k:
        return feats
    keep = np.sort(np.argsort(-feats["keypoint_scores"], kind="stable")[:k])
    return {key: (v[keep] if isinstance(v, np.ndarray) and v.ndim and len(v) == n and key != "image_size"
                  else v) for key, v in feats.items()}


def parse_folders(spec: str | Path) -> list[tuple[Path, float]]:
    """``"DIR"`` or ``"DIR@W,DIR@W,..."`` -> ``[(folder, share of pairs)]``, shares summing to 1.

    A folder without ``@W`` gets weight 1; e.g. ``art,photos@0.5`` draws a third of the pairs'
    images from ``photos``.
    """
    parts = []
    for item in str(spec).split(","):
        where, at, weight = item.strip().rpartition("@") if "@" in item else ("", "", "")
        folder, w = (where, weight) if at else (item.strip(), "1")
        try:
            w = float(w)
        except ValueError:
            raise ValueError(f"bad folder weight in {item!r}: expected DIR@NUMBER") from None
        if not w > 0:
            raise ValueError(f"folder weight must be > 0, got {item!r}")
        parts.append((Path(folder), w))
    total = sum(w for _, w in parts)
    return [(f, w / total) for f, w in parts]


class HomographyPairs:
    """Indexable dataset of :class:`Pair` from image folders (see :func:`parse_folders`)."""

    def __init__(self, folder: str | Path, options: PairOptions = PairOptions(), seed: int = 42,
                 cache_dir: str | Path | None = None):
        folders = parse_folders(folder)
        self.groups = [list_images(f) for f, _ in folders]
        self.shares = np.array([w for _, w in folders])
        self.paths = [p for g in self.groups for p in g]
        self.options = options
        self.seed = seed
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self._images: dict[int, np.ndarray] = {}
        self._extractor = None

    def _image(self, k: int) -> np.ndarray:
        if k not in self._images:
            self._images[k] = read_image(self.paths[k])
        return self._images[k]

    def _draw_image(self, rng: np.random.Generator) -> int:
        if len(self.groups) == 1:
            return int(rng.integers(len(self.paths)))
        g = int(rng.choice(len(self.groups), p=self.shares))
        return sum(len(x) for x in self.groups[:g]) + int(rng.integers(len(self.groups[g])))

    def _cache_path(self, key: tuple) -> Path | None:
        if self.cache_dir is None:
            return None
        ident = json.dumps([str(self.paths[key[-1] % len(self.paths)]), key, asdict(self.options)])
        return self.cache_dir / (hashlib.sha1(ident.encode()).hexdigest()[:20] + ".npz")

    def get(self, index: int, epoch_key: int = 0, refresh: bool = False) -> Pair:
        """Pair ``index``; ``epoch_key`` selects a different random draw (0 reuses the cache)."""
        key = (self.seed, epoch_key, index)
        cache = self._cache_path(key)
        if cache is not None and cache.is_file() and not refresh:
            return _load_pair(cache)
        rng = np.random.default_rng(list(key))
        o = self.options
        img = _random_crop(self._image(self._draw_image(rng)), o.crop, rng)
        if rng.random() < o.identity_fraction:
            H = np.eye(3)
            view_b = img
        else:
            strength = o.homography_strength * rng.uniform(0.2, 1.0)
            # no draw for zoom_fraction 0, so earlier runs' pairs stay as they were
            if o.zoom_fraction > 0 and rng.random() < o.zoom_fraction:
                H = random_zoom_homography(rng, o.crop, o.crop, o.max_rotation_deg, o.max_zoom)
            elif o.draws_orbit(rng):
                H = random_orbit_homography(rng, o.crop, o.crop, o.max_rotation_deg, o.max_zoom, o.max_tilt_deg,
                                            strength)
            else:
                H = random_homography(rng, o.crop, o.crop, strength=strength)
            view_b = warp_image(img, H)
        view_a = img if o.clean_reference else \
            photometric(img, rng, o.photometric_strength * rng.uniform(0.0, 1.0), o.motion_blur)
        view_b = photometric(view_b, rng, o.photometric_strength * rng.uniform(0.0, 1.0), o.motion_blur)
        if self._extractor is None:
            self._extractor = get_extractor(o.extractor)
        pair = Pair(_cap(self._extractor(view_a), o.max_keypoints),
                    _cap(self._extractor(view_b), o.max_keypoints), H)
        if cache is not None:
            _save_pair(cache, pair)
        return pair


def _save_pair(path: Path, pair: Pair):
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"H": pair.H}
    for side, f in (("a", pair.feats_a), ("b", pair.feats_b)):
        arrays.update({f"{side}/{k}": np.asarray(v) for k, v in f.items()})
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _load_pair(path: Path) -> Pair:
    with np.load(path) as z:
        fa = {k[2:]: z[k] for k in z.files if k.startswith("a/")}
        fb = {k[2:]: z[k] for k in z.files if k.startswith("b/")}
        return Pair(fa, fb, z["H"])
