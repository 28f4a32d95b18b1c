"""Do the training objective and the evaluation agree on the same pairs?

For training-style pairs drawn from a folder of held-out photos (random crop, orbit warp or a
photometric-only change, ORB-SLAM2-style ORB), prints per set of weights the per-anchor AP that the
loss optimises (enhanced over raw) and the mutual-nearest-neighbour MMA@3 that the evaluation counts,
on the illumination and viewpoint pairs separately:

    python scripts/objective_vs_matching.py --images runs/pool/val_photos --pairs 120 \
        --weights raw=none --weights segment1=campaign/orb_invariant/segment1.safetensors

(``none`` is the identity: raw ORB.) Writes the per-pair records to ``--json`` when given.
"""
from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from descpp import Enhancer
from descpp.data.augment import warp_points
from descpp.data.homography_pairs import HomographyPairs, PairOptions
from descpp.matching import match
from descpp.train.config import TrainConfig
from descpp.train.objective import pair_inputs, pair_objective


def mma3(pair, fa, fb) -> tuple[float, int]:
    """Fraction and number of mutual nearest-neighbour matches within 3 px of the true position."""
    _, idx = match(fa["descriptors"], fb["descriptors"])
    if not len(idx):
        return 0.0, 0
    err = np.linalg.norm(warp_points(pair.H, pair.feats_a["keypoints"][idx[:, 0]])
                         - pair.feats_b["keypoints"][idx[:, 1]], axis=1)
    return float((err <= 3).mean()), int((err <= 3).sum())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--images", required=True)
    ap.add_argument("--weights", action="append", required=True, metavar="NAME=FILE|none|default")
    ap.add_argument("--pairs", type=int, default=120)
    ap.add_argument("--crop", type=int, default=384)
    ap.add_argument("--max-keypoints", type=int, default=1024)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    opts = PairOptions(args.crop, args.max_keypoints, "orb", identity_fraction=0.33, warp="orbit",
                       clean_reference=True)
    pairs = HomographyPairs(args.images, opts, seed=args.seed)
    cfg = TrainConfig(loss_bins=40, bf16=False)
    enhancers = {}
    for spec in args.weights:
        name, _, w = spec.partition("=")
        enhancers[name] = Enhancer("orb", weights=None if w == "none" else w, device="cpu", dtype="fp32")
    rows = []
    for i in range(args.pairs):
        pair = pairs.get(i)
        views = pair_inputs(pair, next(iter(enhancers.values())).config)
        anchors = max(len(views[2].anchors) + len(views[3].anchors), 1)
        row = {"kind": "illumination" if np.allclose(pair.H, np.eye(3)) else "viewpoint"}
        for name, enh in enhancers.items():
            with torch.no_grad():
                _, stats = pair_objective(enh.model.eval(), views, cfg, torch.device("cpu"))
            mma, correct = mma3(pair, enh.enhance(pair.feats_a), enh.enhance(pair.feats_b))
            row[name] = {"ap": stats["ap"] / anchors, "ap_raw": stats["ap_orig"] / anchors, "mma3": mma,
                         "correct": correct}
        rows.append(row)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f)
    for kind in ("illumination", "viewpoint"):
        sel = [r for r in rows if r["kind"] == kind]
        if not sel:
            continue
        raw_ap = np.mean([r[next(iter(enhancers))]["ap_raw"] for r in sel])
        print(f"{kind}: {len(sel)} pairs, raw AP {raw_ap:.4f}")
        for name in enhancers:
            ap_ = np.mean([r[name]["ap"] for r in sel])
            print(f"  {name:12s} AP ratio {ap_ / raw_ap:.3f}  MMA@3 {np.mean([r[name]['mma3'] for r in sel]):.4f}  "
                  f"correct mutual matches {np.mean([r[name]['correct'] for r in sel]):.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
