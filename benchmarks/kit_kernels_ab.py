"""The C++ kit's Mamba operators (integrations/orbslam/mamba_ops.cc), compiled with different flags,
against descpp's numba operators, timed in one process in turns.

    python benchmarks/kit_kernels_ab.py [--variant NAME=FLAGS ...] [--rev REV] [--lengths 1000,2000]
                                        [--threads 2] [--repeats 20] [--json OUT]

Each variant is mamba_ops.cc (of this checkout, or of git revision ``--rev``) compiled by ``c++``
into its own library, its operators registered under the namespace ``kit_<NAME>`` so that all
variants and numba's ``descpp::`` operators load side by side; machines whose speed drifts between
processes still give comparable ratios. Without ``--variant``: ``kit`` (the kit's CMake flags on
this machine) and ``kit256`` (the same without ``-mprefer-vector-width=512``). Reported per operator
and length: each side's fastest time and the median of the per-repeat ratios variant / numba, on
kernels_ab.py's inputs (the ORB preset's sizes). Needs a C++ compiler with OpenMP
(``apt-get install g++``).
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numba
import torch
from torch.utils import cpp_extension

import descpp.ops.fused  # noqa: F401  (registers numba's descpp:: operators)
from descpp.autotune import cpu_model
from descpp.bench import time_in_turns

sys.path.insert(0, str(Path(__file__).resolve().parent))
from kernels_ab import kernel_inputs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOURCE = "integrations/orbslam/mamba_ops.cc"
KIT_FLAGS = "-O3 -ffast-math -fopenmp -march=native -mprefer-vector-width=512"  # as CMakeLists.txt with DESCPP_NATIVE
DEFAULT_VARIANTS = {"kit": KIT_FLAGS, "kit256": KIT_FLAGS.replace(" -mprefer-vector-width=512", "")}
OPERATORS = ("mamba_scan_gated", "mamba_conv_silu")


def kit_source(rev: str | None) -> str:
    """mamba_ops.cc of this checkout, or of git revision ``rev``."""
    if rev is None:
        return (ROOT / SOURCE).read_text()
    return subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{SOURCE}"], check=True, capture_output=True,
                          text=True).stdout


def build_variant(source: str, name: str, flags: str, into: Path) -> None:
    """Compile ``source`` with ``flags`` into a library registering its operators as ``kit_<name>::``
    and load it."""
    renamed, count = re.subn(r"TORCH_LIBRARY(_IMPL)?\(descpp,", rf"TORCH_LIBRARY\1(kit_{name},", source)
    if count != 2:
        raise SystemExit(f"{SOURCE}: expected one TORCH_LIBRARY and one TORCH_LIBRARY_IMPL for descpp, found {count}")
    src, lib = into / f"kit_{name}.cc", into / f"libkit_{name}.so"
    src.write_text(renamed)
    torch_lib = cpp_extension.library_paths()[0]
    cmd = ["c++", "-std=gnu++17", "-shared", "-fPIC", "-DNDEBUG", *flags.split(), str(src), "-o", str(lib),
           *(f"-I{p}" for p in cpp_extension.include_paths()), f"-L{torch_lib}", f"-Wl,-rpath,{torch_lib}",
           "-ltorch", "-ltorch_cpu", "-lc10"]
    print(f"building {name}: {flags}", flush=True)
    made = subprocess.run(cmd, capture_output=True, text=True)
    if made.returncode != 0:
        raise SystemExit(f"compiling variant {name} failed:\n{made.stderr[-3000:]}")
    torch.ops.load_library(str(lib))


def operator_args(op: str, length: int) -> tuple:
    """:func:`kernels_ab.kernel_inputs` of ``length`` steps as ``op``'s torch arguments."""
    i = {k: torch.from_numpy(v) for k, v in kernel_inputs(length).items()}
    if op == "mamba_conv_silu":
        return i["xz"], i["conv_w"], i["conv_b"]
    return tuple(i[k] for k in ("u", "x_dbl", "dt_w", "dt_b", "a_t", "d", "xz"))


def compare(variants: list[str], lengths: list[int], repeats: int) -> list[dict]:
    """One row per operator, length and variant: fastest ms of both sides and the median ratio."""
    rows = []
    for op in OPERATORS:
        for length in lengths:
            args = operator_args(op, length)
            calls = {"numba": lambda f=getattr(torch.ops.descpp, op): f(*args)}
            calls.update({v: lambda f=getattr(getattr(torch.ops, f"kit_{v}"), op): f(*args) for v in variants})
            with torch.inference_mode():
                times = time_in_turns(calls, torch.device("cpu"), repeats, 2)
            for v in variants:
                ratio = statistics.median(a / b for a, b in zip(times[v], times["numba"]))
                rows.append({"operator": op, "length": length, "variant": v, "numba_min_ms": min(times["numba"]),
                             "variant_min_ms": min(times[v]), "ratio_median": ratio})
                print(f"{op:>17} L={length:<5} numba: {min(times['numba']):7.2f} ms  {v}: "
                      f"{min(times[v]):7.2f} ms  {v}/numba (median of pairs) {ratio:.3f}", flush=True)
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS",
                   help=f"a flag set to build (repeatable); default: {DEFAULT_VARIANTS}")
    p.add_argument("--rev", default=None, help="build mamba_ops.cc of this git revision (default: the checkout)")
    p.add_argument("--lengths", default="1000,2000")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    variants = dict(v.split("=", 1) for v in args.variant) if args.variant else DEFAULT_VARIANTS
    if not all(re.fullmatch(r"\w+", name) for name in variants):
        raise SystemExit(f"variant names must be letters, digits or _: {list(variants)}")
    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    source = kit_source(args.rev)
    with tempfile.TemporaryDirectory() as tmp:
        for name, flags in variants.items():
            build_variant(source, name, flags, Path(tmp))
        print(f"{cpu_model()}, {args.threads} threads, torch {torch.__version__}, {args.repeats} repeats")
        rows = compare(list(variants), [int(x) for x in args.lengths.split(",")], args.repeats)
    if args.json:
        Path(args.json).write_text(json.dumps({"cpu": cpu_model(), "threads": args.threads, "rev": args.rev,
                                               "variants": variants, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
