"""Hamming distances of true and false ORB matches, next to ORB-SLAM2's matching thresholds.

ORB-SLAM2 accepts a match when the best Hamming distance is under a fixed threshold (``TH_HIGH``
100 when tracking by projection, ``TH_LOW`` 50 for bag-of-words and triangulation searches) and,
in most searches, when it is clearly better than the second best (``mfNNratio``: 0.9 tracking by
projection, 0.75 relocalisation and bag-of-words, 0.6 initialisation). Enhanced descriptors keep
the format but not necessarily the distance scale, so these checks are measured, not assumed:
for every keypoint of image 1 whose projection into image k has a keypoint within
``radius_true`` pixels, the distance to that keypoint (the true match) and to the closest other
keypoint inside the search window (``window`` pixels around the projection, as a projection
search would see it).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.augment import warp_points
from ..data.hpatches import load_sequences
from ..data.images import read_image
from ..matching import hamming_distances
from ..methods import Method
from .hpatches import FeatureCache, balanced

TH_LOW, TH_HIGH = 50, 100
RATIOS = (0.6, 0.75, 0.9)


def distance_samples(kp1, d1, kp2, d2, H, radius_true: float = 3.0, window: float = 15.0):
    """(true, nearest false in the window) distances for the keypoints of image 1 with a true
    match in image 2: two (M,) int arrays; the false distance is 256 + 1 where the window holds
    no other keypoint."""
    if len(kp1) == 0 or len(kp2) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    proj = warp_points(H, kp1)
    ok = np.isfinite(proj).all(1)
    proj, d1 = proj[ok], d1[ok]
    geo = np.linalg.norm(proj[:, None, :] - kp2[None, :, :], axis=2)  # (M1, M2) pixels
    nearest = geo.argmin(1)
    has_true = geo[np.arange(len(proj)), nearest] <= radius_true
    dist = hamming_distances(d1[has_true], d2).astype(np.int64)
    true = dist[np.arange(len(dist)), nearest[has_true]]
    in_window = geo[has_true] <= window
    in_window[np.arange(len(dist)), nearest[has_true]] = False
    false = np.where(in_window, dist, 257).min(1)
    return true, false


def distance_statistics(root: str | Path, methods: list[Method], cache_dir=None, max_sequences: int | None = None,
                        radius_true: float = 3.0, window: float = 15.0, progress: bool = True) -> dict:
    """Per method and split: the distance samples' summary against ORB-SLAM2's thresholds."""
    from tqdm import tqdm

    seqs = balanced(load_sequences(root), max_sequences)
    cache = FeatureCache(cache_dir)
    out = {"root": str(root), "radius_true": radius_true, "window": window, "th_low": TH_LOW,
           "th_high": TH_HIGH, "methods": {}}
    for method in methods:
        if method.preset != "orb":
            raise ValueError(f"ORB-SLAM2's thresholds are for binary ORB descriptors; {method.name!r} is not ORB")
        extractor, enhancer = method.build()
        raw_key = method.raw_cache_key()
        samples = {"illumination": ([], []), "viewpoint": ([], [])}
        for seq in tqdm(seqs, desc=method.name, disable=not progress, leave=False):
            def feats(k):
                raw = cache.get(raw_key, seq.name, k, lambda: extractor(read_image(seq.images[k - 1])))
                return raw if enhancer is None else enhancer.enhance(raw)
            f1 = feats(1)
            for k in range(2, 7):
                fk = feats(k)
                t, f = distance_samples(f1["keypoints"], f1["descriptors"], fk["keypoints"], fk["descriptors"],
                                        seq.homographies[k - 2], radius_true, window)
                samples[seq.kind][0].append(t)
                samples[seq.kind][1].append(f)
        entry = {}
        for split in ("overall", "illumination", "viewpoint"):
            kinds = ("illumination", "viewpoint") if split == "overall" else (split,)
            t = np.concatenate([x for kind in kinds for x in samples[kind][0]] or [np.zeros(0, np.int64)])
            f = np.concatenate([x for kind in kinds for x in samples[kind][1]] or [np.zeros(0, np.int64)])
            entry[split] = summarise(t, f)
        entry["histogram_true"] = np.bincount(np.concatenate(
            [x for kind in samples for x in samples[kind][0]] or [np.zeros(0, np.int64)]), minlength=258).tolist()
        entry["histogram_false"] = np.bincount(np.concatenate(
            [x for kind in samples for x in samples[kind][1]] or [np.zeros(0, np.int64)]), minlength=258).tolist()
        out["methods"][method.name] = entry
    return out


def summarise(true: np.ndarray, false: np.ndarray) -> dict:
    """Shares of true matches under each threshold, of windows whose nearest false candidate is under
    it, and of true matches that win the window and pass each ratio test."""
    n = len(true)
    if n == 0:
        return {"samples": 0}
    has_false = false <= 256
    wins = true < false
    res = {"samples": int(n), "true_median": float(np.median(true)),
           "false_median": float(np.median(false[has_false])) if has_false.any() else None,
           "true_under_th_low": float((true <= TH_LOW).mean()), "true_under_th_high": float((true <= TH_HIGH).mean()),
           "false_under_th_low": float((false[has_false] <= TH_LOW).mean()) if has_false.any() else None,
           "false_under_th_high": float((false[has_false] <= TH_HIGH).mean()) if has_false.any() else None,
           "true_wins_window": float(wins.mean())}
    for r in RATIOS:
        # ORB-SLAM2 keeps the best when best < ratio * second (second: the window's false candidate).
        res[f"accepted_th_high_ratio{r}"] = float((wins & (true <= TH_HIGH) & (true < r * false)).mean())
    return res


def markdown_table(res: dict, split: str = "overall") -> str:
    cols = ("true_median", "false_median", "true_under_th_low", "true_under_th_high", "false_under_th_high",
            "true_wins_window", "accepted_th_high_ratio0.9", "accepted_th_high_ratio0.75", "accepted_th_high_ratio0.6")
    head = ("| method | true d median | false d median | true ≤ 50 | true ≤ 100 | false ≤ 100 | true wins window "
            "| accepted (≤ 100, ratio 0.9 / 0.75 / 0.6) |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for name, e in res["methods"].items():
        s = e[split]
        if not s.get("samples"):
            lines.append(f"| {name} | - | - | - | - | - | - | - |")
            continue
        v = [s[c] for c in cols]
        lines.append(f"| {name} | {v[0]:.0f} | {v[1]:.0f} | {v[2]:.1%} | {v[3]:.1%} | {v[4]:.1%} | {v[5]:.1%} | "
                     f"{v[6]:.1%} / {v[7]:.1%} / {v[8]:.1%} |")
    return "\n".join(lines)


def plot_distances(res: dict, out: str | Path):
    """Histograms of true and nearest-false distances per method, with TH_LOW and TH_HIGH marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(res["methods"])
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.4), sharey=True, squeeze=False)
    for ax, name in zip(axes[0], names):
        e = res["methods"][name]
        for key, label in (("histogram_true", "true match"), ("histogram_false", "nearest false (window)")):
            h = np.asarray(e[key][:257], float)
            ax.plot(np.arange(257), h / max(h.sum(), 1), label=label)
        for th in (TH_LOW, TH_HIGH):
            ax.axvline(th, color="k", ls=":", lw=1)
        ax.set_title(name)
        ax.set_xlabel("Hamming distance (bits)")
        ax.set_xlim(0, 160)
    axes[0][0].set_ylabel("share")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
