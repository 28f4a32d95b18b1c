"""What does an ORB or SIFT network lose under zoom or roll: which part of the keypoint frame?

On the zoom (or rotation) rows of ``descpp eval invariance`` (the same photos, views and cached raw
features), the changed view's keypoints are enhanced several ways and matched (mutual nearest
neighbour) against the enhanced photo:

- ``own``: as any user runs it (the invariance table's figure);
- zoom rows, ``scale / zoom``: its scale column divided by the zoom, the scale the photo gives the same
  points;
- rotation rows, ``reference order``: its rows in the Z-order of its keypoints mapped back into the
  photo (the order the photo gives the same points), every input as detected;
- ``reference frame``: its positions mapped back into the photo through the inverse of the
  ground-truth homography (and the Z-order of those positions); on zoom rows also the scales / zoom,
  on rotation rows the orientations stay as detected;
- zoom rows, ``covisible context``: the photo's keypoints that the zoomed view also sees enhanced with
  only each other as context (the others as run), the zoomed view as run: what the photo's wider
  context costs; ``covisible + frame`` does both, what is left is the views' own content.

Zoom rows also count, per pair, the mutual matches and the correct ones (within 3 px) of ``raw`` and
``own``, and their MMA@3 with only the photo's covisible keypoints matched (``counts``): what the
keypoints without a counterpart add to the matches; and the mutual matches of the photo's keypoints
outside the zoomed view, with how many of them pair it with a zoomed-view keypoint that raw matched to
nothing (``outside matches``, ``outside, new in the view``): where those wrong matches come from.

The oracles need the ground truth: a diagnosis, not a method. What ``reference frame`` wins back is
what the network loses by reading the changed view's frame.

    python scripts/zoom_oracle.py runs/val16 --weights m=campaign/orb_invariant/orbit_mix.safetensors \\
        --cache runs/inv_cache [--family rotation]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from descpp import Enhancer
from descpp.binary import pack_bits
from descpp.data.augment import warp_points
from descpp.data.images import limit_side, list_images, read_image
from descpp.eval.hpatches import THRESHOLDS, FeatureCache, pair_accuracy
from descpp.eval.invariance import DEFAULT_CHANGES
from descpp.inputs import reorder_rows
from descpp.matching import match
from descpp.methods import Method
from descpp.zorder import zorder_permutation

WAYS = {"zoom": ("raw", "own", "scale / zoom", "reference frame", "covisible context", "covisible + frame"),
        "rotation": ("raw", "own", "reference order", "reference frame")}


def in_reference_frame(feats: dict, H: np.ndarray, zoom: float, ref_size) -> dict:
    """The changed view's features with keypoints mapped back by H^-1 and scales / zoom (1 for a roll).
    Keypoints a roll's corners map off the photo are moved onto its border (they have no match there)."""
    w, h = np.asarray(ref_size, np.float64)
    back = np.clip(warp_points(np.linalg.inv(H), feats["keypoints"]), 0, [w - 1, h - 1])
    return dict(feats, keypoints=back.astype(np.float32), image_size=np.asarray(ref_size),
                scales=np.asarray(feats["scales"]) / zoom)


def with_covisible_context(enhancer, ref: dict, e_ref: np.ndarray, H: np.ndarray, size) -> np.ndarray:
    """``e_ref`` (the photo's enhanced descriptors) with the rows of the keypoints that H maps inside the
    other view (``size`` = its (W, H)) replaced by their enhancement with only each other as context."""
    inside = covisible_rows(ref, H, size)
    out = e_ref.copy()
    if len(inside):
        sub = {k: (np.asarray(v)[inside] if k != "image_size" else v) for k, v in ref.items()}
        out[inside] = enhancer.enhance(sub)["descriptors"]
    return out


def covisible_rows(ref: dict, H: np.ndarray, size) -> np.ndarray:
    """Indices of the photo's keypoints that H maps inside the other view (``size`` = its (W, H))."""
    w, h = np.asarray(size, np.float64)
    p = warp_points(H, ref["keypoints"])
    return np.flatnonzero((p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h))


def correct_counts(idxs: np.ndarray, kp1, kp2, H: np.ndarray) -> tuple[int, int]:
    """How many (K, 2) matches ``idxs`` of ``kp1`` rows to ``kp2`` rows there are, and how many lie within
    3 px of the truth H (:func:`pair_accuracy`'s fraction, as a count)."""
    return len(idxs), int(round(pair_accuracy(kp1, kp2, idxs, H, thresholds=(3,))[0] * len(idxs)))


def covisible_counts(d1, d2, kp1, kp2, H: np.ndarray, rows: np.ndarray) -> tuple[int, int]:
    """Mutual matches of ``d1[rows]`` alone against ``d2`` (the other rows take no part) and how many are
    correct."""
    _, idxs = match(np.asarray(d1)[rows], np.asarray(d2))
    idxs = idxs.reshape(-1, 2)
    return correct_counts(np.stack([rows[idxs[:, 0]], idxs[:, 1]], 1), kp1, kp2, H)


def outside_matches(idxs: np.ndarray, outside: np.ndarray, raw_matched: np.ndarray) -> tuple[int, int]:
    """Of the (K, 2) mutual matches ``idxs``, those whose first row is in ``outside``, and how many of
    them take a second row outside ``raw_matched`` (the rows raw's mutual matches use)."""
    out = idxs[np.isin(idxs[:, 0], outside)]
    return len(out), int((~np.isin(out[:, 1], raw_matched)).sum())


def in_reference_order(enhancer, feats: dict, H: np.ndarray) -> np.ndarray:
    """Enhanced descriptors of ``feats`` (caller's row order, the caller's format) computed with the
    network's rows in the Z-order of the keypoints mapped back by H^-1; every input as detected."""
    desc, geo, perm = enhancer.prepare(feats)
    back = warp_points(np.linalg.inv(H), feats["keypoints"])
    order = zorder_permutation(back - back.min(0)) if len(back) else np.zeros(0, np.int64)
    out = np.empty((len(order), enhancer.config.descriptor_dim), np.float32)
    out[order] = enhancer.run(*reorder_rows(desc, geo, perm, order))
    return pack_bits(out) if enhancer.config.binary else out


def evaluate(enhancer, images: list[Path], n_features: int, cache_dir: Path | None = None,
             seed: int = 0, max_side: int = 640, preset: str = "orb", family: str = "zoom") -> dict[str, list[float]]:
    """MMA@3 per ``family`` row (zoom or rotation, in DEFAULT_CHANGES' order) of the raw extractor and
    the family's ways (:data:`WAYS`), averaged over images; ``zooms`` or ``angles`` lists the rows' values."""
    method = Method(preset, preset, n_features=n_features)
    extractor, _ = method.build()
    cache = FeatureCache(cache_dir / f"inv-s{seed}-m{max_side}" if cache_dir else None)
    rows = [(r, c) for r, c in enumerate(DEFAULT_CHANGES) if c.family == family]
    i3 = THRESHOLDS.index(3)
    acc = {w: np.zeros(len(rows)) for w in WAYS[family]}
    # per row: [matches, correct, covisible-only matches, covisible-only correct, covisible-only MMA@3 sum,
    # matches of the rows outside the view, those of them with a zoomed-view row raw left unmatched]
    counts = {w: np.zeros((len(rows), 7)) for w in ("raw", "own")}
    for j, path in enumerate(images):
        img = limit_side(read_image(path), max_side)
        rng = np.random.default_rng([seed, j])  # the invariance table's draws: the changes in order,
        views = [c.apply(img, rng) for c in DEFAULT_CHANGES[:rows[-1][0] + 1]]  # up to the family's last row
        tag = f"{j:04d}-{path.stem}"
        ref = cache.get(method.raw_cache_key(), tag, "ref", lambda: extractor(img))
        e_ref = enhancer.enhance(ref)["descriptors"]
        for k, (r, change) in enumerate(rows):
            view, H = views[r]
            other = cache.get(method.raw_cache_key(), tag, change.label.replace(" ", "_"), lambda: extractor(view))
            zoom = change.value if family == "zoom" else 1.0
            moved = in_reference_frame(other, H, zoom, ref["image_size"])
            pairs = {"raw": (ref["descriptors"], other["descriptors"]),
                     "own": (e_ref, enhancer.enhance(other)["descriptors"]),
                     "reference frame": (e_ref, enhancer.enhance(moved)["descriptors"])}
            if family == "zoom":
                pairs["scale / zoom"] = (e_ref, enhancer.enhance(dict(other, scales=moved["scales"]))["descriptors"])
                e_cov = with_covisible_context(enhancer, ref, e_ref, H, other["image_size"])
                pairs["covisible context"] = (e_cov, pairs["own"][1])
                pairs["covisible + frame"] = (e_cov, pairs["reference frame"][1])
            else:
                pairs["reference order"] = (e_ref, in_reference_order(enhancer, other, H))
            full = {}
            for way, (d1, d2) in pairs.items():
                full[way] = match(d1, d2)[1].reshape(-1, 2)
                acc[way][k] += pair_accuracy(ref["keypoints"], other["keypoints"], full[way], H)[i3]
            if family == "zoom":
                inside = covisible_rows(ref, H, other["image_size"])
                outside = np.setdiff1d(np.arange(len(ref["keypoints"])), inside)
                kps = ref["keypoints"], other["keypoints"], H
                for way in counts:
                    n_cov, c_cov = covisible_counts(*pairs[way], *kps, inside)
                    counts[way][k] += (*correct_counts(full[way], *kps), n_cov, c_cov, c_cov / max(n_cov, 1),
                                       *outside_matches(full[way], outside, full["raw"][:, 1]))
    key = "zooms" if family == "zoom" else "angles"
    out = {key: [c.value for _, c in rows], **{w: (a / len(images)).tolist() for w, a in acc.items()}}
    if family == "zoom":
        names = ("matches", "correct", "covisible matches", "covisible correct", "covisible MMA@3", "outside matches",
                 "outside, new in the view")
        out["counts"] = {w: {n: (c[:, i] / len(images)).tolist() for i, n in enumerate(names)} for w, c in counts.items()}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("images", type=Path, help="folder of photos (as descpp eval invariance --images)")
    ap.add_argument("--weights", action="append", required=True, help="NAME=FILE ('default': the shipped weights)")
    ap.add_argument("--preset", choices=("orb", "sift"), default="orb")
    ap.add_argument("--family", choices=tuple(WAYS), default="zoom", help="the invariance rows to diagnose")
    ap.add_argument("--n-features", type=int, default=2000)
    ap.add_argument("--cache", type=Path, default=None, help="descpp eval invariance's --cache: reuse its features")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    images = list_images(args.images)
    results = {}
    for spec in args.weights:
        name, _, path = spec.partition("=")
        res = evaluate(Enhancer(args.preset, weights=path, dtype="fp32"), images, args.n_features, args.cache,
                       preset=args.preset, family=args.family)
        results[name] = res
        unit = "x" if args.family == "zoom" else " deg"
        print(f"{name} ({len(images)} photos, {args.preset.upper()} {args.n_features}), MMA@3 change against raw at "
              f"{args.family} " + " / ".join(f"{v:g}{unit}" for v in res["zooms" if args.family == "zoom" else "angles"]))
        for way in WAYS[args.family][1:]:
            print(f"  {way:16s} " + " / ".join(f"{e - r:+.4f}" for e, r in zip(res[way], res["raw"])))
        if "counts" in res:
            raw, own = res["counts"]["raw"], res["counts"]["own"]
            print("  a pair, raw -> as run: " + " / ".join(
                f"matches {raw['matches'][i]:.0f} -> {own['matches'][i]:.0f}, correct {raw['correct'][i]:.0f} -> "
                f"{own['correct'][i]:.0f}, covisible rows only MMA@3 {own['covisible MMA@3'][i] - raw['covisible MMA@3'][i]:+.4f}"
                for i in range(len(raw["matches"]))))
            print("  outside the view: matches raw -> as run, of them with a row raw left unmatched: " + " / ".join(
                f"{raw['outside matches'][i]:.0f} -> {own['outside matches'][i]:.0f} ({own['outside, new in the view'][i]:.0f})"
                for i in range(len(raw["matches"]))))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
