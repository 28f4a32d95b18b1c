"""``descpp eval hpatches``, ``descpp data synth-hpatches`` and ``descpp match``."""
from __future__ import annotations

import json
from pathlib import Path


def register(sub):
    p = sub.add_parser("eval", help="evaluations")
    esub = p.add_subparsers(dest="eval_command", required=True)
    h = esub.add_parser("hpatches", help="MMA on HPatches sequences (D2-Net protocol)")
    h.add_argument("--root", required=True, help="folder in hpatches-sequences-release layout")
    h.add_argument("--method", action="append", required=True,
                   help="orb | orb-opencv | sift | sift-opencv | <extractor>+descpp[:WEIGHTS]; repeatable")
    h.add_argument("--n-features", type=int, default=None,
                   help="keypoints per image (ORB default 3000 here, as the authors' HPatches runs)")
    h.add_argument("--cache", default=None, help="feature cache folder (default ROOT/.descpp_cache)")
    h.add_argument("--no-cache", action="store_true")
    h.add_argument("--json", default=None, help="write results JSON here ('-' for stdout)")
    h.add_argument("--plot", default=None, help="write the three-panel MMA plot (PNG)")
    h.add_argument("--markdown", default=None, help="write the markdown table here")
    h.add_argument("--max-sequences", type=int, default=None)
    h.add_argument("--features", default=None,
                   help="precomputed SuperPoint/ALIKE features: hloc .h5 or a folder of .npz (see docs)")
    h.set_defaults(func=run_hpatches)

    v = esub.add_parser("invariance", help="MMA under one change at a time: zoom, rotation, tilt, photometric")
    v.add_argument("--images", required=True,
                   help="folder of photos, or 'skimage' for scikit-image's bundled photos")
    v.add_argument("--method", action="append", required=True,
                   help="<extractor>+descpp[:WEIGHTS] (its raw extractor is added) or a raw extractor; repeatable")
    v.add_argument("--change", action="append", default=None,
                   help="FAMILY:VALUE, e.g. rotation:90, zoom:2, tilt:60, photometric:1 (repeatable; "
                        "default: zoom 1.4/1.6/2, rotation 30/60/90/180, tilt 20/40/60, photometric 0.5/1)")
    v.add_argument("--n-features", type=int, default=None, help="keypoints per image (ORB default 3000)")
    v.add_argument("--max-side", type=int, default=640)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--cache", default=None, help="raw feature cache folder")
    v.add_argument("--json", default=None, help="write results JSON here ('-' for stdout)")
    v.add_argument("--plot", default=None, help="write one panel per family (PNG)")
    v.add_argument("--markdown", default=None, help="write the markdown table here")
    v.set_defaults(func=run_invariance)

    t = esub.add_parser("distances", help="Hamming distances of true and false ORB matches vs ORB-SLAM2's thresholds")
    t.add_argument("--root", required=True, help="folder in hpatches-sequences-release layout")
    t.add_argument("--method", action="append", required=True, help="orb | orb+descpp[:WEIGHTS]; repeatable")
    t.add_argument("--n-features", type=int, default=2000, help="keypoints per image (ORB-SLAM2's KITTI 2000)")
    t.add_argument("--max-sequences", type=int, default=None)
    t.add_argument("--window", type=float, default=15.0, help="search window radius (pixels)")
    t.add_argument("--cache", default=None, help="raw feature cache folder")
    t.add_argument("--json", default=None, help="write results JSON here ('-' for stdout)")
    t.add_argument("--plot", default=None, help="histograms (PNG)")
    t.add_argument("--markdown", default=None)
    t.set_defaults(func=run_distances)

    d = sub.add_parser("data", help="datasets")
    dsub = d.add_subparsers(dest="data_command", required=True)
    s = dsub.add_parser("synth-hpatches", help="write a synthetic benchmark in HPatches' layout")
    s.add_argument("--images", required=True, help="folder of photos")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--max-side", type=int, default=640)
    s.add_argument("--warp", choices=("corners", "orbit"), default="corners",
                   help="viewpoint sequences: corner shifts (default) or a camera orbiting the plane")
    s.set_defaults(func=run_synth)
    sm = dsub.add_parser("synth-megadepth", help="render multi-view scenes with depth in MegaDepth's layout")
    sm.add_argument("--images", required=True, help="folder of photos used as textures")
    sm.add_argument("--out", required=True)
    sm.add_argument("--scenes", type=int, default=8)
    sm.add_argument("--views", type=int, default=12)
    sm.add_argument("--size", default="640x480", help="W x H")
    sm.add_argument("--illumination", type=float, default=1.0, help="per-view photometric change, 0..1")
    sm.add_argument("--seed", type=int, default=0)
    sm.set_defaults(func=run_synth_megadepth)
    g = dsub.add_parser("gather", help="collect training photos from installed Debian packages")
    g.add_argument("--out", required=True, help="training folder to fill")
    g.add_argument("--package", action="append", default=None,
                   help="Debian package to read images from (repeatable; default: game/desktop artwork, opencv-doc)")
    g.add_argument("--val-out", default=None, help="move --val-count held-out validation images here")
    g.add_argument("--val-count", type=int, default=0)
    g.add_argument("--exclude", action="append", default=[],
                   help="folder of evaluation photos to de-duplicate against (scikit-image's always are)")
    g.add_argument("--include", default=None,
                   help="keep only candidate files whose path matches this regular expression")
    g.add_argument("--staging", default=None,
                   help="where images inside the packages' Qt resource bundles (.rcc) are unpacked "
                        "(default: OUT/../staging)")
    g.add_argument("--max-images", type=int, default=None)
    g.add_argument("--min-side", type=int, default=256)
    g.add_argument("--max-side", type=int, default=1024)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=run_gather)
    from ..slam.cli import register as synth_stereo

    synth_stereo(dsub)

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


def _methods(specs, n_features):
    from ..methods import parse_method

    return [parse_method(s, n_features) for s in specs]


def run_hpatches(args) -> int:
    from .hpatches import evaluate
    from .report import markdown_table, plot_mma

    n = args.n_features if args.n_features is not None else None
    methods = _methods(args.method, n)
    for m in methods:
        if m.n_features is None and m.preset == "orb":
            m.n_features = 3000
        if m.extractor_name in ("superpoint", "alike"):
            if not args.features:
                raise ValueError(f"method {m.name!r} needs --features (precomputed features)")
            m.options = {"features": args.features, "root": args.root}
    cache = None if args.no_cache else (args.cache or Path(args.root) / ".descpp_cache")
    results = evaluate(args.root, methods, cache_dir=cache, max_sequences=args.max_sequences)
    table = markdown_table(results)
    from ..cli import emit_results

    emit_results(results, table, args.json, args.markdown, plot_mma, args.plot)
    return 0


def run_invariance(args) -> int:
    import tempfile

    from .invariance import DEFAULT_CHANGES, evaluate_invariance, markdown_table, methods_from_specs, \
        parse_change, plot_invariance

    changes = tuple(parse_change(c) for c in args.change) if args.change else DEFAULT_CHANGES
    methods = methods_from_specs(args.method, args.n_features)
    with tempfile.TemporaryDirectory() as tmp:
        images = args.images
        if images == "skimage":
            from ..data.images import write_skimage_photos

            images = write_skimage_photos(tmp)
        results = evaluate_invariance(images, methods, changes, seed=args.seed, max_side=args.max_side,
                                      cache_dir=args.cache)
    from ..cli import emit_results

    emit_results(results, markdown_table(results), args.json, args.markdown, plot_invariance, args.plot)
    return 0


def run_distances(args) -> int:
    from .distances import distance_statistics, markdown_table, plot_distances

    methods = _methods(args.method, args.n_features)
    res = distance_statistics(args.root, methods, cache_dir=args.cache, max_sequences=args.max_sequences,
                              window=args.window)
    from ..cli import emit_results

    emit_results(res, markdown_table(res), args.json, args.markdown, plot_distances, args.plot)
    return 0


def run_synth(args) -> int:
    from ..data.hpatches import synthesize

    written = synthesize(args.images, args.out, seed=args.seed, max_side=args.max_side, warp=args.warp)
    print(f"wrote {len(written)} sequences to {args.out}")
    return 0


def run_synth_megadepth(args) -> int:
    from ..data.synth_megadepth import synthesize_megadepth

    w, h = (int(v) for v in args.size.lower().split("x"))
    files = synthesize_megadepth(args.images, args.out, args.scenes, args.views, (w, h),
                                 illumination=args.illumination, seed=args.seed)
    print(f"wrote {len(files)} scenes to {args.out} (train with --data megadepth:{args.out})")
    return 0


def run_gather(args) -> int:
    from ..data.gather import DEFAULT_PACKAGES, gather, package_files, split_holdout, write_sources

    import re
    from pathlib import Path

    staging = Path(args.staging) if args.staging else Path(args.out).resolve().parent / "staging"
    package_of = {f: pkg for pkg in (args.package or DEFAULT_PACKAGES) for f in package_files(pkg, staging)}
    files = sorted(package_of)
    if args.include:
        files = [f for f in files if re.search(args.include, str(f))]
    report = gather(files, args.out, args.min_side, args.max_side, args.max_images, args.exclude,
                    progress=not args.json)
    sources = {name: {"package": package_of[Path(src)], "path": src} for name, src in report.sources.items()}
    write_sources(args.out, sources)
    held = split_holdout(args.out, args.val_out, args.val_count, args.seed) if args.val_out else []
    if held:
        write_sources(args.val_out, {p.name: sources[p.name] for p in held if p.name in sources})
    summary = {"candidates": len(files), "kept": len(report.kept) - len(held), "validation": len(held),
               "skipped": report.skipped, "out": args.out, "val_out": args.val_out}
    print(json.dumps(summary) if args.json else
          f"kept {summary['kept']} training images in {args.out}"
          + (f", {len(held)} held out in {args.val_out}" if held else "") + f"; skipped {report.skipped}")
    return 0


def run_match(args) -> int:
    import numpy as np

    from ..data.images import read_image
    from ..matching import match
    from .hpatches import pair_accuracy
    from .viz import draw_matches

    method = _methods([args.method], args.n_features)[0]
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
        from ..data.augment import warp_points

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
