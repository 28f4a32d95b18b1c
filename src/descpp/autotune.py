"""``dtype="auto"``: the fastest accurate dtype for this CPU, measured once and remembered.

Candidates on CPU: fp32; bf16 where the CPU multiplies bf16 natively (AMX / AVX512-BF16: emulated
elsewhere, and slower); int8 (dynamically quantised linear layers, :mod:`descpp.model.quantized`)
where torch has a quantised backend **and** the int8 network agrees with fp32 on this model's
weights (ORB: >= 99 % of the bits, float presets: mean cosine >= 0.999, on generated keypoints;
checked for every model, as it depends on the weights). A rule is not enough: bf16's casts and
int8's activation quantisation can cost more than their matmuls save, depending on N and the
torch build. So the first ``Enhancer`` times the candidates in turns on the preset's network (a
second or two) and the timings are cached per CPU model, torch and descpp version, preset, thread
count and int8 engine in ``<cache dir>/dtype.json``. CUDA gets fp32.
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

from .inputs import generated_inputs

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
    from .model.quantized import int8_engine
    from .version import __version__  # a release with other kernels measures afresh

    return (f"{cpu_model()} | torch {torch.__version__} | descpp {__version__} | {preset} | "
            f"{torch.get_num_threads()} threads | int8 {int8_engine()}")


def _cache_file() -> Path:
    from .hub import cache_dir

    return cache_dir() / "dtype.json"


INT8_MIN_BITS = 0.99      # binary presets: fraction of output bits int8 must share with fp32
INT8_MIN_COSINE = 0.999   # float presets: mean cosine between int8 and fp32 descriptors


def candidates(device: torch.device) -> list[str]:
    """The dtypes worth timing on ``device``."""
    if device.type != "cpu":
        return ["fp32"]
    from .model.quantized import int8_supported

    return ["fp32"] + (["bf16"] if native_bf16() else []) + (["int8"] if int8_supported() else [])


def int8_agreement(model, quantized, n: int = 1000) -> float:
    """How closely ``quantized`` reproduces ``model``: the fraction of equal output signs (binary
    presets) or the mean cosine (float presets) on ``n`` generated keypoints."""
    from .matching import output_change

    d, k = generated_inputs(model.config, n, seed=1)
    with torch.inference_mode():
        a, b = model(d, k).float().numpy(), quantized(d, k).float().numpy()
    return 1.0 - output_change(a, b, model.config.binary)


def int8_accurate(model, quantized) -> bool:
    agreement = int8_agreement(model, quantized)
    return agreement >= (INT8_MIN_BITS if model.config.binary else INT8_MIN_COSINE)


def time_forwards(nets: dict, n: int, repeats: int = 3) -> dict[str, float]:
    """Median seconds of one forward of each of ``nets`` (dtype -> network; ``"bf16"`` runs under
    bf16 autocast, an int8 entry is the quantised network itself) on ``n`` generated keypoints.
    The candidates are timed in turns, in an order that rotates from turn to turn after one
    untimed warm-up turn, so that a load that comes or goes while we measure (another process on
    a shared CPU) slows every candidate alike instead of deciding the choice."""
    config = next(iter(nets.values())).config
    d, k = generated_inputs(config, n)
    names = list(nets)
    times: dict[str, list[float]] = {name: [] for name in names}
    with torch.inference_mode():
        for turn in range(repeats + 1):
            shift = turn % len(names)
            for name in names[shift:] + names[:shift]:
                ctx = torch.autocast("cpu", dtype=torch.bfloat16) if name == "bf16" else nullcontext()
                t0 = time.perf_counter()
                with ctx:
                    nets[name](d, k)
                if turn:  # the first turn warms up
                    times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t)) for name, t in times.items()}


def measure(model, dtypes=("fp32", "bf16"), quantized=None) -> dict[str, float]:
    """Summed median forward seconds over ``SIZES`` for each of ``dtypes``, timed in turns (int8
    times ``quantized``, made here when not given)."""
    nets = {dt: model for dt in dtypes}
    if "int8" in dtypes:
        from .model.quantized import quantize_int8

        nets["int8"] = quantized if quantized is not None else quantize_int8(model)
    per_size = [time_forwards(nets, n) for n in SIZES]
    return {dt: sum(seconds[dt] for seconds in per_size) for dt in dtypes}


def choose_dtype(model, device: torch.device, allow_int8: bool = True) -> tuple[str, object | None]:
    """The dtype for ``model`` on ``device`` (see the module docstring) and, when it is int8, the
    quantised network (else None). With the timings cached, int8 is quantised and checked for
    agreement only when it is the fastest candidate."""
    allowed = [dt for dt in candidates(device) if allow_int8 or dt != "int8"]
    if allowed == ["fp32"]:
        return "fp32", None
    key = cache_key(model.config.preset)
    path = _cache_file()
    try:
        known = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        known = {}
    seconds = known.get(key, {}).get("seconds", {})
    quantized = None
    if not all(isinstance(seconds.get(dt), (int, float)) for dt in allowed):
        if "int8" in allowed:  # an int8 network that disagrees is not worth timing
            from .model.quantized import quantize_int8

            quantized = quantize_int8(model)
            if not int8_accurate(model, quantized):
                allowed.remove("int8")
                quantized = None
        if allowed == ["fp32"]:
            return "fp32", None
        seconds = {**seconds, **measure(model, tuple(allowed), quantized)}
        known[key] = {"seconds": seconds, "sizes": list(SIZES)}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(known, indent=2))
            tmp.replace(path)
        except OSError:
            pass  # a read-only cache only costs the measurement next time
    for choice in sorted(allowed, key=lambda dt: seconds[dt]):  # fp32 is always among them
        if choice != "int8":
            return choice, None
        if quantized is None:
            from .model.quantized import quantize_int8

            quantized = quantize_int8(model)
            if not int8_accurate(model, quantized):
                continue
        return "int8", quantized
