"""The Mamba branch's numba kernels of this checkout against those of a git revision, timed in one
process in alternating order, for machines whose speed drifts by tens of percent between runs.

    python benchmarks/kernels_ab.py --against 13efa14 [--lengths 1000,2000] [--threads 2] [--repeats 20]
                                    [--model 1000,2000] [--train 1024] [--json OUT]

Each repeat times the revision's kernel and this checkout's back to back (the order alternates), on
the ORB preset's sizes (E = 512 channels, S = 16 states, dt rank 16, random inputs). Reported per
kernel and length: each side's fastest time and the median of the per-repeat ratios new / old, the
figure to compare: both sides of a ratio ran within milliseconds of each other. ``--model`` also
times the ORB network's forward at those N with either side's kernels swapped in, ``--train`` its
training step on one synthetic pair of N keypoints per view (forward, loss and backward of both views,
as ``descpp bench --train`` times them, without the optimiser step).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numba
import numpy as np
import torch

from descpp import load_model
from descpp.bench import time_in_turns
from descpp.ops import mamba_numba
from descpp.train.config import TrainConfig
from descpp.train.objective import pair_objective
from descpp.train.throughput import synthetic_views

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("numba_math", "mamba_numba")  # mamba_numba imports numba_math relatively
KERNELS = ("scan_gated", "scan_gated_backward", "conv_silu", "conv_silu_backward")


def load_revision(rev: str, into: Path):
    """Import ``rev``'s kernels as the package ``descpp_ab_old`` (its files copied into ``into``)."""
    package = into / "descpp_ab_old"
    package.mkdir()
    (package / "__init__.py").write_text("")
    for name in MODULES:
        path = f"src/descpp/ops/{name}.py"
        source = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True,
                                capture_output=True, text=True).stdout
        (package / f"{name}.py").write_text(source)
    sys.path.insert(0, str(into))
    return importlib.import_module("descpp_ab_old.mamba_numba")


def kernel_inputs(length: int) -> dict:
    """Fixed random float32 inputs of the ORB preset's sizes (E = 512, S = 16, dt rank 16) for
    ``length`` steps: the scan's (u, x_dbl, dt_w, dt_b, a_t, d, xz), the convolution's (xz, conv_w,
    conv_b) and the output gradients gy and gu."""
    rng = np.random.default_rng(0)

    def f(*shape):
        return rng.standard_normal(shape).astype(np.float32)

    e, s, r = 512, 16, 16
    u, x_dbl, xz, gy = f(1, length, e), f(1, length, r + 2 * s), f(1, length, 2 * e), f(1, length, e)
    dt_w, dt_b, a_t, d = f(r, e) * 0.1, f(e) - 3, -np.abs(f(s, e)) - 0.5, f(e)
    conv_w, conv_b, gu = f(3, e), f(e), f(1, length, e)
    return dict(u=u, x_dbl=x_dbl, xz=xz, gy=gy, dt_w=dt_w, dt_b=dt_b, a_t=a_t, d=d, conv_w=conv_w, conv_b=conv_b,
                gu=gu)


def kernel_calls(length: int, threads: int) -> dict:
    """name -> function(module) running that module's kernel on :func:`kernel_inputs` of ``length`` steps."""
    i = kernel_inputs(length)
    u, x_dbl, xz, gy, dt_w, dt_b, a_t, d = (i[k] for k in ("u", "x_dbl", "xz", "gy", "dt_w", "dt_b", "a_t", "d"))
    conv_w, conv_b, gu, e = i["conv_w"], i["conv_b"], i["gu"], i["d"].shape[0]
    return {
        "scan_gated": lambda m: m.scan_gated(u, x_dbl, dt_w, dt_b, a_t, d, xz),
        "scan_gated_backward": lambda m: m.scan_gated_backward(u, x_dbl, dt_w, dt_b, a_t, d, xz, gy, threads),
        "conv_silu": lambda m: m.conv_silu(xz, conv_w, conv_b, e),
        "conv_silu_backward": lambda m: m.conv_silu_backward(xz, conv_w, conv_b, gu, threads),
    }


@contextlib.contextmanager
def kernels_of(module):
    """Run descpp's fused operators on ``module``'s kernels (they look them up at each call)."""
    current = {name: getattr(mamba_numba, name) for name in KERNELS}
    try:
        for name in KERNELS:
            setattr(mamba_numba, name, getattr(module, name))
        yield
    finally:
        for name, fn in current.items():
            setattr(mamba_numba, name, fn)


def model_call(n: int):
    """function(module) running the ORB network's forward on ``n`` random keypoints with that
    module's kernels."""
    model = load_model("orb")
    g = torch.Generator().manual_seed(n)
    d = torch.randn(n, model.config.descriptor_dim, generator=g).sign()
    k = torch.randn(n, len(model.config.geometry), generator=g) * 0.5

    def call(module):
        with kernels_of(module), torch.inference_mode():
            model(d, k)
    return call


def train_call(n: int):
    """function(module) running one training step of the ORB network on a synthetic pair of ``n``
    keypoints per view with that module's kernels."""
    model = load_model("orb", dropout=0.0).train()
    cfg = TrainConfig(preset="orb", bf16=False, loss_bins=40)
    views = synthetic_views(model.config, n, np.random.default_rng(n))

    def call(module):
        with kernels_of(module):
            model.zero_grad(set_to_none=True)
            pair_objective(model, views, cfg, torch.device("cpu"))[0].backward()
    return call


def paired(call, old, new, repeats: int) -> dict:
    # one warm-up call each compiles (or loads from numba's cache) outside the timings; two calls
    # in turns alternate which side runs first
    times = time_in_turns({"old": lambda: call(old), "new": lambda: call(new)}, torch.device("cpu"), repeats, 1)
    ratios = [n / o for n, o in zip(times["new"], times["old"])]
    return {"old_min_ms": min(times["old"]), "new_min_ms": min(times["new"]),
            "ratio_median": statistics.median(ratios)}


def compare_kernels(old, lengths: str, threads: int, repeats: int, labels=("old", "new", "new/old")) -> list[dict]:
    """Rows of :func:`paired` for every kernel at each of ``lengths`` (comma-separated), ``old``'s
    kernels against this checkout's, each printed as it is measured with ``labels`` (the old side,
    the new side, their ratio)."""
    rows = []
    for length in (int(x) for x in lengths.split(",")):
        for name, call in kernel_calls(length, threads).items():
            rows.append(report({"kernel": name, "length": length, **paired(call, old, mamba_numba, repeats)},
                               "L", labels))
    return rows


def report(row: dict, axis: str, labels) -> dict:
    """Print one row of :func:`paired` (``axis``: L for a kernel's length, N for keypoints) and return it."""
    print(f"{row['kernel']:>20} {axis}={row['length']:<5} {labels[0]}: {row['old_min_ms']:7.2f} ms  {labels[1]}: "
          f"{row['new_min_ms']:7.2f} ms  {labels[2]} (median of pairs) {row['ratio_median']:.3f}")
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", required=True, help="git revision whose kernels are the baseline")
    p.add_argument("--lengths", default="1000,2000")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--model", default="", help="also time the ORB forward at these N, e.g. 1000,2000")
    p.add_argument("--train", default="", help="also time the ORB training step at these N per view, e.g. 1024")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    numba.set_num_threads(args.threads)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        old = load_revision(args.against, Path(tmp))
        labels = (args.against, "this checkout", "new/old")
        rows = compare_kernels(old, args.lengths, args.threads, args.repeats, labels)
        networks = [("orb forward", n, model_call) for n in (int(x) for x in args.model.split(",") if x)]
        networks += [("orb train step", n, train_call) for n in (int(x) for x in args.train.split(",") if x)]
        for label, n, make in networks:
            rows.append(report({"kernel": label, "length": n, **paired(make(n), old, mamba_numba, args.repeats)},
                               "N", labels))
    if args.json:
        Path(args.json).write_text(json.dumps({"against": args.against, "threads": args.threads,
                                               "repeats": args.repeats, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
