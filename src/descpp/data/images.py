"""Image folders and the sample images that ship with dependencies."""
from __future__ import annotations

from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp"}

# Natural photos bundled inside scikit-image's wheel (read from its data folder: no download).
# descpp never trains on them: they are the built-in evaluation images of the demo and the tests.
SKIMAGE_PHOTOS = ("astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg", "motorcycle_left.png",
                  "camera.png", "brick.png", "gravel.png", "grass.png", "ihc.png", "retina.jpg",
                  "hubble_deep_field.jpg")


def list_images(folder: str | Path) -> list[Path]:
    """Image files directly in ``folder`` (sorted); a clear error when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"image folder not found: {folder}")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValueError(f"no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in {folder}")
    return files


def read_image(path: str | Path, gray: bool = False) -> np.ndarray:
    """RGB (H, W, 3) or grey (H, W) uint8; a clear error for unreadable files."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return img if gray else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def limit_side(img: np.ndarray, max_side: int) -> np.ndarray:
    """``img`` shrunk (area interpolation) so that its longer side is at most ``max_side``; as is if it fits."""
    import cv2

    f = max_side / max(img.shape[:2])
    return cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else img


def skimage_data_dir() -> Path:
    import skimage.data

    return Path(skimage.data.__file__).parent


def write_skimage_photos(out: str | Path, names=SKIMAGE_PHOTOS) -> list[Path]:
    """Copy scikit-image's bundled photos as RGB PNG files into ``out``."""
    import cv2

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in names:
        img = read_image(skimage_data_dir() / name)
        path = out / (Path(name).stem + ".png")
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths
