"""HPatches sequences (``hpatches-sequences-release`` layout) and the synthetic generator.

Layout: one folder per sequence, named ``i_*`` (illumination) or ``v_*`` (viewpoint), holding
``1.ppm`` .. ``6.ppm`` and ``H_1_2`` .. ``H_1_6`` (3x3 text matrices mapping image 1 to image k).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .augment import photometric, random_homography, random_orbit_homography, warp_image
from .images import limit_side, list_images, read_image

# D2-Net's protocol drops the sequences whose images exceed 1600 x 1200.
EXCLUDED = ("i_contruction", "i_crownnight", "i_dc", "i_pencils", "i_whitebuilding",
            "v_artisans", "v_astronautis", "v_talent")


@dataclass
class Sequence:
    name: str
    images: list[Path]          # 1.ppm .. 6.ppm
    homographies: list[np.ndarray]  # H_1_2 .. H_1_6

    @property
    def kind(self) -> str:
        return "illumination" if self.name.startswith("i_") else "viewpoint"


def _image_file(folder: Path, k: int) -> Path:
    for suffix in (".ppm", ".png", ".jpg"):
        p = folder / f"{k}{suffix}"
        if p.is_file():
            return p
    raise FileNotFoundError(f"{folder} has no image {k} (.ppm/.png/.jpg)")


def load_sequences(root: str | Path, exclude=EXCLUDED) -> list[Sequence]:
    """All i_/v_ sequences under ``root`` except ``exclude``, sorted by name."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"HPatches root not found: {root}")
    seqs = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and p.name[:2] in ("i_", "v_")):
        if folder.name in exclude:
            continue
        images = [_image_file(folder, k) for k in range(1, 7)]
        hs = []
        for k in range(2, 7):
            h = np.loadtxt(folder / f"H_1_{k}")
            if h.shape != (3, 3) or not np.isfinite(h).all():
                raise ValueError(f"{folder / f'H_1_{k}'} is not a finite 3x3 matrix")
            hs.append(h)
        seqs.append(Sequence(folder.name, images, hs))
    if not seqs:
        raise ValueError(f"no i_* or v_* sequences under {root}")
    return seqs


def synthesize(images_dir: str | Path, out: str | Path, seed: int = 0, max_side: int = 640,
               kinds=("i", "v"), warp: str = "corners") -> list[Path]:
    """Write one i_ and one v_ sequence per image of ``images_dir`` in HPatches' layout.

    i_: identity geometry, photometric change of increasing strength (gamma, contrast, colour,
    shadows, blur, noise). v_: homographies of increasing strength with a mild photometric change:
    ``warp="corners"`` shifts corners, rotates within ±30 degrees and scales 0.7-1.4x;
    ``warp="orbit"`` is a camera orbiting the plane, as HPatches' viewpoint sequences (tilt up to
    65 degrees, zoom up to 2x either way, roll within ±45 degrees, all growing along the sequence).
    ``H_1_k`` is exact by construction.
    """
    if warp not in ("corners", "orbit"):
        raise ValueError(f"warp must be 'corners' or 'orbit', got {warp!r}")
    import cv2

    out = Path(out)
    written = []
    for j, path in enumerate(list_images(images_dir)):
        img = read_image(path)
        img = limit_side(img, max_side)
        h, w = img.shape[:2]
        for kind in kinds:
            rng = np.random.default_rng([seed, j, ord(kind)])
            folder = out / f"{kind}_{path.stem}"
            folder.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / "1.ppm"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            for k in range(2, 7):
                strength = 0.2 * (k - 1)  # 0.2 .. 1.0
                if kind == "i":
                    H = np.eye(3)
                    view = photometric(img, rng, strength)
                else:
                    H = random_homography(rng, w, h, strength=strength) if warp == "corners" else \
                        random_orbit_homography(rng, w, h, 45 * strength, 2.0, 65.0, strength)
                    view = photometric(warp_image(img, H), rng, 0.25)
                cv2.imwrite(str(folder / f"{k}.ppm"), cv2.cvtColor(view, cv2.COLOR_RGB2BGR))
                np.savetxt(folder / f"H_1_{k}", H)
            written.append(folder)
    return written
