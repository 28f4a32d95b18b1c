"""``descpp data``: synthetic benchmarks and scenes, and training photos from Debian packages.

``register`` adds the subcommands to the ``data`` parser (``descpp data synth-stereo`` comes from
:mod:`descpp.slam.cli`)."""
from __future__ import annotations

import json
import re
from pathlib import Path


def register(sub):
    s = sub.add_parser("synth-hpatches", help="write a synthetic benchmark in HPatches' layout")
    s.add_argument("--images", required=True, help="folder of photos")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--max-side", type=int, default=640)
    s.add_argument("--warp", choices=("corners", "orbit"), default="corners",
                   help="viewpoint sequences: corner shifts (default) or a camera orbiting the plane")
    s.set_defaults(func=run_synth)
    sm = sub.add_parser("synth-megadepth", help="render multi-view scenes with depth in MegaDepth's layout")
    sm.add_argument("--images", required=True, help="folder of photos used as textures")
    sm.add_argument("--out", required=True)
    sm.add_argument("--scenes", type=int, default=8)
    sm.add_argument("--views", type=int, default=12)
    sm.add_argument("--size", default="640x480", help="W x H")
    sm.add_argument("--illumination", type=float, default=1.0, help="per-view photometric change, 0..1")
    sm.add_argument("--seed", type=int, default=0)
    sm.set_defaults(func=run_synth_megadepth)
    g = sub.add_parser("gather", help="collect training photos from Debian packages")
    g.add_argument("--out", required=True, help="training folder to fill")
    g.add_argument("--package", action="append", default=None,
                   help="Debian package to read images from, installed (a name) or downloaded (a .deb file from "
                        "`apt-get download NAME`, read without installing); repeatable; default: game/desktop "
                        "artwork, opencv-doc")
    g.add_argument("--val-out", default=None, help="move --val-count held-out validation images here")
    g.add_argument("--val-count", type=int, default=0)
    g.add_argument("--exclude", action="append", default=[],
                   help="folder of evaluation photos to de-duplicate against (scikit-image's always are)")
    g.add_argument("--include", default=None,
                   help="keep only candidate files whose path matches this regular expression")
    g.add_argument("--staging", default=None,
                   help="where .deb archives and the packages' Qt resource bundles (.rcc) are unpacked "
                        "(default: OUT/../staging)")
    g.add_argument("--max-images", type=int, default=None)
    g.add_argument("--min-side", type=int, default=256)
    g.add_argument("--max-side", type=int, default=1024)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=run_gather)


def run_synth(args) -> int:
    from .hpatches import synthesize

    written = synthesize(args.images, args.out, seed=args.seed, max_side=args.max_side, warp=args.warp)
    print(f"wrote {len(written)} sequences to {args.out}")
    return 0


def run_synth_megadepth(args) -> int:
    from .synth_megadepth import synthesize_megadepth

    w, h = (int(v) for v in args.size.lower().split("x"))
    files = synthesize_megadepth(args.images, args.out, args.scenes, args.views, (w, h),
                                 illumination=args.illumination, seed=args.seed)
    print(f"wrote {len(files)} scenes to {args.out} (train with --data megadepth:{args.out})")
    return 0


def run_gather(args) -> int:
    from .gather import DEFAULT_PACKAGES, deb_files, gather, package_files, split_holdout, write_sources

    staging = Path(args.staging) if args.staging else Path(args.out).resolve().parent / "staging"
    package_of = {}
    for spec in args.package or DEFAULT_PACKAGES:
        pkg, owned = deb_files(spec, staging) if spec.endswith(".deb") else (spec, package_files(spec, staging))
        package_of.update({f: pkg for f in owned})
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
