"""What does an ORB or SIFT network lose under zoom: the scale input, or the whole keypoint frame?

On the zoom rows of ``descpp eval invariance`` (the same photos, views and cached raw features), the
zoomed view's keypoints are enhanced three ways and matched (mutual nearest neighbour) against the
enhanced photo:

- ``own``: as any user runs it (the invariance table's figure);
- ``scale / zoom``: its scale column divided by the zoom, the scale the photo gives the same points;
- ``reference frame``: also its positions mapped back into the photo through the inverse of the
  ground-truth homography (and the Z-order of those positions), the whole frame of the photo.

The oracles need the ground truth: a diagnosis, not a method. What ``reference frame`` wins back is
what the network loses by reading the zoomed view's frame.

    python scripts/zoom_oracle.py runs/val16 --weights m=campaign/orb_invariant/orbit_mix.safetensors \\
        --cache runs/inv_cache
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from descpp import Enhancer
from descpp.data.augment import warp_points
from descpp.data.images import limit_side, list_images, read_image
from descpp.eval.hpatches import THRESHOLDS, FeatureCache, pair_accuracy
from descpp.eval.invariance import DEFAULT_CHANGES
from descpp.matching import match
from descpp.methods import Method

WAYS = ("raw", "own", "scale / zoom", "reference frame")


def in_reference_frame(feats: dict, H: np.ndarray, zoom: float, ref_size) -> dict:
    """The zoomed view's features with scales / zoom and keypoints mapped back by H^-1."""
    back = warp_points(np.linalg.inv(H), feats["keypoints"])
    return dict(feats, keypoints=back.astype(np.float32), image_size=np.asarray(ref_size),
                scales=np.asarray(feats["scales"]) / zoom)


def evaluate(enhancer, images: list[Path], n_features: int, cache_dir: Path | None = None,
             seed: int = 0, max_side: int = 640, preset: str = "orb") -> dict[str, list[float]]:
    """MMA@3 per zoom row (in DEFAULT_CHANGES' order) of the raw extractor and the three ways, averaged
    over images."""
    method = Method(preset, preset, n_features=n_features)
    extractor, _ = method.build()
    cache = FeatureCache(cache_dir / f"inv-s{seed}-m{max_side}" if cache_dir else None)
    rows = [(r, c) for r, c in enumerate(DEFAULT_CHANGES) if c.family == "zoom"]
    i3 = THRESHOLDS.index(3)
    acc = {w: np.zeros(len(rows)) for w in WAYS}
    for j, path in enumerate(images):
        img = limit_side(read_image(path), max_side)
        rng = np.random.default_rng([seed, j])  # the invariance table's draws: the changes in order,
        views = [c.apply(img, rng) for c in DEFAULT_CHANGES[:rows[-1][0] + 1]]  # up to the last zoom row
        tag = f"{j:04d}-{path.stem}"
        ref = cache.get(method.raw_cache_key(), tag, "ref", lambda: extractor(img))
        e_ref = enhancer.enhance(ref)["descriptors"]
        for k, (r, change) in enumerate(rows):
            view, H = views[r]
            other = cache.get(method.raw_cache_key(), tag, change.label.replace(" ", "_"), lambda: extractor(view))
            moved = in_reference_frame(other, H, change.value, ref["image_size"])
            scaled = dict(other, scales=moved["scales"])
            pairs = {"raw": (ref["descriptors"], other["descriptors"]),
                     "own": (e_ref, enhancer.enhance(other)["descriptors"]),
                     "scale / zoom": (e_ref, enhancer.enhance(scaled)["descriptors"]),
                     "reference frame": (e_ref, enhancer.enhance(moved)["descriptors"])}
            for way, (d1, d2) in pairs.items():
                _, idxs = match(d1, d2)
                acc[way][k] += pair_accuracy(ref["keypoints"], other["keypoints"], idxs, H)[i3]
    return {"zooms": [c.value for _, c in rows], **{w: (a / len(images)).tolist() for w, a in acc.items()}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("images", type=Path, help="folder of photos (as descpp eval invariance --images)")
    ap.add_argument("--weights", action="append", required=True, help="NAME=FILE ('default': the shipped weights)")
    ap.add_argument("--preset", choices=("orb", "sift"), default="orb")
    ap.add_argument("--n-features", type=int, default=2000)
    ap.add_argument("--cache", type=Path, default=None, help="descpp eval invariance's --cache: reuse its features")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    images = list_images(args.images)
    results = {}
    for spec in args.weights:
        name, _, path = spec.partition("=")
        res = evaluate(Enhancer(args.preset, weights=path, dtype="fp32"), images, args.n_features, args.cache,
                       preset=args.preset)
        results[name] = res
        print(f"{name} ({len(images)} photos, {args.preset.upper()} {args.n_features}), MMA@3 change against raw at zoom "
              + " / ".join(f"{z:g}x" for z in res["zooms"]))
        for way in WAYS[1:]:
            print(f"  {way:16s} " + " / ".join(f"{e - r:+.4f}" for e, r in zip(res[way], res["raw"])))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
