"""How much of a forward the network's linear layers take, against the matmul floor, in one process.

    python benchmarks/linear_share.py [--preset orb] [--block mamba-afts] [--sizes 1000,2000]
                                      [--repeats 20] [--json OUT]

Every ``nn.Linear`` of the network is timed inside each forward (a wrapper around its ``forward``),
and ``descpp bench``'s reference GEMM is timed in turns with the forward (``time_in_turns``), so
each repeat has its own floor (``matmul_flops`` at that repeat's GEMM rate). Reported per N: the medians of the forward, of its
linear layers' sum and of the floor, and the medians of the per-repeat ratios forward / floor and
linears / floor. What the linear layers alone take above the floor bounds how close to the floor
the whole forward can come with these matrix products.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from descpp import load_model
from descpp.bench import device_description, gemm_call, matmul_flops, time_in_turns


def time_linears(model) -> list[float]:
    """Wrap every ``nn.Linear`` of ``model`` so that its calls add their seconds to the returned
    list's last element (append a 0.0 before each forward)."""
    spent = [0.0]
    for module in model.modules():
        if isinstance(module, torch.nn.Linear):
            def timed(x, _forward=module.forward):
                start = time.perf_counter()
                y = _forward(x)
                spent[-1] += time.perf_counter() - start
                return y
            module.forward = timed
    return spent


def measure(preset: str, block: str, n: int, repeats: int) -> dict:
    model = load_model(preset, block=block).eval()
    g = torch.Generator().manual_seed(n)
    d = torch.randn(n, model.config.descriptor_dim, generator=g).sign()
    k = torch.randn(n, len(model.config.geometry), generator=g) * 0.5
    spent = time_linears(model)
    gemm, gemm_flops = gemm_call(torch.device("cpu"), "fp32")

    def forward():
        spent.append(0.0)
        model(d, k)

    with torch.inference_mode():
        times = time_in_turns({"forward": forward, "gemm": gemm}, torch.device("cpu"), repeats, 3)
    flops = matmul_flops(model, n)
    forward_ms = times["forward"]
    linears_ms = [t * 1e3 for t in spent[-repeats:]]  # the timed forwards' (the warm-up ones came first)
    floor_ms = [flops / (gemm_flops / t) for t in times["gemm"]]  # FLOPs at this repeat's GEMM rate
    ratio = lambda a, b: statistics.median([x / y for x, y in zip(a, b)])  # noqa: E731
    return {"n": n, "forward_ms": statistics.median(forward_ms), "linears_ms": statistics.median(linears_ms),
            "floor_ms": statistics.median(floor_ms), "forward_over_floor": ratio(forward_ms, floor_ms),
            "linears_over_floor": ratio(linears_ms, floor_ms), "linears_share": ratio(linears_ms, forward_ms)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="orb")
    ap.add_argument("--block", default="mamba-afts")
    ap.add_argument("--sizes", default="1000,2000")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json")
    args = ap.parse_args()
    print(f"{device_description(torch.device('cpu'))}, {args.preset} / {args.block}, fp32, {args.repeats} repeats")
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        r = measure(args.preset, args.block, n, args.repeats)
        rows.append(r)
        print(f"N = {n}: forward {r['forward_ms']:.1f} ms, linear layers {r['linears_ms']:.1f} ms, floor "
              f"{r['floor_ms']:.1f} ms; forward / floor {r['forward_over_floor']:.2f}, linears / floor "
              f"{r['linears_over_floor']:.2f}, linears / forward {r['linears_share']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
