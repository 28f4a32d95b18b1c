"""``descpp train``."""
from __future__ import annotations

import argparse
import dataclasses
import json

from .config import TrainConfig

_FLAGS = {f.name: f for f in dataclasses.fields(TrainConfig)}


def register(sub):
    p = sub.add_parser("train", help="train Desc++ (homography pairs from photos, or MegaDepth)")
    p.add_argument("--config", help="YAML file of training options (flags override it)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.safetensors")
    p.add_argument("--json", action="store_true", help="print the last metrics record as JSON")
    for name, f in _FLAGS.items():
        flag = "--" + name.replace("_", "-")
        if f.type in ("bool", bool):  # --flag / --no-flag: a YAML value can be overridden either way
            p.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=None)
        else:
            kind = {"int": int, "float": float}.get(str(f.type).split(" ")[0], str)
            if name in ("max_steps", "threads"):
                kind = int
            p.add_argument(flag, dest=name, type=kind, default=None)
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
    p.add_argument("--seed", type=int, default=0, help="seed of the validation benchmark")
    p.add_argument("--json", action="store_true", help="print the records as JSON")
    p.set_defaults(func=run_select)


def run_select(args) -> int:
    from pathlib import Path

    from .selection import select, table

    cfg = TrainConfig.make(preset=args.preset, val=args.val, seed=args.seed, val_warp=args.val_warp,
                           val_sequences=args.val_sequences, val_invariance=not args.no_invariance)
    files = [Path(w) for w in args.weights] if args.weights else None
    result = select(args.run, cfg, files, args.every, progress=not args.json)
    print(json.dumps(result, indent=2) if args.json else table(result))
    if not args.json:
        print(f"selected: {result['selected'] or 'none beats the identity'}")
    return 0
