"""Forward latency of the ORB preset at N = 2000 for each scan backend (median of repeats, one process).

    python benchmarks/scan_backends.py [--n 2000] [--repeats 7] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from descpp import load_model
from descpp.ops.scan import available_backends

p = argparse.ArgumentParser()
p.add_argument("--n", type=int, default=2000)
p.add_argument("--repeats", type=int, default=7)
p.add_argument("--json", default=None)
args = p.parse_args()

torch.manual_seed(0)
model = load_model("orb")
d, k = torch.randn(args.n, 256).sign(), torch.randn(args.n, 4) * 0.5
out = {"n": args.n, "threads": torch.get_num_threads(), "results": {}}
for backend in [b for b in available_backends() if b != "mamba_ssm"]:
    model.set_scan_backend(backend)
    reps = 2 if backend == "reference" else args.repeats
    for dtype in ("fp32", "bf16"):
        ctx = torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == "bf16")
        with torch.inference_mode(), ctx:
            model(d, k)
            times = []
            for _ in range(reps):
                t0 = time.perf_counter()
                model(d, k)
                times.append((time.perf_counter() - t0) * 1e3)
        out["results"][f"{backend}/{dtype}"] = {"median_ms": statistics.median(times), "min_ms": min(times)}
        print(f"{backend:10s} {dtype}: median {statistics.median(times):8.1f} ms  min {min(times):8.1f} ms")
if args.json:
    open(args.json, "w").write(json.dumps(out, indent=2))
