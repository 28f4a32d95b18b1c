"""MegaDepth training pairs in the preprocessed ``scene_info`` layout (D2-Net / DISK).

``ROOT/scene_info/<scene>.npz`` holds ``image_paths``, ``depth_paths`` (relative to ROOT),
``intrinsics`` (3x3 each), ``poses`` (4x4 world-to-camera), ``overlap_matrix`` and
``points3D_id_to_2D`` (per image: SfM point id -> pixel), or the same pickle-free as three flat
arrays ``points_image``, ``points_id``, ``points_xy`` (descpp's synthetic scenes, see
:mod:`descpp.data.synth_megadepth`). Depth maps are HDF5 files with a
``/depth`` dataset. The published files store lists of dicts, which numpy can only read by
unpickling: pass ``allow_pickle=True`` only for files from a source you trust.

A pair is two 512 x 512 crops centred on one SfM point both images see. Keypoints of one crop are
warped into the other with depth + pose; a warped point is valid when it lands inside the other
crop with positive depth and agrees within ``depth_tol`` with the other depth map. Intrinsics
follow COLMAP (top-left pixel centre at (0.5, 0.5)); keypoints stay in the OpenCV convention.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..features import get_extractor
from .images import read_image


def read_depth(path: str | Path) -> np.ndarray:
    try:
        import h5py
    except ImportError as exc:
        raise ImportError("MegaDepth depth maps need h5py: pip install 'descpp[megadepth]'") from exc
    with h5py.File(path, "r") as f:
        return np.asarray(f["depth"], np.float32)


def warp_depth(xy: np.ndarray, depth_a: np.ndarray, K_a, T_a, depth_b: np.ndarray, K_b, T_b,
               depth_tol: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Map OpenCV-convention pixels of view A into view B: (N, 2) pixels and (N,) validity."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    h, w = depth_a.shape
    ix = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
    iy = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
    z = depth_a[iy, ix].astype(np.float64)
    pix = np.stack([xy[:, 0] + 0.5, xy[:, 1] + 0.5, np.ones(len(xy))])
    cam_a = np.linalg.inv(K_a) @ pix * z
    world = np.linalg.inv(T_a) @ np.vstack([cam_a, np.ones(len(xy))])
    cam_b = (T_b @ world)[:3]
    zb = cam_b[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (K_b @ cam_b)[:2] / zb - 0.5
    uv = uv.T
    hb, wb = depth_b.shape
    inside = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & \
        (uv[:, 0] <= wb - 1) & (uv[:, 1] <= hb - 1)
    valid = (z > 0) & (zb > 0) & inside
    jx = np.clip(np.rint(np.nan_to_num(uv[:, 0])).astype(int), 0, wb - 1)
    jy = np.clip(np.rint(np.nan_to_num(uv[:, 1])).astype(int), 0, hb - 1)
    valid &= np.abs(depth_b[jy, jx] - zb) < depth_tol
    return np.nan_to_num(uv, nan=-1e6, posinf=-1e6, neginf=-1e6).astype(np.float32), valid


@dataclass
class DepthPair:
    """Two crops with features; warps are computed with depth + pose (crop offsets included)."""

    feats_a: dict
    feats_b: dict
    views: tuple  # ((depth, K, T, offset), (depth, K, T, offset))
    crop: int

    def _warp(self, feats, src, dst):
        depth_s, K_s, T_s, off_s = src
        depth_d, K_d, T_d, off_d = dst
        uv, ok = warp_depth(feats["keypoints"] + off_s, depth_s, K_s, T_s, depth_d, K_d, T_d)
        uv = uv - off_d
        ok &= (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= self.crop - 1) & (uv[:, 1] <= self.crop - 1)
        return uv.astype(np.float32), ok

    def warp_ab(self):
        return self._warp(self.feats_a, self.views[0], self.views[1])

    def warp_ba(self):
        return self._warp(self.feats_b, self.views[1], self.views[0])


class MegaDepthPairs:
    """Pairs with overlap in [min_overlap, max_overlap], ``pairs_per_scene`` per scene and epoch."""

    def __init__(self, root: str | Path, extractor: str = "orb", crop: int = 512, max_keypoints: int = 2048,
                 seed: int = 42, pairs_per_scene: int = 300, min_overlap: float = 0.1,
                 max_overlap: float = 1.0, scenes: list[str] | None = None, allow_pickle: bool = False,
                 cache_dir=None):
        self.root = Path(root)
        info_dir = self.root / "scene_info"
        if not info_dir.is_dir():
            raise FileNotFoundError(f"{info_dir} not found (expected MegaDepth's scene_info layout)")
        files = sorted(info_dir.glob("*.npz"))
        if scenes is not None:
            files = [f for f in files if f.stem in set(scenes)]
        if not files:
            raise ValueError(f"no scene_info/*.npz under {self.root}")
        self.scenes = {}
        for f in files:
            try:
                z = np.load(f, allow_pickle=allow_pickle)
                self.scenes[f.stem] = {k: z[k] for k in z.files}
            except ValueError as exc:
                raise ValueError(f"{f} stores Python objects; load it only if you trust its source "
                                 "(MegaDepthPairs(..., allow_pickle=True))") from exc
        self.extractor_name, self.crop, self.max_keypoints = extractor, crop, max_keypoints
        self.seed, self.pairs_per_scene = seed, pairs_per_scene
        self.min_overlap, self.max_overlap = min_overlap, max_overlap
        self._extractor = None
        self._pairs: dict[int, list] = {}

    def pairs(self, epoch_key: int = 0) -> list[tuple[str, int, int]]:
        """The sampled (scene, i, j) pairs of one epoch."""
        if epoch_key not in self._pairs:
            rng = np.random.default_rng([self.seed, epoch_key])
            out = []
            for name, s in self.scenes.items():
                ov = np.asarray(s["overlap_matrix"], np.float64)
                i, j = np.nonzero(np.triu((ov >= self.min_overlap) & (ov <= self.max_overlap), 1))
                if len(i) == 0:
                    continue
                pick = rng.choice(len(i), size=min(self.pairs_per_scene, len(i)), replace=False)
                out.extend((name, int(i[p]), int(j[p])) for p in sorted(pick))
            self._pairs[epoch_key] = out
        return self._pairs[epoch_key]

    def __len__(self) -> int:
        return len(self.pairs(0))

    def _view(self, s, k, centre, rng):
        img = read_image(self.root / str(s["image_paths"][k]))
        depth = read_depth(self.root / str(s["depth_paths"][k]))
        h, w = img.shape[:2]
        c = self.crop
        x0 = int(np.clip(round(centre[0] - c / 2 + rng.integers(-c // 8, c // 8 + 1)), 0, max(0, w - c)))
        y0 = int(np.clip(round(centre[1] - c / 2 + rng.integers(-c // 8, c // 8 + 1)), 0, max(0, h - c)))
        crop = np.zeros((c, c, 3), np.uint8)
        part = img[y0:y0 + c, x0:x0 + c]
        crop[:part.shape[0], :part.shape[1]] = part
        K = np.asarray(s["intrinsics"][k], np.float64)
        T = np.asarray(s["poses"][k], np.float64)
        return crop, (depth, K, T, np.array([x0, y0], np.float32))

    def get(self, index: int, epoch_key: int = 0, refresh: bool = False) -> DepthPair:
        from .homography_pairs import _cap

        name, i, j = self.pairs(epoch_key)[index]
        s = self.scenes[name]
        rng = np.random.default_rng([self.seed, epoch_key, index])
        pts_i, pts_j = _points_of(s, i), _points_of(s, j)
        common = sorted(set(pts_i) & set(pts_j))
        if not common:
            raise ValueError(f"{name}: images {i} and {j} share no SfM point")
        pid = common[int(rng.integers(len(common)))]
        img_a, view_a = self._view(s, i, np.asarray(pts_i[pid], float) - 0.5, rng)
        img_b, view_b = self._view(s, j, np.asarray(pts_j[pid], float) - 0.5, rng)
        if self._extractor is None:
            self._extractor = get_extractor(self.extractor_name)
        return DepthPair(_cap(self._extractor(img_a), self.max_keypoints),
                         _cap(self._extractor(img_b), self.max_keypoints), (view_a, view_b), self.crop)


def _points_of(scene: dict, k: int) -> dict:
    """SfM point id -> (x, y) pixel of image ``k``, from either scene_info representation."""
    if "points3D_id_to_2D" in scene:
        return scene["points3D_id_to_2D"][k]
    sel = scene["points_image"] == k
    return {int(i): xy for i, xy in zip(scene["points_id"][sel], scene["points_xy"][sel])}
