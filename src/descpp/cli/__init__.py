"""The ``descpp`` command line: the parser and ``descpp info``.

Each package's commands live in its ``cli`` module (``eval/cli.py``, ``data/cli.py``, ``slam/cli.py``,
``train/cli.py``); the top-level ones (demo, match, bench, export, weights) in this package."""
from __future__ import annotations

import argparse
import json
import sys


def _info(args) -> int:
    import torch

    from ..config import BLOCKS, PRESETS, get_config
    from ..model import DescPP
    from ..ops.scan import available_backends
    from ..version import __version__

    presets = {}
    for name in PRESETS:
        presets[name] = {
            "descriptor_dim": PRESETS[name].descriptor_dim,
            "binary": PRESETS[name].binary,
            "geometry": list(PRESETS[name].geometry),
            "params": {b: sum(p.numel() for p in DescPP(get_config(name, block=b)).parameters())
                       for b in BLOCKS},
        }
    from ..weights import default_weights_path

    info = {
        "version": __version__,
        "torch": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "scan_backends": available_backends(),
        "presets": presets,
        "shipped_weights": {n: str(p) if (p := default_weights_path(n)) else None for n in PRESETS},
    }
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(f"descpp {info['version']} (torch {info['torch']}, CUDA {info['cuda']})")
        print(f"scan backends: {', '.join(info['scan_backends'])}")
        for name, p in presets.items():
            counts = ", ".join(f"{b} {n / 1e6:.3f} M" for b, n in p["params"].items())
            shipped = "shipped weights" if info["shipped_weights"][name] else "no shipped weights"
            print(f"  {name:10s} D={p['descriptor_dim']:<4d} {counts}; {shipped}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="descpp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="version, presets, parameter counts, scan backends")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_info)
    for register in _registrars():
        register(sub)
    return parser


def _registrars():
    from ..eval.cli import register as evaluation
    from ..slam.cli import register as slam
    from ..slam.cli import register_vocab as vocab
    from ..train.cli import register as train
    from ..train.cli import register_curves as curves
    from ..train.cli import register_select as select
    from .bench import register as bench
    from .demo import register as demo
    from .export import register as export
    from .match import register as match
    from .weights import register as weights

    return [demo, evaluation, _register_data, match, train, select, curves, bench, export, slam, vocab, weights]


def _register_data(sub):
    from ..data.cli import register
    from ..slam.cli import register_data as synth_stereo

    p = sub.add_parser("data", help="datasets")
    dsub = p.add_subparsers(dest="data_command", required=True)
    register(dsub)
    synth_stereo(dsub)


def main(argv: list[str] | None = None) -> int:
    from ..hub import FetchError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError, FetchError) as exc:
        print(f"descpp {args.command}: error: {exc}", file=sys.stderr)
        return 2
