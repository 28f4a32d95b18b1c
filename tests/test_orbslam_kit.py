"""The C++ kit (integrations/orbslam): configure, build and run its ctest suite against this package.

Skipped where the tool chain is missing (cmake, a C++ compiler, OpenCV's C++ package:
``apt-get install cmake g++ libopencv-dev``); CI installs them. The C++ tests compare
DescppEnhancer's bits with descpp.Enhancer at N = 0, 1, 1000 and 3000 and check its errors.
"""
from __future__ import annotations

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
         and _opencv_cmake()),
    reason="cmake, a C++ compiler and OpenCV's C++ package (libopencv-dev) are needed to build the kit")


@needs_toolchain
def test_kit_builds_and_its_ctest_suite_passes(tmp_path):
    build = tmp_path / "build"
    run = lambda *cmd: subprocess.run(cmd, capture_output=True, text=True, timeout=1200)  # noqa: E731
    conf = run("cmake", "-S", str(KIT), "-B", str(build), f"-DCMAKE_PREFIX_PATH={torch.utils.cmake_prefix_path}",
               f"-DPython3_EXECUTABLE={sys.executable}")
    assert conf.returncode == 0, conf.stdout + conf.stderr
    made = run("cmake", "--build", str(build), "-j2")
    assert made.returncode == 0, made.stdout[-4000:] + made.stderr[-4000:]
    tested = run("ctest", "--test-dir", str(build), "--output-on-failure", "-V")
    assert tested.returncode == 0, tested.stdout[-6000:]
    assert "100% tests passed" in tested.stdout and "FAIL" not in tested.stdout
    assert "N = 3000: bits equal to Python's" in tested.stdout
