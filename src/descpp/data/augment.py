"""Random homographies and photometric changes, shared by training pairs and synthetic HPatches."""
from __future__ import annotations

import math

import numpy as np


def random_homography(rng: np.random.Generator, width: int, height: int, strength: float = 1.0,
                      max_rotation_deg: float = 30.0, scale_range=(0.7, 1.4),
                      max_perspective: float = 0.25) -> np.ndarray:
    """A 3x3 homography about the image centre: scale, rotation and perspective corner shifts.

    ``strength`` in [0, 1] scales every component; 1 is about HPatches' strongest viewpoint change.
    """
    cx, cy = width / 2.0, height / 2.0
    angle = math.radians(rng.uniform(-1, 1) * max_rotation_deg * strength)
    lo, hi = scale_range
    scale = math.exp(rng.uniform(math.log(lo), math.log(hi)) * strength)
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64)
    shift = rng.uniform(-1, 1, (4, 2)) * max_perspective * strength * np.array([width, height])
    import cv2

    persp = cv2.getPerspectiveTransform(corners.astype(np.float32), (corners + shift).astype(np.float32))
    c, s = math.cos(angle) * scale, math.sin(angle) * scale
    rot = np.array([[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy], [0, 0, 1]])
    H = rot @ persp
    return H / H[2, 2]


def orbit_homography(width: int, height: int, rotation_deg: float = 0.0, zoom: float = 1.0,
                     tilt_deg: float = 0.0, tilt_axis_deg: float = 0.0, focal: float | None = None) -> np.ndarray:
    """A 3x3 homography: a fronto-parallel view of a plane seen again by a camera orbiting it.

    The second camera turns about the plane point under the image centre, by ``tilt_deg`` about
    an axis in the plane at ``tilt_axis_deg`` (0: the image's x axis), rolls by ``rotation_deg``
    about its optical axis and moves ``zoom`` times closer. ``focal`` (pixels, default the larger
    image side: a ~53 degree field of view) sets how strongly a tilt foreshortens, as the
    viewpoint sequences of HPatches do. Scaled so that the centre maps with w = 1; points of the
    first view that fall behind the second camera map with w <= 0 (:func:`in_front`).
    """
    f = float(max(width, height) if focal is None else focal)
    if not (zoom > 0 and f > 0 and abs(tilt_deg) < 90):
        raise ValueError(f"need zoom > 0, focal > 0 and |tilt| < 90 degrees; got {zoom}, {f}, {tilt_deg}")
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    a, t, r = (math.radians(v) for v in (tilt_axis_deg, tilt_deg, rotation_deg))
    axis = np.array([math.cos(a), math.sin(a), 0.0])
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    tilt = np.eye(3) + math.sin(t) * cross + (1 - math.cos(t)) * cross @ cross  # Rodrigues
    roll = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    R = roll @ tilt
    plane_to_a = K @ np.array([[1, 0, 0], [0, 1, 0], [0, 0, f]])  # camera A at distance f
    plane_to_b = K @ np.column_stack([R[:, 0], R[:, 1], [0, 0, f / zoom]])
    H = plane_to_b @ np.linalg.inv(plane_to_a)
    return H / (H @ np.array([cx, cy, 1.0]))[2]


def random_orbit_homography(rng: np.random.Generator, width: int, height: int, max_rotation_deg: float = 180.0,
                            max_zoom: float = 2.0, max_tilt_deg: float = 70.0, strength: float = 1.0) -> np.ndarray:
    """:func:`orbit_homography` with roll uniform in ±``max_rotation_deg``, zoom log-uniform in
    [1 / ``max_zoom``, ``max_zoom``], tilt uniform in [0, ``max_tilt_deg``] about a uniform axis and a
    focal length of 0.8-1.6 times the larger side. ``strength`` in [0, 1] scales the zoom and tilt
    ranges only: a camera may roll by any angle whatever its distance and incidence."""
    if max_zoom < 1:
        raise ValueError(f"max_zoom must be >= 1 (zoom is drawn in [1/max_zoom, max_zoom]), got {max_zoom}")
    rotation = rng.uniform(-1, 1) * max_rotation_deg
    zoom = math.exp(rng.uniform(-1, 1) * math.log(max_zoom) * strength)
    tilt = rng.uniform(0, 1) * max_tilt_deg * strength
    axis = rng.uniform(0, 360)
    focal = max(width, height) * rng.uniform(0.8, 1.6)
    return orbit_homography(width, height, rotation, zoom, tilt, axis, focal)


def random_zoom_homography(rng: np.random.Generator, width: int, height: int, max_rotation_deg: float = 180.0,
                           max_zoom: float = 2.0, max_tilt_deg: float = 15.0) -> np.ndarray:
    """:func:`orbit_homography` dominated by a strong zoom: |log zoom| uniform in [log(max_zoom) / 2,
    log(max_zoom)] (1.41-2x in or out for ``max_zoom`` 2), either way alike, roll uniform in
    ±``max_rotation_deg``, a mild tilt in [0, ``max_tilt_deg``], the orbit's focal range.

    The orbit draws zoom, tilt and roll together and scales zoom by the pair's strength, so a zoom
    beyond 1.6x is about 7 % of its pairs; these pairs put the invariance table's zoom rows in reach.
    """
    if max_zoom <= 1:
        raise ValueError(f"max_zoom must be > 1 for zoom pairs, got {max_zoom}")
    rotation = rng.uniform(-1, 1) * max_rotation_deg
    zoom = math.exp(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0) * math.log(max_zoom))
    tilt = rng.uniform(0, 1) * max_tilt_deg
    axis = rng.uniform(0, 360)
    focal = max(width, height) * rng.uniform(0.8, 1.6)
    return orbit_homography(width, height, rotation, zoom, tilt, axis, focal)


def warp_points(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply homography ``H`` to (N, 2) points."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    p = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ np.asarray(H, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[:, :2] / p[:, 2:3]


def in_front(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N,) bool: whether points (N, 2) map through ``H`` with w > 0, i.e. in front of the camera
    (for homographies scaled as :func:`orbit_homography`'s and every near-affine one)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    H = np.asarray(H, np.float64)
    return xy @ H[2, :2] + H[2, 2] > 0


def warp_image(image: np.ndarray, H: np.ndarray, size=None) -> np.ndarray:
    """``image`` seen through ``H`` (output pixel x = H applied to input pixel), zero outside.

    Output pixels whose ray misses the plane (above a steep tilt's horizon) are zero too: a plain
    inverse warp would fill them with a mirrored copy of the image.
    """
    import cv2

    h, w = image.shape[:2]
    size = (w, h) if size is None else tuple(int(v) for v in size)
    out = cv2.warpPerspective(image, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    Hinv = np.linalg.inv(np.asarray(H, np.float64))
    ww = Hinv[2, 0] * np.arange(size[0])[None, :] + Hinv[2, 1] * np.arange(size[1])[:, None] + Hinv[2, 2]
    behind = ww <= 0
    if behind.any():
        out[behind] = 0
    return out


def photometric(image: np.ndarray, rng: np.random.Generator, strength: float = 1.0,
                motion_blur: bool = False) -> np.ndarray:
    """Gamma, contrast/brightness, colour cast, smooth shadows, blur, noise on a uint8 image.

    ``strength`` in [0, 1]; 1 is about HPatches' strongest illumination change (day to dusk,
    strong cast shadows).
    """
    import cv2

    img = image.astype(np.float32) / 255.0
    h, w = img.shape[:2]
    if img.ndim == 3:
        cast = np.exp(rng.uniform(-0.35, 0.35, 3) * strength).astype(np.float32)
        img = img * cast
    gamma = math.exp(rng.uniform(-0.9, 0.9) * strength)
    img = np.clip(img, 0, 1) ** gamma
    contrast = math.exp(rng.uniform(-0.6, 0.4) * strength)
    img = (img - 0.5) * contrast + 0.5 + rng.uniform(-0.2, 0.2) * strength
    # Non-uniform illumination: a smooth random field plus an occasional hard-edged shadow.
    field = rng.standard_normal((4, 4)).astype(np.float32)
    field = cv2.resize(field, (w, h), interpolation=cv2.INTER_CUBIC)
    illum = np.exp(0.5 * strength * field)
    if rng.random() < 0.5 * strength:
        yy, xx = np.mgrid[0:h, 0:w]
        a, b = rng.uniform(-1, 1, 2)
        edge = (a * (xx - w * rng.random()) + b * (yy - h * rng.random())) > 0
        illum = illum * np.where(edge, rng.uniform(0.3, 0.7), 1.0).astype(np.float32)
    img = img * (illum[..., None] if img.ndim == 3 else illum)
    sigma = rng.uniform(0, 1.5) * strength
    if sigma > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if motion_blur and rng.random() < 0.5:
        k = int(rng.integers(3, 10))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2] = 1.0 / k
        rot = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), rng.uniform(0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (k, k))
        img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))
    img = img + rng.standard_normal(img.shape).astype(np.float32) * rng.uniform(0, 0.03) * strength
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
