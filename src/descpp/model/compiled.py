"""``torch.compile`` of the network, where the machine can run it.

Inductor's CPU backend writes C++ and needs a compiler; the Mamba branch's fused kernels are traced
as the registered operators of :mod:`descpp.ops.fused` (numba inside, with their backward), so the
graph has no break and inductor fuses the element-wise work around them and the matmuls. The
first call of a new input rank compiles (about a minute on 2 cores; inductor caches the result on
disk for later processes).
"""
from __future__ import annotations

import os
import shutil
import warnings

import torch

from .descpp import DescPP


def cpp_compiler() -> str | None:
    """The C++ compiler inductor would use on CPU (``$CXX``, else c++ / g++ / clang++), or None."""
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        path = shutil.which(name) if name else None
        if path:
            return path
    return None


def compile_model(model: DescPP, device: torch.device):
    """``model`` compiled with dynamic keypoint counts; the eager model, with a warning, where
    inductor cannot run (CPU without a C++ compiler)."""
    if device.type == "cpu":
        if cpp_compiler() is None:
            warnings.warn("torch.compile needs a C++ compiler on CPU (none found): running eagerly", stacklevel=3)
            return model
        model.set_scan_backend("op")
    return torch.compile(model, dynamic=True)
