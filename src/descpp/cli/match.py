"""``descpp match``: two images, raw or enhanced descriptors, the matches drawn."""
from __future__ import annotations

import json


def register(sub):
    m = sub.add_parser("match", help="match two images and draw the matches")
    m.add_argument("image1")
    m.add_argument("image2")
    m.add_argument("--method", default="orb")
    m.add_argument("--H", default=None, help="ground-truth homography file (image1 -> image2)")
    m.add_argument("--threshold", type=float, default=3.0, help="pixels for a correct match")
    m.add_argument("--n-features", type=int, default=None)
    m.add_argument("--viz", default=None, help="write the visualisation (PNG)")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=run_match)


def run_match(args) -> int:
    import numpy as np

    from ..data.augment import warp_points
    from ..data.images import read_image
    from ..eval.hpatches import pair_accuracy
    from ..eval.viz import draw_matches
    from ..matching import match
    from ..methods import parse_method

    method = parse_method(args.method, args.n_features)
    extractor, enhancer = method.build()
    imgs = [read_image(p) for p in (args.image1, args.image2)]
    feats = [extractor(im) for im in imgs]
    if enhancer is not None:
        feats = [enhancer.enhance(f) for f in feats]
    dists, idxs = match(feats[0]["descriptors"], feats[1]["descriptors"])
    report = {"method": method.name, "n_features": [len(f["keypoints"]) for f in feats],
              "n_matches": int(len(idxs))}
    correct = None
    if args.H:
        H = np.loadtxt(args.H)
        err = np.linalg.norm(warp_points(H, feats[0]["keypoints"][idxs[:, 0]])
                             - feats[1]["keypoints"][idxs[:, 1]], axis=1)
        correct = err <= args.threshold
        report["n_correct"] = int(correct.sum())
        report["precision"] = float(pair_accuracy(feats[0]["keypoints"], feats[1]["keypoints"], idxs, H,
                                                  (args.threshold,))[0])
    if args.viz:
        draw_matches(imgs[0], imgs[1], feats[0]["keypoints"], feats[1]["keypoints"], idxs, correct,
                     args.viz, title=method.name)
    print(json.dumps(report) if args.json else
          " ".join(f"{k}={v}" for k, v in report.items()))
    return 0
