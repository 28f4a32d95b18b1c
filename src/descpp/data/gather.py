"""Gather training photos from Debian packages (game and desktop artwork, docs, photo libraries),
installed or downloaded as ``.deb`` archives.

Packages reserved for independent evaluation are refused, and every kept image is
de-duplicated by content (a 64-bit difference hash of the grey image) against the others and
against every evaluation photo (scikit-image's bundled photos plus any ``exclude_dirs``).
Texture helper maps (normal, specular, height, masks) are skipped by name and by colour: they
are not photographs and teach nothing about how real images change.
"""
from __future__ import annotations

import hashlib
import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .images import IMAGE_SUFFIXES, SKIMAGE_PHOTOS, limit_side, list_images, skimage_data_dir

# Reserved for independent evaluation: never train, tune or test on them.
RESERVED_PACKAGES = frozenset({
    "gnome-backgrounds", "mate-backgrounds", "plasma-workspace-wallpapers", "palapeli-data",
    "ukui-wallpapers", "lomiri-wallpapers-16.04", "lomiri-wallpapers-20.04",
})
# opencv-doc is allowed except these images.
RESERVED_NAME = re.compile(r"(^graf|^aloe|^blender_suzanne|^h1to3p)", re.IGNORECASE)
# Texture helper maps by file-name convention (normal, specular, gloss, height, masks, ...).
HELPER_MAP = re.compile(r"(normal|_nm\b|_n\.|n\.(jpg|png)$|_s\.|_spec|spec\.|gloss|height|bump|mask|dudv|"
                        r"_glow|glow\.|_ao\.|occlusion|_d\.|icon|logo|font|cursor)", re.IGNORECASE)

DEFAULT_PACKAGES = ("redeclipse-data", "torcs-data", "megaglest-data", "trigger-rally-data",
                    "extremetuxracer-data", "desktop-base", "sway-backgrounds", "debian-edu-artwork",
                    "opencv-doc")


@dataclass
class GatherReport:
    kept: list[Path] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)  # kept file name -> the file it came from
    skipped: dict[str, int] = field(default_factory=dict)

    def skip(self, why: str):
        self.skipped[why] = self.skipped.get(why, 0) + 1


def package_files(package: str, staging: str | Path | None = None) -> list[Path]:
    """The image files an installed Debian package owns (``dpkg -L``).

    With ``staging``, the images inside the package's Qt resource bundles (``.rcc``) are written
    to ``staging/<package>/<bundle>/...`` and listed too (GCompris keeps its photographs there).
    """
    _refuse_reserved(package)
    try:
        out = subprocess.run(["dpkg", "-L", package], capture_output=True, text=True, check=True).stdout
    except FileNotFoundError as e:
        raise RuntimeError("dpkg not found: gathering from packages needs a Debian system") from e
    except subprocess.CalledProcessError as e:
        raise ValueError(f"Debian package {package} is not installed (apt-get install {package})") from e
    owned = [p for p in map(Path, out.split("\n")) if p.is_file()]
    return _images_among(owned, None if staging is None else Path(staging) / package)


def deb_files(deb: str | Path, staging: str | Path) -> tuple[str, list[Path]]:
    """The package name and image files of a downloaded Debian archive (``apt-get download NAME``).

    The archive is unpacked into ``staging/deb/<package>/`` without installing it, so packages whose
    dependencies are heavy (a KDE or Squeak application with a photo library) give their images
    without those; Qt resource bundles inside are unpacked as in :func:`package_files`.
    """
    deb = Path(deb)
    if not deb.is_file():
        raise ValueError(f"Debian archive {deb} does not exist")
    try:
        field = subprocess.run(["dpkg-deb", "--field", str(deb), "Package"], capture_output=True, text=True,
                               check=True).stdout.strip()
    except FileNotFoundError as e:
        raise RuntimeError("dpkg-deb not found: reading .deb archives needs a Debian system") from e
    except subprocess.CalledProcessError as e:
        raise ValueError(f"{deb} is not a Debian archive: {e.stderr.strip()}") from e
    _refuse_reserved(field)
    root = Path(staging) / "deb" / field
    marker = root / ".unpacked"
    if not marker.is_file():  # unpacked once; a marker, since an interrupted unpack leaves the folder
        root.mkdir(parents=True, exist_ok=True)
        subprocess.run(["dpkg-deb", "--extract", str(deb), str(root)], check=True)
        marker.write_text(deb.name)
    owned = [p for p in root.rglob("*") if p.is_file() and p != marker]
    # the bundles' images go beside the unpacked tree, not inside it, or a second gather lists them twice
    return field, _images_among(owned, Path(staging) / "deb-rcc" / field)


def _refuse_reserved(package: str):
    if package in RESERVED_PACKAGES:
        raise ValueError(f"{package} is reserved for independent evaluation and cannot be used for training")


def _images_among(owned: list[Path], rcc_root: Path | None) -> list[Path]:
    """The image files among a package's files, sorted; with ``rcc_root``, also the images inside its
    Qt resource bundles, written to ``rcc_root/<bundle>/...``."""
    files = [p for p in owned if p.suffix.lower() in IMAGE_SUFFIXES]
    if rcc_root is not None:
        for bundle in (p for p in owned if p.suffix == ".rcc"):
            files += _unpack_rcc_images(bundle, rcc_root / bundle.stem)
    return sorted(files)


def _unpack_rcc_images(bundle: Path, folder: Path) -> list[Path]:
    from .qt_resources import rcc_files

    written = []
    for name, data in rcc_files(bundle).items():
        if Path(name).suffix.lower() not in IMAGE_SUFFIXES:
            continue
        target = folder / name.strip("/")
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        written.append(target)
    return written


def dhash(gray: np.ndarray) -> int:
    """64-bit difference hash: robust to resizing, recompression and mild colour change."""
    import cv2

    small = cv2.resize(gray, (9, 8), interpolation=cv2.INTER_AREA).astype(np.int16)
    bits = (small[:, 1:] > small[:, :-1]).flatten()
    return int(np.packbits(bits).view(">u8")[0])


def _near(h: int, others: list[int], max_bits: int) -> bool:
    return any(bin(h ^ o).count("1") <= max_bits for o in others)


def evaluation_hashes(exclude_dirs=()) -> list[int]:
    """Difference hashes of every evaluation photo (scikit-image's and those in ``exclude_dirs``)."""
    import cv2

    paths = [skimage_data_dir() / n for n in SKIMAGE_PHOTOS]
    for d in exclude_dirs:
        paths += [p for p in Path(d).rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES]
    hashes = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            hashes.append(dhash(img))
    return hashes


def is_helper_map(rgb: np.ndarray) -> bool:
    """Normal maps (blue-dominant, R and G around 128) and near-constant images."""
    mean = rgb.reshape(-1, 3).mean(0)
    normal = mean[2] > 170 and abs(mean[0] - 128) < 40 and abs(mean[1] - 128) < 40
    return bool(normal or rgb.std() < 12)


def gather(files, out: str | Path, min_side: int = 256, max_side: int = 1024, max_images: int | None = None,
           exclude_dirs=(), dedup_bits: int = 4, progress: bool = True) -> GatherReport:
    """Copy usable photos among ``files`` into ``out`` as PNG (longest side at most ``max_side``).

    Output names are ``<sha1 of the content, 16 hex>.png``, so repeated runs are idempotent.
    """
    import cv2
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = GatherReport()
    protected = evaluation_hashes(exclude_dirs)
    seen: list[int] = []
    for path in tqdm(list(files), desc="gather", disable=not progress):
        if max_images is not None and len(report.kept) >= max_images:
            break
        if RESERVED_NAME.search(path.name):
            report.skip("reserved")
            continue
        if HELPER_MAP.search(path.name):
            report.skip("helper map (name)")
            continue
        try:
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        except cv2.error:  # OpenCV refuses images over its pixel limit (a gigapixel test image) by raising
            img = None
        if img is None:
            report.skip("unreadable")
            continue
        if min(img.shape[:2]) < min_side:
            report.skip("too small")
            continue
        if is_helper_map(img[..., ::-1]):
            report.skip("helper map (content)")
            continue
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        h = dhash(gray)
        if _near(h, protected, dedup_bits):
            report.skip("evaluation photo")
            continue
        if _near(h, seen, dedup_bits):
            report.skip("duplicate")
            continue
        seen.append(h)
        img = limit_side(img, max_side)
        ok, png = cv2.imencode(".png", img)
        target = out / (hashlib.sha1(png.tobytes()).hexdigest()[:16] + ".png")
        target.write_bytes(png.tobytes())
        report.kept.append(target)
        report.sources[target.name] = str(path)
    return report


def split_holdout(folder: str | Path, val_dir: str | Path, n_val: int, seed: int = 0) -> list[Path]:
    """Move ``n_val`` images of ``folder`` (a seeded choice) into ``val_dir``: held out from training."""
    files = list_images(folder)
    if n_val > len(files):
        raise ValueError(f"cannot hold out {n_val} of {len(files)} images")
    val_dir = Path(val_dir)
    val_dir.mkdir(parents=True, exist_ok=True)
    pick = np.random.default_rng(seed).choice(len(files), n_val, replace=False)
    moved = []
    for i in sorted(pick):
        moved.append(files[i].replace(val_dir / files[i].name))
    return moved


SOURCES_FILE = "sources.json"


def write_sources(folder: str | Path, sources: dict[str, dict]):
    """Merge ``{file name: {"package", "path"}}`` into ``folder/sources.json``, dropping names no
    longer in ``folder``."""
    import json

    path = Path(folder) / SOURCES_FILE
    known = json.loads(path.read_text()) if path.is_file() else {}
    known.update(sources)
    present = {p.name for p in Path(folder).iterdir()}
    path.write_text(json.dumps({k: v for k, v in sorted(known.items()) if k in present}, indent=0))


def pool_makeup(folder: str | Path) -> dict[str, int]:
    """Images of ``folder`` per Debian package, from its ``sources.json`` ("unknown" where absent)."""
    import json

    path = Path(folder) / SOURCES_FILE
    known = json.loads(path.read_text()) if path.is_file() else {}
    counts: dict[str, int] = {}
    for p in list_images(folder):
        entry = known.get(p.name)
        pkg = entry.get("package", "unknown") if isinstance(entry, dict) else "unknown"
        counts[pkg] = counts.get(pkg, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))
