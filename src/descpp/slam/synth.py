"""Generated rectified stereo sequences with exact ground truth.

The world is a set of textured rectangles (walls, floors, facades). Every pixel's ray is
intersected with every rectangle (closest hit wins) and the texture is sampled bilinearly at the
hit point, so images, poses and depth are exact up to the texture interpolation. Cameras: x right,
y down, z forward; the world's y axis points down too. Written in KITTI's odometry layout
(``image_0``, ``image_1``, ``calib.txt``, ``times.txt``, ``poses.txt``) so :func:`load_kitti` reads it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..render import Quad, render

SCENES = ("room", "corridor", "street")


def _q(o, u, v, lu, lv, tex):
    return Quad(np.array(o, float), np.array(u, float), np.array(v, float), (lu, lv), tex)


def scene_quads(scene: str, low_texture: bool = False) -> list[Quad]:
    X, Y, Z = (1, 0, 0), (0, 1, 0), (0, 0, 1)
    if scene == "room":  # 10 x 8 m, 3 m high
        return [_q((-5, 1.5, -4), X, Z, 10, 8, 0), _q((-5, -1.5, -4), X, Z, 10, 8, 1),
                _q((-5, -1.5, 4), X, Y, 10, 3, 2), _q((-5, -1.5, -4), X, Y, 10, 3, 3),
                _q((-5, -1.5, -4), Z, Y, 8, 3, 4), _q((5, -1.5, -4), Z, Y, 8, 3, 5)]
    if scene == "corridor":  # 3 m wide: 19.5 m along +z, then a right turn into 18.5 m along +x
        lt = -1 if low_texture else 2
        return [_q((-1.5, -1.5, -2), Z, Y, 8, 3, 0), _q((-1.5, -1.5, 6), Z, Y, 6, 3, lt),   # left wall
                _q((-1.5, -1.5, 12), Z, Y, 5.5, 3, 0),
                _q((1.5, -1.5, -2), Z, Y, 8, 3, 1), _q((1.5, -1.5, 6), Z, Y, 6, 3, lt),     # right wall,
                _q((1.5, -1.5, 12), Z, Y, 2.5, 3, 1),                                        # open at the turn
                _q((-1.5, -1.5, 17.5), X, Y, 21.5, 3, 3), _q((1.5, -1.5, 14.5), X, Y, 18.5, 3, 4),
                _q((-1.5, -1.5, -2), X, Y, 3, 3, 5), _q((20, -1.5, 14.5), Z, Y, 3, 3, 5),  # end caps
                _q((-1.5, 1.5, -2), X, Z, 3, 19.5, 6), _q((1.5, 1.5, 14.5), X, Z, 18.5, 3, 6),  # floor
                _q((-1.5, -1.5, -2), X, Z, 3, 19.5, 7), _q((1.5, -1.5, 14.5), X, Z, 18.5, 3, 7)]  # ceiling
    if scene == "street":  # facades on both sides, 12 m apart, closed by the sky and two far ends
        quads = [_q((-6, 1.6, -5), X, Z, 12, 70, 6), _q((-6, -8, -5), X, Z, 12, 70, -1),
                 _q((-6, -8, -5), X, Y, 12, 9.6, 7), _q((-6, -8, 65), X, Y, 12, 9.6, 7)]
        for k, z in enumerate(range(-5, 65, 10)):
            quads.append(_q((-6, -8, z), Z, Y, 10, 9.6, k % 6))
            quads.append(_q((6, -8, z), Z, Y, 10, 9.6, (k + 3) % 6))
        return quads
    raise ValueError(f"unknown scene {scene!r}; choose from {SCENES}")


def trajectory(scene: str, n_frames: int) -> np.ndarray:
    """Camera-to-world poses (n, 4, 4) of a smooth path through ``scene``."""
    s = np.linspace(0, 1, n_frames)
    if scene == "room":
        a = 2 * np.pi * 0.8 * s
        pos = np.stack([3.0 * np.sin(a), 0.2 * np.sin(3 * a), -2.5 * np.cos(a) + 0.5], 1)
    elif scene == "corridor":
        # straight 14 m, quarter circle of radius 3, then 12 m along +x
        lengths = np.array([14.0, np.pi * 3 / 2, 12.0])
        d = s * lengths.sum()
        pos = np.zeros((n_frames, 3))
        for i, t in enumerate(d):
            if t < 14:
                pos[i] = (0, 0, -1 + t)
            elif t < 14 + lengths[1]:
                a = (t - 14) / 3.0
                pos[i] = (3 - 3 * np.cos(a), 0, 13 + 3 * np.sin(a))
            else:
                pos[i] = (3 + (t - 14 - lengths[1]), 0, 16)
        pos[:, 1] += 0.05 * np.sin(2 * np.pi * 4 * s)
    else:
        pos = np.stack([1.5 * np.sin(2 * np.pi * s), np.zeros(n_frames), 50 * s], 1)
    fwd = np.gradient(pos, axis=0)
    yaw = np.arctan2(fwd[:, 0], fwd[:, 2])
    if scene == "room":
        yaw = yaw + 0.6  # look towards the walls rather than along the path
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    for i, (p, y) in enumerate(zip(pos, yaw)):
        c, sn = np.cos(y), np.sin(y)
        pitch = 0.05 * np.sin(2 * np.pi * 2 * s[i])
        Ry = np.array([[c, 0, sn], [0, 1, 0], [-sn, 0, c]])
        cp, sp = np.cos(pitch), np.sin(pitch)
        Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        poses[i, :3, :3] = Ry @ Rx
        poses[i, :3, 3] = p
    return poses


def load_textures(images_dir, seed: int = 0, n: int = 8, min_corners: int = 300) -> list[np.ndarray]:
    """Grey float32 textures (the last entry, index -1, is a low-texture surface).

    Images with fewer than ``min_corners`` FAST corners at 512 x 512 (flat graphics, gradients)
    are passed over: low texture is what ``--low-texture`` asks for, never an accident of the folder.
    """
    import cv2

    from ..data.images import list_images, read_image

    paths = list_images(images_dir)
    rng = np.random.default_rng(seed)
    fast = cv2.FastFeatureDetector_create(20)
    textured = []
    for p in paths:
        img = cv2.resize(cv2.cvtColor(read_image(p), cv2.COLOR_RGB2GRAY), (512, 512), interpolation=cv2.INTER_AREA)
        if len(fast.detect(img)) >= min_corners:
            textured.append(img.astype(np.float32))
        if len(textured) == n:
            break
    if not textured:
        raise ValueError(f"no image in {images_dir} has {min_corners} FAST corners at 512 x 512: nothing to texture with")
    out = []
    for i in range(n):
        img = textured[i % len(textured)]
        if i >= len(textured):
            img = np.rot90(img, int(rng.integers(1, 4))).copy()
        out.append(img)
    flat = cv2.GaussianBlur(out[0], (0, 0), 25)
    out.append((flat - flat.mean()) * 0.08 + 128.0)
    return out


def synthesize_stereo(images_dir, out, scene: str = "corridor", n_frames: int = 150,
                      size=(512, 384), focal: float = 380.0, baseline: float = 0.3, fps: float = 10.0,
                      illumination: float = 0.0, low_texture: bool = False, noise: float = 1.0,
                      motion_blur: bool = False, seed: int = 0) -> Path:
    """Render a sequence and write it in KITTI's layout; returns the sequence folder."""
    import cv2

    out = Path(out)
    for d in ("image_0", "image_1"):
        (out / d).mkdir(parents=True, exist_ok=True)
    w, h = size
    K = np.array([[focal, 0, w / 2 - 0.5], [0, focal, h / 2 - 0.5], [0, 0, 1]])
    quads = scene_quads(scene, low_texture)
    textures = load_textures(images_dir, seed)
    poses = trajectory(scene, n_frames)
    rng = np.random.default_rng(seed)
    offset = np.eye(4)
    offset[0, 3] = baseline
    texture_rows = []
    for i, T in enumerate(poses):
        gain = 1.0 + illumination * 0.6 * np.sin(2 * np.pi * i / 60.0)
        gamma = np.exp(illumination * 0.5 * np.sin(2 * np.pi * i / 45.0 + 1.0))
        for cam, pose in (("image_0", T), ("image_1", T @ offset)):
            if motion_blur and 0 < i < n_frames - 1:
                subs = [_interp(poses[i], poses[i + 1], f) @ (offset if cam == "image_1" else np.eye(4))
                        for f in (0.0, 0.15, 0.3)]
                img = np.mean([render(quads, textures, K, size, p)[0] for p in subs], axis=0)
            else:
                img = render(quads, textures, K, size, pose)[0]
            img = 255.0 * np.clip(img / 255.0 * gain, 0, 1) ** gamma
            img = img + rng.normal(0, noise, img.shape)
            img = np.clip(img + 0.5, 0, 255).astype(np.uint8)
            cv2.imwrite(str(out / cam / f"{i:06d}.png"), img)
            if cam == "image_0":
                texture_rows.append(frame_texture(img))
    P0 = np.hstack([K, np.zeros((3, 1))])
    P1 = P0.copy()
    P1[0, 3] = -focal * baseline
    calib = [f"P{k}: " + " ".join(f"{v:.12e}" for v in P.ravel()) for k, P in enumerate((P0, P1, P0, P1))]
    (out / "calib.txt").write_text("\n".join(calib) + "\n")
    np.savetxt(out / "times.txt", np.arange(n_frames) / fps, fmt="%.6e")
    np.savetxt(out / "poses.txt", poses[:, :3, :].reshape(n_frames, 12), fmt="%.9e")
    np.savetxt(out / "texture.txt", np.array(texture_rows), fmt=["%d", "%.4f"],
               header="per left frame: FAST corners (threshold 20), fraction of pixels with gradient > 8 grey levels")
    return out


def frame_texture(grey: np.ndarray) -> tuple[int, float]:
    """How much texture a frame has: FAST corners and the fraction of pixels with a clear gradient."""
    import cv2

    corners = len(cv2.FastFeatureDetector_create(20).detect(grey))
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8
    return corners, float((np.hypot(gx, gy) > 8).mean())


def _interp(a: np.ndarray, b: np.ndarray, f: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
    T = np.eye(4)
    T[:3, :3] = Slerp([0, 1], rots)(f).as_matrix()
    T[:3, 3] = (1 - f) * a[:3, 3] + f * b[:3, 3]
    return T
