"""The Mamba branch's numba kernels with 512-bit vectors (descpp's choice on AVX-512 CPUs) against the
same kernels with 256-bit vectors, timed in one process in alternating order.

    python benchmarks/vector_width_ab.py [--lengths 1000,2000] [--threads 2] [--repeats 15] [--json OUT]

Numba's vector width is a process-wide setting (:mod:`descpp.ops.numba_math`), so the 256-bit side
is a second copy of the kernels, compiled from their source with LLVM's per-function attribute
``"prefer-vector-width"="256"`` (set by an intrinsic placed in each compiled body). Inputs, sizes
and the figure to compare (the median of the per-repeat ratios) are those of ``kernels_ab.py``.
Only meaningful on a CPU with AVX-512 (elsewhere both sides are 256-bit or narrower).
"""
from __future__ import annotations

import argparse
import inspect
import json
import re
import sys
from pathlib import Path

import numba
import torch
from numba import types
from numba.extending import intrinsic

sys.path.insert(0, str(Path(__file__).resolve().parent))
from kernels_ab import KERNELS, compare_kernels  # noqa: E402

from descpp.ops import mamba_numba  # noqa: E402


@intrinsic
def _prefer_256(typingctx):
    """Give the function being compiled the attribute "prefer-vector-width"="256". llvmlite's
    attribute set only takes attribute names it knows, so the string goes in as a set element."""
    def codegen(context, builder, signature, args):
        set.add(builder.function.attributes, '"prefer-vector-width"="256"')
        return context.get_dummy_value()

    return types.void(), codegen


def _with_attribute(source: str) -> str:
    """``source`` of one kernel with a ``_prefer_256()`` call opening each compiled body: its own
    and those of its parallel loops (numba outlines each into a function of its own)."""
    source = source.replace("cache=True", "cache=False")
    lines = source.split("\n")
    start = next(i for i, line in enumerate(lines) if line.lstrip().startswith("def ")) + 1
    body = start if lines[start].count('"""') == 2 else next(
        i for i in range(start + 1, len(lines)) if '"""' in lines[i])  # the docstring's last line
    out = lines[:body + 1] + ["    _prefer_256()"]
    for line in lines[body + 1:]:
        out.append(line)
        loop = re.match(r"^(\s*)for \w+ in prange\(", line)
        if loop:
            out.append(loop.group(1) + "    _prefer_256()")
    return "\n".join(out)


def narrow_kernels():
    """A namespace whose KERNELS (and the serial backward helper) are 256-bit copies."""
    namespace = dict(vars(mamba_numba), _prefer_256=_prefer_256)
    for name in ("_scan_gated_backward_blocks", *KERNELS):
        exec(_with_attribute(inspect.getsource(getattr(mamba_numba, name).py_func)), namespace)
    return type("Narrow", (), {name: staticmethod(namespace[name]) for name in KERNELS})


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--lengths", default="1000,2000")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    numba.set_num_threads(args.threads)
    torch.set_num_threads(args.threads)
    features = numba.core.registry.cpu_target.target_context.codegen().magic_tuple()[2]
    print("512-bit side compiled with", "-prefer-256-bit" if "-prefer-256-bit" in features else "numba's default width")
    rows = compare_kernels(narrow_kernels(), args.lengths, args.threads, args.repeats,
                           ("256-bit", "512-bit", "512/256"))
    if args.json:
        Path(args.json).write_text(json.dumps({"threads": args.threads, "repeats": args.repeats, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
