"""Synthetic multi-view scenes with exact depth, written in MegaDepth's ``scene_info`` layout.

Each scene is a closed room (floor, ceiling, four walls) holding random boxes: non-planar,
occluding geometry, textured with photos. Cameras stand inside the room at random positions and
look at random points, so every ray hits a surface (no empty pixels) and views overlap partially,
with occlusions and strong viewpoint changes; every view gets its own illumination. The files
are what :class:`~descpp.data.megadepth.MegaDepthPairs` reads (``--data megadepth:ROOT``):

    ROOT/scene_info/<scene>.npz    image_paths, depth_paths, intrinsics (n,3,3), poses (n,4,4,
                                   world-to-camera), overlap_matrix (n,n), and the SfM points in a
                                   pickle-free form: points_image, points_id, points_xy
    ROOT/<scene>/images/<k>.png    grey images
    ROOT/<scene>/depths/<k>.h5     ``/depth`` float32, camera z in metres
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..render import Quad, render
from .augment import photometric
from .images import list_images, read_image


def _box(lo, hi, tex: list[int]) -> list[Quad]:
    """The six faces of the axis-aligned box [lo, hi]; one texture index per face."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    X, Y, Z = np.eye(3)
    d = hi - lo
    faces = [(lo, X, Z, d[0], d[2]), (lo + Y * d[1], X, Z, d[0], d[2]),   # top (y = lo), bottom
             (lo, X, Y, d[0], d[1]), (lo + Z * d[2], X, Y, d[0], d[1]),   # front, back
             (lo, Z, Y, d[2], d[1]), (lo + X * d[0], Z, Y, d[2], d[1])]   # left, right
    return [Quad(o, u, v, (lu, lv), t) for (o, u, v, lu, lv), t in zip(faces, tex)]


def random_scene(rng: np.random.Generator, n_textures: int, n_boxes: int = 6):
    """Room half-extents (x, y, z) and its quads; the world's y axis points down (floor at +y)."""
    half = np.array([rng.uniform(4, 7), rng.uniform(1.5, 2.5), rng.uniform(4, 7)])
    quads = _box(-half, half, list(rng.integers(0, n_textures, 6)))
    for _ in range(n_boxes):
        size = rng.uniform([0.5, 0.5, 0.5], [2.0, 2.5, 2.0])
        size[1] = min(size[1], 2 * half[1] - 0.2)
        x, z = rng.uniform(-half[0] + 0.5, half[0] - 0.5 - size[0]), rng.uniform(-half[2] + 0.5, half[2] - 0.5 - size[2])
        lo = np.array([x, half[1] - size[1], z])  # standing on the floor
        quads += _box(lo, lo + size, list(rng.integers(0, n_textures, 6)))
    return half, quads


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose (x right, y down, z forward) at ``position`` looking at ``target``."""
    z = target - position
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = position
    return T


def project(points: np.ndarray, K: np.ndarray, w2c: np.ndarray):
    """World points (P, 3) -> pixels (P, 2) and camera z (P,)."""
    pc = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[:, :2] / z[:, None]) * np.diag(K)[:2] + K[:2, 2]
    return uv, z


def visible(uv, z, depth, tol: float = 0.02):
    """Which projected points land inside the image and agree with its depth map."""
    h, w = depth.shape
    ok = (z > 1e-3) & np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & \
        (uv[:, 0] <= w - 1) & (uv[:, 1] <= h - 1)
    ix = np.clip(np.round(np.nan_to_num(uv[:, 0])).astype(int), 0, w - 1)
    iy = np.clip(np.round(np.nan_to_num(uv[:, 1])).astype(int), 0, h - 1)
    return ok & (np.abs(depth[iy, ix] - z) < tol * np.maximum(z, 1.0))


def backproject(depth: np.ndarray, K: np.ndarray, c2w: np.ndarray, step: int) -> np.ndarray:
    """World points (P, 3) of a pixel grid with spacing ``step``."""
    h, w = depth.shape
    v, u = np.mgrid[step // 2:h:step, step // 2:w:step]
    z = depth[v, u]
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1).reshape(-1, 3)
    return pc @ c2w[:3, :3].T + c2w[:3, 3]


def _texture(path) -> np.ndarray:
    """A photo as a 512 x 512 grey float32 texture (the renderer's format)."""
    import cv2

    grey = cv2.cvtColor(read_image(path), cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, (512, 512), interpolation=cv2.INTER_AREA).astype(np.float32)


def synthesize_megadepth(images_dir, out, n_scenes: int = 8, n_views: int = 12, size=(640, 480),
                         focal: float = 420.0, illumination: float = 1.0, n_points: int = 600,
                         seed: int = 0, progress: bool = True) -> list[Path]:
    """Render ``n_scenes`` scenes of ``n_views`` views each under ``out``; returns the npz files."""
    import cv2
    import h5py
    from tqdm import tqdm

    out = Path(out)
    (out / "scene_info").mkdir(parents=True, exist_ok=True)
    paths = list_images(images_dir)
    w, h = size
    K = np.array([[focal, 0, w / 2 - 0.5], [0, focal, h / 2 - 0.5], [0, 0, 1]])  # OpenCV pixel centres
    K_colmap = K + np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])       # MegaDepth's (COLMAP's) convention
    written = []
    for s in tqdm(range(n_scenes), desc="scenes", disable=not progress):
        rng = np.random.default_rng([seed, s])
        textures = [_texture(paths[i]) for i in rng.choice(len(paths), min(8, len(paths)), replace=False)]
        half, quads = random_scene(rng, len(textures))
        name = f"synth_{seed}_{s:03d}"
        (out / name / "images").mkdir(parents=True, exist_ok=True)
        (out / name / "depths").mkdir(parents=True, exist_ok=True)
        focus = rng.uniform(-half * 0.5, half * 0.5)  # the views look around one region: they overlap
        c2ws, depths, image_paths, depth_paths = [], [], [], []
        for k in range(n_views):
            pos = rng.uniform(-half * 0.7, half * 0.7)
            pos[1] = rng.uniform(-half[1] * 0.6, half[1] * 0.4)
            target = focus + rng.normal(0, 1.0, 3)
            if np.linalg.norm(target - pos) < 1.0:
                target = pos + np.array([0.0, 0.0, 2.0])
            c2w = look_at(pos, target)
            img, depth = render(quads, textures, K, size, c2w)
            rgb = np.repeat(np.clip(img + 0.5, 0, 255).astype(np.uint8)[..., None], 3, 2)
            rgb = photometric(rgb, rng, illumination * rng.uniform(0.0, 1.0))
            ip, dp = f"{name}/images/{k}.png", f"{name}/depths/{k}.h5"
            cv2.imwrite(str(out / ip), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
            with h5py.File(out / dp, "w") as f:
                f.create_dataset("depth", data=np.where(np.isfinite(depth), depth, 0).astype(np.float32))
            c2ws.append(c2w)
            depths.append(depth)
            image_paths.append(ip)
            depth_paths.append(dp)
        w2cs = np.stack([np.linalg.inv(T) for T in c2ws])
        overlap = np.eye(n_views)
        for i in range(n_views):
            pts = backproject(depths[i], K, c2ws[i], step=16)
            for j in range(n_views):
                if i != j:
                    overlap[i, j] = visible(*project(pts, K, w2cs[j]), depths[j]).mean()
        overlap = np.minimum(overlap, overlap.T)
        # "SfM points": surface points seen by the views, with their pixel in every view that sees them.
        pts = np.concatenate([backproject(d, K, T, step=8) for d, T in zip(depths, c2ws)])
        pts = pts[rng.choice(len(pts), min(n_points, len(pts)), replace=False)]
        p_img, p_id, p_xy = [], [], []
        for k in range(n_views):
            uv, z = project(pts, K, w2cs[k])
            ok = visible(uv, z, depths[k])
            p_img += [k] * int(ok.sum())
            p_id += np.nonzero(ok)[0].tolist()
            p_xy.append(uv[ok] + 0.5)  # MegaDepth's points are in pixel-corner coordinates
        path = out / "scene_info" / f"{name}.npz"
        np.savez(path, image_paths=np.array(image_paths), depth_paths=np.array(depth_paths),
                 intrinsics=np.stack([K_colmap] * n_views), poses=w2cs, overlap_matrix=overlap,
                 points_image=np.array(p_img, np.int32), points_id=np.array(p_id, np.int32),
                 points_xy=np.concatenate(p_xy).astype(np.float32))
        written.append(path)
    return written
