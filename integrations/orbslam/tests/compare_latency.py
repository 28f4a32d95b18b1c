"""C++ DescppEnhancer::Enhance against Python's descpp.Enhancer.enhance on the same keypoints.

    python compare_latency.py BUILD [--threads 2] [--repeats 15] [--json]

BUILD is the kit's CMake build folder (its descpp_latency tool and fixtures/). Both sides time one
call per image, Z-order and packing included, fp32, at N = 1000 and 2000; medians of the repeats.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from descpp import Enhancer
from descpp.autotune import cpu_model
from descpp.features.opencv import features_from_cv2


def read_case(path: Path) -> dict:
    """A fixture of make_fixtures.py as a features dict (``features_from_cv2``)."""
    raw = path.read_bytes()
    n, w, h = (int(v) for v in np.frombuffer(raw, np.int32, 3))
    kp = np.frombuffer(raw, np.float32, n * 4, 12).reshape(n, 4)
    desc = np.frombuffer(raw, np.uint8, n * 32, 12 + n * 16).reshape(n, 32)
    keypoints = [cv2.KeyPoint(float(x), float(y), float(size), float(angle)) for x, y, size, angle in kp]
    return features_from_cv2(keypoints, desc.copy(), (w, h))


def python_ms(enhancer: Enhancer, features: dict, repeats: int) -> float:
    for _ in range(5):  # as the C++ tool: warm-up calls first
        enhancer.enhance(features)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        enhancer.enhance(features)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("build")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    build = Path(args.build)
    fixtures = build / "fixtures"
    torch.set_num_threads(args.threads)
    enhancer = Enhancer("orb", "default", device="cpu", dtype="fp32")
    out = subprocess.run([str(build / "descpp_latency"), str(fixtures / "descpp_orb.pt"), str(fixtures),
                          str(args.threads), str(args.repeats)], check=True, capture_output=True, text=True)
    cpp = json.loads(out.stdout)
    rows = []
    for n in (1000, 2000):
        py = python_ms(enhancer, read_case(fixtures / f"orb_{n}.bin"), args.repeats)
        rows.append({"n": n, "cpp_ms": cpp[str(n)], "python_ms": py})
    report = {"cpu": cpu_model(), "threads": args.threads, "torch": torch.__version__, "rows": rows}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{report['cpu']}, {args.threads} threads, torch {torch.__version__}, fp32, median of {args.repeats}")
    print("| N | C++ (LibTorch) ms | Python ms |\n|---|---|---|")
    for r in rows:
        print(f"| {r['n']} | {r['cpp_ms']:.1f} | {r['python_ms']:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
