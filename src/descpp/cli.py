"""The ``descpp`` command line. Each subcommand lives beside the code it drives."""
from __future__ import annotations

import argparse
import json
import sys


def _info(args) -> int:
    import torch

    from . import __version__
    from .config import BLOCKS, PRESETS, get_config
    from .model import DescPP
    from .ops.scan import available_backends

    presets = {}
    for name in PRESETS:
        presets[name] = {
            "descriptor_dim": PRESETS[name].descriptor_dim,
            "binary": PRESETS[name].binary,
            "geometry": list(PRESETS[name].geometry),
            "params": {b: sum(p.numel() for p in DescPP(get_config(name, block=b)).parameters())
                       for b in BLOCKS},
        }
    from .weights import default_weights_path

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


def emit_results(results: dict, table: str, json_out: str | None, markdown_out: str | None,
                 plot=None, plot_out: str | None = None):
    """Print the table (or the JSON with ``--json -``) and write the requested files."""
    from pathlib import Path

    if json_out == "-":
        print(json.dumps(results, indent=2))
    else:
        print(table)
        if json_out:
            Path(json_out).write_text(json.dumps(results, indent=2))
    if markdown_out:
        Path(markdown_out).write_text(table + "\n")
    if plot_out:
        plot(results, plot_out)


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
    from .bench import register as bench
    from .demo import register as demo
    from .eval.cli import register as evaluation
    from .export import register as export
    from .slam.cli import register_eval as slam
    from .slam.vocabulary import register as vocab
    from .hub import register as weights
    from .train.cli import register as train
    from .train.cli import register_select as select
    from .train.curves import register as curves

    return [demo, evaluation, train, select, curves, bench, export, slam, vocab, weights]


def main(argv: list[str] | None = None) -> int:
    from .hub import FetchError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError, FetchError) as exc:
        print(f"descpp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # python -m descpp.cli (used by torchrun)
    sys.exit(main())
