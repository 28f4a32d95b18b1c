"""``descpp eval hpatches``, ``descpp data synth-hpatches`` and ``descpp match``."""
from __future__ import annotations

from pathlib import Path

from ..output import emit_results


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
    _network_options(h)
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
    _network_options(v)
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


def _network_options(p):
    """How the enhanced methods' networks run: ``--dtype`` and ``--roll-ensemble``."""
    p.add_argument("--dtype", choices=("auto", "fp32", "bf16", "int8"), default="auto",
                   help="what the enhanced methods' networks run in (default: auto, as an Enhancer)")
    p.add_argument("--roll-ensemble", type=int, default=None, metavar="K",
                   help="enhanced methods average their network over K rolls of the keypoint frame "
                        "(Enhancer(roll_ensemble=K); K times the cost; default: as the weights were trained)")


def _methods(specs, n_features, dtype: str = "auto", roll_ensemble: int | None = None):
    from ..methods import parse_method

    return [parse_method(s, n_features, dtype, roll_ensemble) for s in specs]


def run_hpatches(args) -> int:
    from .hpatches import evaluate
    from .report import markdown_table, plot_mma

    n = args.n_features if args.n_features is not None else None
    methods = _methods(args.method, n, args.dtype, args.roll_ensemble)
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
    emit_results(results, table, args.json, args.markdown, plot_mma, args.plot)
    return 0


def run_invariance(args) -> int:
    import tempfile

    from .invariance import DEFAULT_CHANGES, evaluate_invariance, markdown_table, methods_from_specs, \
        parse_change, plot_invariance

    changes = tuple(parse_change(c) for c in args.change) if args.change else DEFAULT_CHANGES
    methods = methods_from_specs(args.method, args.n_features, args.dtype, args.roll_ensemble)
    with tempfile.TemporaryDirectory() as tmp:
        images = args.images
        if images == "skimage":
            from ..data.images import write_skimage_photos

            images = write_skimage_photos(tmp)
        results = evaluate_invariance(images, methods, changes, seed=args.seed, max_side=args.max_side,
                                      cache_dir=args.cache)
    emit_results(results, markdown_table(results), args.json, args.markdown, plot_invariance, args.plot)
    return 0


def run_distances(args) -> int:
    from .distances import distance_statistics, markdown_table, plot_distances

    methods = _methods(args.method, args.n_features)
    res = distance_statistics(args.root, methods, cache_dir=args.cache, max_sequences=args.max_sequences,
                              window=args.window)
    emit_results(res, markdown_table(res), args.json, args.markdown, plot_distances, args.plot)
    return 0
