"""Could a view's keypoints name its roll? How far a keypoint set's dominant orientation strays under each
change of the invariance table.

A network fed positions turned by minus the view's dominant orientation would be unchanged by a camera
roll, if that orientation turned with the camera. For each photo and each change of ``descpp eval
invariance`` (the same views), the error is the view's dominant orientation minus the photo's minus
the roll the change applies at the image centre, wrapped; ways to name the orientation (:data:`WAYS`):

- ``mean``: the direction of the mean of the keypoints' orientations as unit vectors;
- ``doubled``: the same on doubled angles (defined up to 180 degrees, robust to opposite pairs);
- ``central``: ``mean`` over the keypoints within the centred disc every roll keeps;
- ``centroid``: the direction from the image centre to the keypoints' centroid;
- ``quartered``: the 4-fold angle (a quarter of the angle of the mean of exp(4i theta)), plus the quarter
  turn that brings it closest to ``mean``; ``quartered_centroid``: the same, closest to ``centroid``.

A diagnosis, not a method: the printed medians say whether such a frame is stable enough to feed.

    python scripts/dominant_orientation.py runs/val16 [--preset orb] [--json R.json]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from descpp.data.augment import warp_points
from descpp.data.images import limit_side, list_images, read_image
from descpp.eval.invariance import DEFAULT_CHANGES
from descpp.methods import Method

WAYS = ("mean", "doubled", "central", "centroid", "quartered", "quartered_centroid")


def dominant_orientation(oris: np.ndarray, xy: np.ndarray, image_size, way: str) -> float:
    """The dominant orientation (radians) of keypoints with orientations ``oris`` (N,) at ``xy`` (N, 2)
    on an image of ``image_size`` (W, H); ``doubled`` is defined modulo pi."""
    z = np.exp(1j * np.asarray(oris, np.float64))
    if not len(z):
        return 0.0
    if way.startswith("quartered"):
        psi4 = float(np.angle((z ** 4).mean()) / 4)
        guide = dominant_orientation(oris, xy, image_size, "centroid" if way == "quartered_centroid" else "mean")
        return psi4 + float(np.round((guide - psi4) / (np.pi / 2))) * np.pi / 2
    if way == "centroid":
        w, h = image_size
        c = np.asarray(xy, np.float64).mean(0)
        return float(np.arctan2(c[1] - h / 2, c[0] - w / 2))
    if way == "doubled":
        return float(np.angle((z ** 2).mean()) / 2)
    if way == "central":
        w, h = image_size
        z = z[np.hypot(xy[:, 0] - w / 2, xy[:, 1] - h / 2) < 0.5 * min(w, h)]
    elif way != "mean":
        raise ValueError(f"unknown way {way!r}; choose from {WAYS}")
    return float(np.angle(z.mean())) if len(z) else 0.0


def centre_roll(H: np.ndarray, image_size) -> float:
    """The in-plane turn (radians) that homography ``H`` applies at the image centre."""
    w, h = image_size
    a, b = warp_points(H, np.array([[w / 2, h / 2], [w / 2 + 10.0, h / 2]]))
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def wrapped_error(view: float, photo: float, roll: float, way: str) -> float:
    period = np.pi if way == "doubled" else 2 * np.pi
    return float((view - photo - roll + period / 2) % period - period / 2)


def evaluate(images: list[Path], preset: str = "orb", n_features: int = 2000, seed: int = 0,
             max_side: int = 640) -> dict:
    """Per way and change: the absolute errors in degrees over ``images`` (the invariance table's views)."""
    extractor, _ = Method(preset, preset, n_features=n_features).build()
    errors = {w: {c.label: [] for c in DEFAULT_CHANGES} for w in WAYS}
    for j, path in enumerate(images):
        img = limit_side(read_image(path), max_side)
        size = (img.shape[1], img.shape[0])
        rng = np.random.default_rng([seed, j])
        views = [c.apply(img, rng) for c in DEFAULT_CHANGES]
        ref = extractor(img)
        photo = {w: dominant_orientation(ref["oris"], ref["keypoints"], size, w) for w in WAYS}
        for change, (view, H) in zip(DEFAULT_CHANGES, views):
            other = extractor(view)
            for w in WAYS:
                e = wrapped_error(dominant_orientation(other["oris"], other["keypoints"], size, w), photo[w],
                                  centre_roll(H, size), w)
                errors[w][change.label].append(abs(float(np.degrees(e))))
    return errors


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("images", type=Path, help="folder of photos (as descpp eval invariance --images)")
    ap.add_argument("--preset", choices=("orb", "sift"), default="orb")
    ap.add_argument("--n-features", type=int, default=2000)
    ap.add_argument("--json", default=None, help="write the errors here")
    args = ap.parse_args()
    errors = evaluate(list_images(args.images), args.preset, args.n_features)
    for w, rows in errors.items():
        print(f"{w}: |error| in degrees, median / 75th percentile / max over the photos; share over 45 degrees")
        for label, es in rows.items():
            print(f"  {label:18s} {np.median(es):6.1f} / {np.percentile(es, 75):6.1f} / {np.max(es):6.1f}"
                  f"   {np.mean(np.asarray(es) > 45):.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(errors, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
