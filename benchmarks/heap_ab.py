"""glibc's default heap against descpp.heap's retained one, for the ORB network (int8 and fp32) and
the AFT-only block, in alternating processes.

    python benchmarks/heap_ab.py [--pairs 3] [--sizes 1000,2000,8000] [--repeats 9] [--threads 2] [--json OUT]

The thresholds are process-wide and cannot be undone, so each mode runs in its own process; the
modes alternate (default, retained, default, ...) so that a drift of the machine's speed reaches
both. Within a process every network at every N is timed in turns (``descpp.bench.time_in_turns``).
Reported per process: the minor page faults over its timed calls and, per network and N, the median
ms and the paired ratio to the fp32 AFT block; then int8's N = max / N = min ratio.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys


def probe(mode: str, sizes: list[int], repeats: int, threads: int) -> dict:
    """One process's measurements (runs in the child)."""
    import torch

    from descpp.api import load_model
    from descpp.bench import forward_call, paired_ratio, time_in_turns
    from descpp.heap import retain_freed_memory
    from descpp.inputs import generated_inputs
    from descpp.model.quantized import quantize_int8

    if mode == "retained" and not retain_freed_memory():
        raise SystemExit("this C library does not take glibc's mallopt thresholds")
    torch.set_num_threads(threads)
    fp32 = load_model("orb", block="mamba-afts")  # as descpp bench: the shapes, not the weights, set the time
    nets = {"int8": quantize_int8(fp32), "fp32": fp32, "aft": load_model("orb", block="aft")}
    cpu = torch.device("cpu")
    inputs = {n: generated_inputs(fp32.config, n, seed=n) for n in sizes}  # the bench's inputs
    calls = {(name, n): forward_call(net, "fp32", cpu, *inputs[n]) for name, net in nets.items() for n in sizes}
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    times = time_in_turns(calls, cpu, repeats, warmup=2)
    out = {"mode": mode, "minor_faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0}
    for n in sizes:
        out[str(n)] = {name: {"median_ms": statistics.median(times[name, n]),
                              "ratio_to_aft": paired_ratio(times[name, n], times["aft", n])} for name in nets}
    out["int8_scaling"] = paired_ratio(times["int8", max(sizes)], times["int8", min(sizes)])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--sizes", default="1000,2000,8000")
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.child:
        print(json.dumps(probe(args.child, sizes, args.repeats, args.threads)))
        return 0
    rows = []
    for _ in range(args.pairs):
        for mode in ("default", "retained"):
            cmd = [sys.executable, __file__, "--child", mode, "--sizes", args.sizes,
                   "--repeats", str(args.repeats), "--threads", str(args.threads)]
            row = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()[-1])
            rows.append(row)
            cells = "  ".join(f"N={n} int8 {row[str(n)]['int8']['median_ms']:.1f} ms ({row[str(n)]['int8']['ratio_to_aft']:.3f}x)"
                              for n in sizes)
            print(f"{mode:9s} faults {row['minor_faults']:>8d}  {cells}  scaling {row['int8_scaling']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
