"""``descpp train``."""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from .config import TrainConfig

_FLAGS = {f.name: f for f in dataclasses.fields(TrainConfig)}


def register(sub):
    p = sub.add_parser("train", help="train Desc++ (homography pairs from photos, or MegaDepth)")
    p.add_argument("--config", help="YAML file of training options (flags override it)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.safetensors")
    p.add_argument("--json", action="store_true", help="print the last metrics record as JSON")
    for name, f in _FLAGS.items():
        flag = "--" + name.replace("_", "-")
        text = f.metadata["help"].replace("%", "%%")
        if f.default not in (None, ""):
            text += f" [{f.default}]"
        if f.type in ("bool", bool, "bool | str"):  # --flag / --no-flag: a YAML value can be overridden either way
            p.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=None, help=text)
        else:
            kind = {"int": int, "float": float}.get(str(f.type).split(" ")[0], str)
            if name in ("max_steps", "threads"):
                kind = int
            p.add_argument(flag, dest=name, type=kind, default=None, help=text)
    p.set_defaults(func=run)


def run(args) -> int:
    from .trainer import Trainer

    values = {k: getattr(args, k) for k in _FLAGS if getattr(args, k) is not None}
    cfg = TrainConfig.from_yaml(args.config, **values) if args.config else TrainConfig.make(**values)
    if not cfg.data:
        raise ValueError("--data is required (homography:DIR or megadepth:ROOT)")
    record = Trainer(cfg).fit(resume=args.resume)
    if args.json:
        print(json.dumps(record))
    return 0


def register_select(sub):
    p = sub.add_parser("select", help="validate a run's snapshots on held-out photos and pick the weights to ship")
    p.add_argument("run", help="training run folder (its snapshots/step_*.safetensors are the candidates)")
    p.add_argument("--val", required=True, help="folder of held-out photographs")
    p.add_argument("--preset", default="orb", choices=("orb", "sift"))
    p.add_argument("--weights", action="append", default=None, help="validate these files instead (repeatable)")
    p.add_argument("--every", type=int, default=1, help="every k-th snapshot only")
    p.add_argument("--val-warp", choices=("orbit", "corners"), default="orbit")
    p.add_argument("--val-sequences", type=int, default=None)
    p.add_argument("--no-invariance", action="store_true", help="skip the invariance table")
    p.add_argument("--invariance-images", default=None,
                   help="a second folder whose invariance table also gates (held-out textures)")
    p.add_argument("--seed", type=int, default=0, help="seed of the validation benchmark")
    p.add_argument("--json", action="store_true", help="print the records as JSON")
    p.set_defaults(func=run_select)


def run_select(args) -> int:
    from pathlib import Path

    from .selection import select, table

    cfg = TrainConfig.make(preset=args.preset, val=args.val, seed=args.seed, val_warp=args.val_warp,
                           val_sequences=args.val_sequences, val_invariance=not args.no_invariance,
                           val_invariance_images=args.invariance_images)
    files = [Path(w) for w in args.weights] if args.weights else None
    result = select(args.run, cfg, files, args.every, progress=not args.json)
    print(json.dumps(result, indent=2) if args.json else table(result))
    if not args.json:
        print(f"selected: {result['selected'] or 'none beats the identity'}")
    return 0


def register_curves(sub):
    p = sub.add_parser("curves", help="plot learning curves of training runs side by side")
    p.add_argument("runs", nargs="+", help="training output folders or metrics .jsonl files (NAME=FOLDER to "
                                           "label one; with --chain, NAME=FOLDER@PAIRS after the first)")
    p.add_argument("--chain", action="store_true",
                   help="the runs are one line, each started from the one before at @PAIRS of its pairs: "
                        "draw them on one axis of pairs since the first began")
    p.add_argument("--plot", default=None, help="write the PNG here")
    p.add_argument("--window", type=int, default=25, help="steps per training AP ratio point")
    p.add_argument("--json", default=None, help="write the curves as JSON ('-' for stdout)")
    p.set_defaults(func=run_curves)


def run_curves(args) -> int:
    from .curves import SPLITS, chain, curve, plot_curves, read_run

    runs, starts = {}, []
    for k, spec in enumerate(args.runs):
        name, _, folder = spec.rpartition("=") if "=" in spec else (Path(spec).name, "", spec)
        start = 0
        if args.chain and k:
            folder, at, pairs = folder.rpartition("@")
            if not at or not pairs.isdigit():
                raise SystemExit(f"descpp curves --chain: {spec!r} needs @PAIRS, the pairs of the run before "
                                 "that it started from")
            start = int(pairs)
        runs[name] = curve(read_run(folder), args.window)
        starts.append(start)
    if args.chain:
        runs = dict(zip(runs, chain(list(zip(runs.values(), starts)))))
    if args.plot:
        plot_curves(runs, args.plot, log_x=not args.chain)
    if args.json == "-":
        print(json.dumps(runs, indent=2))
        return 0
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=2))
    for name, c in runs.items():
        best = max(c["validation"], key=lambda p: p["mma5_overall_enh"] or 0, default=None)
        last = c["ap_ratio"][-1]["ratio"] if c["ap_ratio"] else float("nan")
        if best is None:
            print(f"{name}: no validation yet; AP ratio {last:.3f}")
            continue
        print(f"{name}: {len(c['validation'])} validations; best at {best['pairs']} pairs: RG@5 "
              + " / ".join(f"{best[f'rg5_{s}']:+.1f} %" if best[f'rg5_{s}'] is not None else "-" for s in SPLITS)
              + f" (all / i / v); training AP ratio now {last:.3f}")
    return 0
