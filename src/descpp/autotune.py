"""``dtype="auto"``: the faster of fp32 and bf16 for this CPU, measured once and remembered.

A rule ("bf16 where the CPU has AMX") is not enough: with bf16 matmuls, the casts around them can
make a whole forward slower than fp32 on the same AMX machine, depending on N and the torch build.
So where the CPU multiplies bf16 natively, the first ``Enhancer`` times both dtypes on the
preset's network (about a second) and the choice is cached per CPU model, torch and descpp
version, preset and thread count in ``<cache dir>/dtype.json``. CPUs without native bf16 always get fp32.
"""
from __future__ import annotations

import json
import os
import platform
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

SIZES = (1000, 2000)


def native_bf16() -> bool:
    cpu = torch.cpu
    return bool(getattr(cpu, "_is_amx_tile_supported", lambda: False)()
                or getattr(cpu, "_is_avx512_bf16_supported", lambda: False)())


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cache_key(preset: str) -> str:
    from .version import __version__  # a release with other kernels measures afresh

    return (f"{cpu_model()} | torch {torch.__version__} | descpp {__version__} | {preset} | "
            f"{torch.get_num_threads()} threads")


def _cache_file() -> Path:
    from .hub import cache_dir

    return cache_dir() / "dtype.json"


def time_forward(model, dtype: str, n: int, repeats: int = 3) -> float:
    """Median seconds of one forward of ``model`` on ``n`` random keypoints in ``dtype``."""
    cfg = model.config
    g = torch.Generator().manual_seed(0)
    d = torch.randn(1, n, cfg.descriptor_dim, generator=g)
    d = d.sign() if cfg.binary else torch.nn.functional.normalize(d, dim=-1)
    k = torch.rand(1, n, len(cfg.geometry), generator=g) - 0.5
    ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if dtype == "bf16" else nullcontext
    times = []
    with torch.inference_mode():
        for i in range(repeats + 1):
            t0 = time.perf_counter()
            with ctx():
                model(d, k)
            if i:  # the first call warms up
                times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure(model) -> dict[str, float]:
    """Summed median forward seconds over ``SIZES`` for each dtype."""
    return {dt: sum(time_forward(model, dt, n) for n in SIZES) for dt in ("fp32", "bf16")}


def choose_dtype(model, device: torch.device) -> str:
    """``"fp32"`` or ``"bf16"`` for ``model`` on ``device`` (see the module docstring)."""
    if device.type != "cpu" or not native_bf16():
        return "fp32"
    key = cache_key(model.config.preset)
    path = _cache_file()
    try:
        known = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        known = {}
    if key in known and known[key].get("dtype") in ("fp32", "bf16"):
        return known[key]["dtype"]
    times = measure(model)
    choice = min(times, key=times.get)
    known[key] = {"dtype": choice, "seconds": times, "sizes": list(SIZES)}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(known, indent=2))
        tmp.replace(path)
    except OSError:
        pass  # a read-only cache only costs the measurement next time
    return choice
