"""HPatches sequences evaluation, D2-Net protocol (SPEC section 7).

For each sequence, image 1 is matched against images 2..6 with mutual nearest neighbours; a match
is correct at threshold t when the matched keypoint of image k lies within t pixels of image 1's
keypoint projected by ``H_1_k``. Per pair: fraction correct (0 without matches); MMA@t: mean over
pairs, overall and per illumination / viewpoint half. All keypoints are in the OpenCV convention.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..data.augment import warp_points
from ..data.hpatches import load_sequences
from ..data.images import read_image
from ..matching import match
from ..methods import Method

THRESHOLDS = tuple(range(1, 11))
SPLITS = ("overall", "illumination", "viewpoint")


def pair_accuracy(kp1: np.ndarray, kp2: np.ndarray, idxs: np.ndarray, H: np.ndarray,
                  thresholds=THRESHOLDS) -> np.ndarray:
    """Fraction of matches ``idxs`` (M, 2) within each threshold: (T,); zeros without matches."""
    if len(idxs) == 0:
        return np.zeros(len(thresholds))
    proj = warp_points(H, kp1[idxs[:, 0]])
    err = np.linalg.norm(proj - kp2[idxs[:, 1]], axis=1)
    err = np.where(np.isfinite(err), err, np.inf)
    return np.array([(err <= t).mean() for t in thresholds])


def mean_matching_accuracy(per_pair: dict[str, list[np.ndarray]]) -> dict[str, list[float]]:
    """MMA curves per split from per-pair accuracies ``{"illumination": [...], "viewpoint": [...]}``."""
    out = {}
    for split in SPLITS:
        rows = per_pair["illumination"] + per_pair["viewpoint"] if split == "overall" else per_pair[split]
        out[split] = np.mean(rows, axis=0).tolist() if rows else [0.0] * len(THRESHOLDS)
    return out


class FeatureCache:
    """Per-image, per-method features as ``.npz`` under ``root/<method key>/<seq>/<k>.npz``."""

    def __init__(self, root: str | Path | None):
        self.root = Path(root) if root else None

    def get(self, key: str | None, seq: str, k: int, compute):
        path = None if (self.root is None or key is None) else self.root / key / seq / f"{k}.npz"
        if path is not None and path.is_file():
            with np.load(path) as z:
                return {name: z[name] for name in z.files}
        feats = compute()
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **{n: np.asarray(v) for n, v in feats.items() if n != "descriptors_raw"})
        return feats


def balanced(seqs: list, limit: int | None) -> list:
    """At most ``limit`` sequences, alternating illumination and viewpoint (name order within
    each) so that a short evaluation still covers both halves."""
    if limit is None or limit >= len(seqs):
        return seqs
    halves = [[s for s in seqs if s.kind == k] for k in ("illumination", "viewpoint")]
    out = []
    while len(out) < limit:
        for h in halves:
            if h and len(out) < limit:
                out.append(h.pop(0))
    return sorted(out, key=lambda s: s.name)


def evaluate(root: str | Path, methods: list[Method], cache_dir: str | Path | None = None,
             progress: bool = True, max_sequences: int | None = None) -> dict:
    """Run the protocol for every method; returns the JSON-ready results dict."""
    from tqdm import tqdm

    seqs = balanced(load_sequences(root), max_sequences)
    cache = FeatureCache(cache_dir)
    results = {"root": str(root), "thresholds": list(THRESHOLDS), "methods": {},
               "n_pairs": {"overall": 5 * len(seqs),
                           "illumination": 5 * sum(s.kind == "illumination" for s in seqs),
                           "viewpoint": 5 * sum(s.kind == "viewpoint" for s in seqs)}}
    for method in methods:
        extractor, enhancer = method.build()
        key, raw_key = method.cache_key(), method.raw_cache_key()
        per_pair = {"illumination": [], "viewpoint": []}
        n_feats, n_matches = [], []
        t0 = time.perf_counter()
        bar = tqdm(seqs, desc=method.name, disable=not progress, leave=False)
        for seq in bar:
            def extract(k):
                path = seq.images[k - 1]
                return extractor(path) if getattr(extractor, "takes_path", False) else extractor(read_image(path))

            def compute(k):  # an enhanced method reuses the raw method's cached features
                if enhancer is None:
                    return extract(k)
                return enhancer.enhance(cache.get(raw_key, seq.name, k, lambda: extract(k)))
            feats = [cache.get(key, seq.name, k, lambda k=k: compute(k)) for k in range(1, 7)]
            n_feats.extend(len(f["keypoints"]) for f in feats)
            for k in range(2, 7):
                _, idxs = match(feats[0]["descriptors"], feats[k - 1]["descriptors"])
                n_matches.append(len(idxs))
                per_pair[seq.kind].append(pair_accuracy(feats[0]["keypoints"], feats[k - 1]["keypoints"],
                                                        idxs, seq.homographies[k - 2]))
        elapsed = time.perf_counter() - t0
        results["methods"][method.name] = {
            "mma": mean_matching_accuracy(per_pair),
            "n_features": float(np.mean(n_feats)) if n_feats else 0.0,
            "n_matches": float(np.mean(n_matches)) if n_matches else 0.0,
            "seconds_per_pair": elapsed / max(1, 5 * len(seqs)),
            "enhanced": method.enhanced,
            "trained": bool(getattr(enhancer, "trained", True)) if enhancer is not None else None,
            "dtype": getattr(enhancer, "dtype", None),  # what the network ran in ("auto" resolved)
        }
    add_relative_gains(results)
    return results


def add_relative_gains(results: dict, baseline: str | None = None, t: int = 5):
    """RG@t of each method over ``baseline`` (default: the raw extractor it enhances), in %."""
    methods = results["methods"]
    i = results["thresholds"].index(t)
    for name, r in methods.items():
        base = baseline or name.split("+")[0]
        if base == name or base not in methods:
            continue
        r["rg_baseline"] = base
        for split in SPLITS:
            ref = methods[base]["mma"][split][i]
            r.setdefault(f"rg{t}", {})[split] = 100.0 * (r["mma"][split][i] - ref) / ref if ref > 0 else None
