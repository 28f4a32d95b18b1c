"""Per-epoch validation: the points of the learning curve."""
from __future__ import annotations

from pathlib import Path

# Validation keypoints per image: the evaluation's (ORB-SLAM2-style ORB at 3000, SIFT's default).
VAL_FEATURES = {"orb": 3000, "sift": None}
SELECT_ON = "val_mma5_overall_enh"  # the record key that picks best.safetensors


def validate(model, cfg, out: Path, device) -> dict:
    """MMA and relative gain of ``model`` on synthetic HPatches from ``cfg.val``'s photos.

    The benchmark is written once to ``out/val_hpatches`` and the raw features cached in
    ``out/val_cache``. Returns ``val_mma{3,5}_{overall,illumination,viewpoint}_{raw,enh}`` and
    ``val_rg{3,5}_<split>`` (in %; None for a split without pairs).
    """
    from ..api import Enhancer
    from ..data.hpatches import synthesize
    from ..eval.hpatches import SPLITS, evaluate
    from ..methods import Method

    root = out / "val_hpatches"
    if not root.is_dir():
        synthesize(cfg.val, root, seed=cfg.seed)
    enh = Enhancer.from_model(model, device, dtype="auto")
    ext = {"orb": "orb", "sift": "sift"}[cfg.preset]
    n = VAL_FEATURES[ext]
    res = evaluate(root, [Method(ext, ext, n_features=n), Method(f"{ext}+descpp", ext, enhancer=enh, n_features=n)],
                   cache_dir=out / "val_cache", progress=False, max_sequences=cfg.val_sequences)
    raw, new = res["methods"][ext]["mma"], res["methods"][f"{ext}+descpp"]["mma"]
    record = {}
    for t in (3, 5):
        i = res["thresholds"].index(t)
        for split in SPLITS:
            record[f"val_mma{t}_{split}_raw"] = raw[split][i]
            record[f"val_mma{t}_{split}_enh"] = new[split][i]
            record[f"val_rg{t}_{split}"] = 100.0 * (new[split][i] / raw[split][i] - 1.0) \
                if res["n_pairs"][split] and raw[split][i] else None
    return record
