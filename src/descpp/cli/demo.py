"""``descpp demo``: raw ORB and SIFT against ORB / SIFT + Desc++ (shipped weights) on a synthetic
HPatches built from photos that ship with scikit-image (never used for training)."""
from __future__ import annotations

import json
from pathlib import Path


def register(sub):
    p = sub.add_parser("demo", help="before/after comparison on built-in photos")
    p.add_argument("--out", default="descpp_demo", help="working folder (benchmark, cache, outputs)")
    p.add_argument("--no-sift", action="store_true",
                   help="ORB only (SIFT needs pycolmap, the 'sift' extra; skipped without it)")
    p.add_argument("--n-features", type=int, default=None)
    p.add_argument("--dtype", choices=("auto", "fp32", "bf16", "int8"), default="auto",
                   help="what the Desc++ networks run in (default: auto, as an Enhancer)")
    p.add_argument("--json", action="store_true", help="print the results JSON")
    p.set_defaults(func=run)


def _with_sift(args) -> bool:
    if args.no_sift:
        return False
    try:
        import pycolmap  # noqa: F401  (only whether it imports)
    except ImportError:
        print("pycolmap is not installed (pip install 'descpp[sift]'): showing ORB only")
        return False
    return True


def run(args) -> int:
    import warnings

    from ..data.hpatches import synthesize
    from ..data.images import write_skimage_photos
    from ..eval.hpatches import evaluate
    from ..eval.report import markdown_table, plot_mma
    from ..methods import parse_method
    from ..weights import default_weights_path

    out = Path(args.out)
    root = out / "synth-hpatches"
    if not root.is_dir():
        photos = write_skimage_photos(out / "photos")
        synthesize(photos[0].parent, root, seed=0)
    specs = ["orb", "orb+descpp"] + (["sift", "sift+descpp"] if _with_sift(args) else [])
    methods = [parse_method(s, args.n_features, args.dtype) for s in specs]
    for m in methods:
        if m.n_features is None and m.preset == "orb":
            m.n_features = 3000
    untrained = sorted({m.preset for m in methods if m.enhanced and default_weights_path(m.preset) is None})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = evaluate(root, methods, cache_dir=out / "cache")
    (out / "results.json").write_text(json.dumps(results, indent=2))
    plot_mma(results, out / "mma.png")
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"Synthetic HPatches from scikit-image photos: {results['n_pairs']['overall']} pairs "
          f"({results['n_pairs']['illumination']} illumination, {results['n_pairs']['viewpoint']} viewpoint)")
    print(markdown_table(results))
    if untrained:
        print(f"NOTE: no shipped weights for {', '.join(untrained)} in this version: "
              "those Desc++ rows run the untrained network, which returns the raw descriptors unchanged.")
    print(f"plot: {out / 'mma.png'}  results: {out / 'results.json'}")
    return 0
