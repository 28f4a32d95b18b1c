"""``descpp bench``: the runtime table (see :mod:`descpp.bench`) and training throughput."""
from __future__ import annotations

import torch

from ..bench import device_description, markdown_table, plot, run_benchmark
from ..config import BLOCKS
from ..output import emit_results
from ..train.throughput import markdown, train_throughput


def register(sub):
    p = sub.add_parser("bench", help="runtime table: blocks x N x dtype")
    p.add_argument("--preset", default="orb")
    p.add_argument("--block", action="append", choices=BLOCKS, help="repeatable; default all four")
    p.add_argument("--sizes", default="500,1000,2000,4000,8000")
    p.add_argument("--dtype", action="append", choices=("fp32", "bf16", "int8", "auto"),
                   help="repeatable; default fp32; auto: the dtype an Enhancer picks on this machine")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--device", default=None)
    p.add_argument("--no-pipeline", action="store_true")
    p.add_argument("--compile", action="store_true",
                   help="time the networks through torch.compile (compilation happens in the warm-up)")
    p.add_argument("--train", action="store_true",
                   help="training-step throughput (pairs/s) of the ORB and SIFT presets instead")
    p.add_argument("--train-n", type=int, default=1024, help="keypoints per view for --train")
    p.add_argument("--json", default=None, help="write results JSON ('-' for stdout)")
    p.add_argument("--markdown", default=None)
    p.add_argument("--plot", default=None)
    p.set_defaults(func=run)


def run(args) -> int:
    if args.train:
        return run_train(args)
    blocks = tuple(args.block or BLOCKS)
    if "aft" not in blocks:
        blocks = blocks + ("aft",)  # ratios are measured against the AFT-only block
    sizes = tuple(int(s) for s in args.sizes.split(",") if s)
    res = run_benchmark(args.preset, blocks, sizes, tuple(args.dtype or ("fp32",)), args.repeats,
                        args.warmup, args.device, () if args.no_pipeline else (1000, 2000), compile=args.compile)
    table = markdown_table(res)
    emit_results(res, table, args.json, args.markdown, plot, args.plot)
    return 0


def run_train(args) -> int:

    if set(args.dtype or ()) - {"fp32", "bf16"}:
        raise ValueError("--train times fp32 and bf16 training steps; int8 and auto are inference dtypes")
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    rows = [train_throughput(preset, args.train_n, dt, repeats=max(1, args.repeats // 3), device=device)
            for preset in ("orb", "sift") for dt in (args.dtype or ("fp32",))]
    res = {"device": device_description(device), "train": rows}
    emit_results(res, f"Device: {res['device']}\n\n" + markdown(rows), args.json, args.markdown)
    return 0
