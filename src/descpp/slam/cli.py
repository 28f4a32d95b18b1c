"""``descpp data synth-stereo``, ``descpp slam eval | orbslam2`` and ``descpp vocab build``."""
from __future__ import annotations


def register_data(sub):
    from .synth import SCENES

    p = sub.add_parser("synth-stereo", help="render a rectified stereo sequence with exact ground truth")
    p.add_argument("--images", required=True, help="folder of photos used as textures")
    p.add_argument("--out", required=True)
    p.add_argument("--scene", choices=SCENES, default="corridor")
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--illumination", type=float, default=0.0, help="strength of lighting changes over time (0-1)")
    p.add_argument("--low-texture", action="store_true", help="a corridor stretch with nearly flat walls")
    p.add_argument("--noise", type=float, default=1.0, help="sensor noise (grey levels)")
    p.add_argument("--motion-blur", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_synth)


def run_synth(args) -> int:
    from .synth import synthesize_stereo

    out = synthesize_stereo(args.images, args.out, args.scene, args.frames, illumination=args.illumination,
                            low_texture=args.low_texture, noise=args.noise, motion_blur=args.motion_blur,
                            seed=args.seed)
    import numpy as np

    tex = np.loadtxt(out / "texture.txt", ndmin=2)
    weak = int((tex[:, 0] < 100).sum())
    print(f"wrote {args.frames} stereo frames to {out} (KITTI layout); texture per frame (texture.txt): "
          f"FAST corners min {tex[:, 0].min():.0f} / median {np.median(tex[:, 0]):.0f}, "
          f"{weak} frame(s) under 100 corners" + (" (--low-texture stretch)" if args.low_texture else ""))
    return 0


def register(sub):
    s = sub.add_parser("slam", help="stereo VO evaluation")
    ssub = s.add_subparsers(dest="slam_command", required=True)
    e = ssub.add_parser("eval", help="ATE RMSE and TMP of raw vs enhanced ORB in the stereo VO")
    e.add_argument("--sequence", action="append", required=True, help="EuRoC or KITTI-layout folder; repeatable")
    e.add_argument("--method", action="append", required=True, help="orb | orb+descpp[:WEIGHTS]; repeatable")
    e.add_argument("--runs", type=int, default=5, help="runs per method (seeded sensor noise)")
    e.add_argument("--noise", type=float, default=2.0, help="grey-level sensor noise that varies with the seed")
    e.add_argument("--n-features", type=int, default=1000)
    e.add_argument("--max-frames", type=int, default=None)
    e.add_argument("--json", default=None)
    e.add_argument("--plot", default=None, help="trajectories and TMP over time (PNG)")
    e.add_argument("--tum-dir", default=None, help="write each run's trajectory in TUM format here")
    e.set_defaults(func=run_eval)
    o = ssub.add_parser("orbslam2", help="the real ORB-SLAM2 (stereo, headless) with raw vs enhanced ORB")
    o.add_argument("--sequence", action="append", required=True, help="KITTI-layout sequence folder; repeatable")
    o.add_argument("--method", action="append", required=True, help="orb | orb+descpp[:WEIGHTS]; repeatable")
    o.add_argument("--vocabulary", action="append", required=True, metavar="METHOD=FILE",
                   help="the DBoW2 text vocabulary each method runs with (descpp vocab build); repeatable")
    o.add_argument("--runs", type=int, default=3)
    o.add_argument("--binary", default=None,
                   help="stereo_kitti built by integrations/orbslam/orbslam2/build.sh "
                        "(default: $DESCPP_ORBSLAM2_BUILD/bin, else ~/.cache/descpp/orbslam2/bin)")
    o.add_argument("--n-features", type=int, default=2000, help="ORBextractor.nFeatures (ORB-SLAM2's KITTI value)")
    o.add_argument("--work", default="orbslam2_runs", help="settings, exported model and each run's logs")
    o.add_argument("--timeout", type=float, default=1800.0, help="seconds a run may take")
    o.add_argument("--dtype", choices=("fp32", "int8"), default="fp32",
                   help="what the enhanced methods' exported network runs in (int8: quantised linear layers)")
    o.add_argument("--json", default=None)
    o.set_defaults(func=run_orbslam2)


def run_eval(args) -> int:
    import json
    from pathlib import Path

    from .evaluate import evaluate_sequences, plot_runs, summary_table

    res = evaluate_sequences(args.sequence, args.method, runs=args.runs, noise=args.noise,
                             n_features=args.n_features, max_frames=args.max_frames, tum_dir=args.tum_dir)
    print(summary_table(res))
    if args.json:
        Path(args.json).write_text(json.dumps({k: v for k, v in res.items() if k != "_traj"}, indent=2))
    if args.plot:
        plot_runs(res, args.plot)
    return 0


def default_orbslam2_binary():
    import os
    from pathlib import Path

    root = os.environ.get("DESCPP_ORBSLAM2_BUILD") or Path.home() / ".cache" / "descpp" / "orbslam2"
    return Path(root) / "bin" / "stereo_kitti"


def run_orbslam2(args) -> int:
    import json
    from pathlib import Path

    from .evaluate import summary_table
    from .orbslam2 import ORBSLAM2Settings, evaluate_orbslam2

    binary = Path(args.binary) if args.binary else default_orbslam2_binary()
    if not binary.is_file():
        raise FileNotFoundError(f"ORB-SLAM2 is not built at {binary}: run bash integrations/orbslam/orbslam2/build.sh"
                                " (or pass --binary)")
    vocabularies = {}
    for item in args.vocabulary:
        method, eq, path = item.partition("=")
        if not eq or not path:
            raise ValueError(f"--vocabulary takes METHOD=FILE, got {item!r}")
        if not Path(path).is_file():
            raise FileNotFoundError(f"vocabulary for {method!r} not found: {path}")
        vocabularies[method] = path
    res = evaluate_orbslam2(args.sequence, args.method, vocabularies, binary, args.work, runs=args.runs,
                            options=ORBSLAM2Settings(n_features=args.n_features), timeout=args.timeout,
                            dtype=args.dtype)
    print(summary_table(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


def register_vocab(sub):
    p = sub.add_parser("vocab", help="ORB vocabularies (DBoW2 text format)")
    vsub = p.add_subparsers(dest="vocab_command", required=True)
    b = vsub.add_parser("build", help="hierarchical k-medians + TF-IDF over a folder of images")
    b.add_argument("--images", required=True)
    b.add_argument("--method", default="orb", help="orb | orb-opencv | orb+descpp[:WEIGHTS]")
    b.add_argument("--k", type=int, default=10)
    b.add_argument("--L", type=int, default=6)
    b.add_argument("--n-features", type=int, default=1000)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--max-images", type=int, default=None, help="a seeded random subset of the folder")
    b.add_argument("--out", required=True)
    b.set_defaults(func=run_vocab_build)


def run_vocab_build(args) -> int:
    from tqdm import tqdm

    from ..data.images import list_images, read_image
    from ..methods import parse_method
    from .vocabulary import build_vocabulary, save_text

    method = parse_method(args.method, args.n_features)
    if method.preset != "orb":
        raise ValueError("vocabularies are built for binary ORB descriptors")
    import time

    import numpy as np

    extractor, enhancer = method.build()
    paths = list_images(args.images)
    if args.max_images is not None and args.max_images < len(paths):
        pick = np.random.default_rng(args.seed).choice(len(paths), args.max_images, replace=False)
        paths = [paths[i] for i in sorted(pick)]
    t0 = time.perf_counter()
    descs = []
    for path in tqdm(paths, desc="features"):
        f = extractor(read_image(path))
        descs.append((enhancer.enhance(f) if enhancer else f)["descriptors"])
    t1 = time.perf_counter()
    voc = build_vocabulary(descs, args.k, args.L, args.seed)
    save_text(voc, args.out)
    t2 = time.perf_counter()
    print(f"wrote {args.out}: k {args.k}, L {args.L}, {voc.n_words} words, {len(voc.parents) - 1} nodes from "
          f"{len(descs)} images ({sum(len(d) for d in descs)} descriptors, {args.method}); "
          f"features {t1 - t0:.0f} s, clustering {t2 - t1:.0f} s")
    return 0
