"""Validation and selection: the points of the learning curve, and which of them may ship.

A validation has two parts, both on held-out photographs (``cfg.val``): synthetic HPatches
sequences (one illumination and one viewpoint sequence per photo; the viewpoint half by a camera
orbiting the plane unless ``val_warp`` says otherwise) and the one-change-at-a-time invariance
table of :mod:`descpp.eval.invariance`, optionally also on a second folder
(``cfg.val_invariance_images``: held-out textures, whose roll rows the photographs under-state). A
checkpoint is *eligible* when it loses on neither half (RG@5 >= 0 on illumination and on viewpoint)
and on no invariance row of either table by more than :data:`MAX_ROW_LOSS` MMA@3. The identity
(the raw descriptors) is always a candidate: a checkpoint is kept only when it is eligible and its
overall MMA@5 beats both the identity's and every earlier kept one's.
"""
from __future__ import annotations

from pathlib import Path

# Validation keypoints per image: the evaluation's (ORB-SLAM2-style ORB at 3000, SIFT's default).
VAL_FEATURES = {"orb": 3000, "sift": None}
SELECT_ON = "val_mma5_overall_enh"  # the record key that ranks eligible checkpoints
MAX_ROW_LOSS = 0.01                 # the largest MMA@3 loss against raw allowed on an invariance row


def validate(model, cfg, out: Path, device) -> dict:
    """Validation record of the network ``model`` (see :func:`validate_enhancer`)."""
    from ..api import Enhancer

    return validate_enhancer(Enhancer.from_model(model, device, dtype="auto"), cfg, out)


def validate_enhancer(enhancer, cfg, out: Path, progress: bool = False) -> dict:
    """MMA, relative gains and the invariance table of ``enhancer`` on ``cfg.val``'s photos.

    ``progress`` shows a bar per part (the benchmark's methods, the invariance photos): a full
    validation of one file takes tens of minutes on two CPU cores.

    The benchmark is written once to ``out/val_hpatches`` and raw features are cached under
    ``out/val_cache``. Returns ``val_mma{3,5}_{overall,illumination,viewpoint}_{raw,enh}``,
    ``val_rg{3,5}_<split>`` (in %; None for a split without pairs), with ``cfg.val_invariance``
    ``val_inv_delta3`` (per row), ``val_inv_worst3``, ``val_frame_dependence`` and
    ``val_order_dependence`` (see :func:`~descpp.eval.invariance.frame_dependence` and
    :func:`~descpp.eval.invariance.order_dependence`), with ``cfg.val_invariance_images`` also
    ``val_inv_images_delta3`` and ``val_inv_images_worst3`` (that folder's table), and ``val_eligible``.
    """
    from ..data.hpatches import synthesize
    from ..eval.hpatches import SPLITS, evaluate
    from ..methods import Method

    root = out / "val_hpatches"
    if not root.is_dir():  # written aside and renamed: an interrupted run leaves no partial benchmark
        import shutil

        partial = out / "val_hpatches.partial"
        shutil.rmtree(partial, ignore_errors=True)
        synthesize(cfg.val, partial, seed=cfg.seed, warp=cfg.val_warp)
        partial.rename(root)
    ext = {"orb": "orb", "sift": "sift"}[cfg.preset]
    n = VAL_FEATURES[ext]
    methods = [Method(ext, ext, n_features=n), Method(f"{ext}+descpp", ext, enhancer=enhancer, n_features=n)]
    res = evaluate(root, methods, cache_dir=out / "val_cache", progress=progress,
                   max_sequences=cfg.val_sequences)
    raw, new = res["methods"][ext]["mma"], res["methods"][f"{ext}+descpp"]["mma"]
    record = {}
    for t in (3, 5):
        i = res["thresholds"].index(t)
        for split in SPLITS:
            record[f"val_mma{t}_{split}_raw"] = raw[split][i]
            record[f"val_mma{t}_{split}_enh"] = new[split][i]
            record[f"val_rg{t}_{split}"] = 100.0 * (new[split][i] / raw[split][i] - 1.0) \
                if res["n_pairs"][split] and raw[split][i] else None
    if cfg.val_invariance:
        from ..eval.invariance import evaluate_invariance, worst_delta

        inv = evaluate_invariance(cfg.val, methods, seed=cfg.seed, cache_dir=out / "val_cache",
                                  progress=progress)
        record["val_inv_labels"] = [r["label"] for r in inv["rows"]]
        record["val_inv_delta3"] = inv["methods"][f"{ext}+descpp"]["delta3"]
        record["val_inv_worst3"] = worst_delta(inv, f"{ext}+descpp")
        record["val_frame_dependence"] = inv["methods"][f"{ext}+descpp"]["frame_dependence"]
        record["val_order_dependence"] = inv["methods"][f"{ext}+descpp"]["order_dependence"]
        if cfg.val_invariance_images:
            extra = evaluate_invariance(cfg.val_invariance_images, methods, seed=cfg.seed,
                                        cache_dir=out / "val_cache_invariance_images", progress=progress)
            record["val_inv_images_delta3"] = extra["methods"][f"{ext}+descpp"]["delta3"]
            record["val_inv_images_worst3"] = worst_delta(extra, f"{ext}+descpp")
    record["val_eligible"] = eligible(record)
    return record


def eligible(record: dict) -> bool:
    """Whether a validation record may ship: no loss on either half, none beyond
    :data:`MAX_ROW_LOSS` on a row of either invariance table (those the record has)."""
    halves = [record.get(f"val_rg5_{s}") for s in ("illumination", "viewpoint")]
    if any(h is not None and h < 0 for h in halves):
        return False
    worst = [record.get(k) for k in ("val_inv_worst3", "val_inv_images_worst3")]
    return all(w is None or w >= -MAX_ROW_LOSS for w in worst)


def identity_score(record: dict) -> float:
    """The identity's (raw descriptors') value of :data:`SELECT_ON` in a validation record."""
    return record[SELECT_ON.replace("_enh", "_raw")]


def improves(record: dict, best: float | None) -> bool:
    """Whether ``record`` should replace the kept checkpoint whose score is ``best`` (None: nothing
    kept yet, so the identity is the one to beat)."""
    score = record.get(SELECT_ON)
    if score is None or not record.get("val_eligible", eligible(record)):
        return False
    return score > max(identity_score(record), best if best is not None else float("-inf"))
