"""The C++ kit (integrations/orbslam): configure, build and run its ctest suite against this package.

Skipped where the tool chain is missing (cmake, a C++ compiler, OpenCV's C++ package:
``apt-get install cmake g++ libopencv-dev``); CI installs them. The C++ tests compare
DescppEnhancer's bits with descpp.Enhancer at N = 0, 1, 1000 and 3000 and check its errors.
"""
from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

KIT = Path(__file__).resolve().parents[1] / "integrations" / "orbslam"


def _opencv_cmake() -> bool:
    """Whether OpenCV's CMake package (OpenCVConfig.cmake) is installed where CMake looks."""
    return any(any(Path(root).glob(pattern)) for root in ("/usr/lib", "/usr/local/lib", "/usr/share")
               for pattern in ("cmake/opencv4/OpenCVConfig.cmake", "*/cmake/opencv4/OpenCVConfig.cmake",
                               "OpenCV/OpenCVConfig.cmake"))


needs_toolchain = pytest.mark.skipif(
    not (shutil.which("cmake") and shutil.which("ctest") and (shutil.which("c++") or shutil.which("g++"))
         and shutil.which("nm")
         and _opencv_cmake()),
    reason="cmake, a C++ compiler, nm (binutils) and OpenCV's C++ package (libopencv-dev) are needed to build the kit")


def _run(*cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=1200, **kw)


@pytest.fixture(scope="module")
def kit_build(tmp_path_factory):
    """The kit configured (with compile_commands.json) and built once for this module's tests."""
    build = tmp_path_factory.mktemp("kit") / "build"
    conf = _run("cmake", "-S", str(KIT), "-B", str(build), f"-DCMAKE_PREFIX_PATH={torch.utils.cmake_prefix_path}",
                f"-DPython3_EXECUTABLE={sys.executable}", "-DCMAKE_EXPORT_COMPILE_COMMANDS=ON")
    assert conf.returncode == 0, conf.stdout + conf.stderr
    made = _run("cmake", "--build", str(build), "-j2")
    assert made.returncode == 0, made.stdout[-4000:] + made.stderr[-4000:]
    return build


@needs_toolchain
def test_kit_builds_and_its_ctest_suite_passes(kit_build):
    tested = _run("ctest", "--test-dir", str(kit_build), "--output-on-failure", "-V")
    assert tested.returncode == 0, tested.stdout[-6000:]
    assert "100% tests passed" in tested.stdout and "FAIL" not in tested.stdout
    assert "N = 3000: bits equal to Python's" in tested.stdout


def _simd_loops(source: str) -> list[tuple[int, int]]:
    """(first, last) line of the loop after each ``#pragma omp simd`` (1-based; braces matched)."""
    lines = source.splitlines()
    loops = []
    for i, line in enumerate(lines):
        if not line.strip().startswith("#pragma omp simd"):
            continue
        depth, j = 0, i + 1
        for j in range(i + 1, len(lines)):
            depth += lines[j].count("{") - lines[j].count("}")
            if depth == 0 and lines[j].rstrip().endswith(("}", ";")):
                break
        loops.append((i + 2, j + 1))
    return loops


@needs_toolchain
def test_kit_operators_vectorise_every_simd_loop_and_run_in_parallel(kit_build, tmp_path):
    # Together these ran the kit 2.8x slower than Python, invisible to the bit-parity tests:
    # at::parallel_for compiled without OpenMP (it is header code and then runs on one thread) and,
    # in that build, a scalar state loop (GCC 12 did not vectorise a float -> int conversion in it).
    entries = json.loads((kit_build / "compile_commands.json").read_text())
    entry = next(e for e in entries if e["file"].endswith("mamba_ops.cc"))
    args = shlex.split(entry["command"])
    compiler = _run(args[0], "--version").stdout
    if "clang" in compiler.lower():
        report_flags = ["-Rpass=loop-vectorize"]
    elif "GCC" in compiler or "Free Software Foundation" in compiler:
        report_flags = ["-fopt-info-vec-optimized", "-fopt-info-loop-optimized"]  # to stderr
    else:
        pytest.skip(f"no vectorisation report for this compiler: {compiler.splitlines()[0]}")
    out = args.index("-o")
    args[out + 1] = str(tmp_path / "mamba_ops.o")
    loops = _simd_loops((KIT / "mamba_ops.cc").read_text())
    assert len(loops) >= 8
    portable = [a for a in args if not a.startswith(("-march=", "-mprefer-vector-width="))]  # DESCPP_NATIVE=OFF
    for build, cmd in (("this build", args), ("the baseline ISA", portable)):
        compiled = _run(*cmd, *report_flags, cwd=entry["directory"])
        assert compiled.returncode == 0, compiled.stderr[-4000:]
        report = compiled.stderr
        # a loop GCC turned into a memset or memcpy ("split to 0 loops and 1 library calls") is not scalar either
        vectorised = {int(m) for m in re.findall(r"mamba_ops\.cc:(\d+):\d+: (?:optimized|remark): (?:loop "
                                                r"vectori[sz]ed|vectorized loop|Loop \d+ distributed: split to 0 loops)",
                                                report)}
        scalar = [first for first, last in loops if not vectorised & set(range(first, last + 1))]
        assert not scalar, f"mamba_ops.cc, {build}: the omp simd loops at lines {scalar} were not vectorised"

    symbols = _run("nm", "-C", str(kit_build / "libdescpp_enhancer.so")).stdout
    regions = [s for s in symbols.splitlines() if "Cpu" in s and ("_omp_fn" in s or "omp_outlined" in s)]
    assert regions, "libdescpp_enhancer.so has no OpenMP parallel regions: its operators run on one thread"
