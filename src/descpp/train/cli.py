"""``descpp train``."""
from __future__ import annotations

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
        if f.type in ("bool", bool):
            p.add_argument(flag, dest=name, action="store_true", default=None)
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
