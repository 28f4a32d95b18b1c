"""``descpp bench``: the paper's module-level runtime table on this machine.

For each context block, dtype (fp32, bf16, int8) and keypoint count: median / min / spread of
repeated forward passes after warm-up, parameters, peak memory, and the ratio to the AFT-only block
(FeatureBooster's); the matmul floor (the model's matmul FLOPs over the median throughput of a
layer-shaped GEMM); and the whole front-end cost per frame (extract + enhance + match). For one N
every block in every dtype and the GEMMs are timed in turns (repeat r runs each once, the order
rotating), so that a machine whose speed drifts from second to second (shared VMs: +-30 % here)
slows all of them alike; a ratio is the median of the per-repeat ratios.
"""
from __future__ import annotations

import statistics
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from .api import load_model
from .autotune import cpu_model
from .config import BLOCKS
from .heap import retain_freed_memory
from .inputs import generated_inputs
from .model.compiled import compile_model


def device_description(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda}, torch {torch.__version__})"
    return f"{cpu_model()}, {torch.get_num_threads()} threads (torch {torch.__version__})"


def _autocast(device: torch.device, dtype: str):
    return torch.autocast(device.type, dtype=torch.bfloat16) if dtype == "bf16" else nullcontext()


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_in_turns(calls: dict, device, repeats: int, warmup: int) -> dict[str, list[float]]:
    """name -> the ms of each of ``repeats`` calls, every call timed once per repeat in an order that
    rotates from repeat to repeat (after ``warmup`` untimed calls of each)."""
    for fn in calls.values():
        for _ in range(warmup):
            fn()
    _sync(device)
    names = list(calls)
    times: dict[str, list[float]] = {name: [] for name in names}
    for r in range(repeats):
        for name in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            calls[name]()
            _sync(device)
            times[name].append((time.perf_counter() - t0) * 1e3)
    return times


def paired_ratio(times: list[float], reference: list[float]) -> float:
    """Median over repeats of ``times[i] / reference[i]``: both were timed in the same turn i, so a
    drift of the machine's speed between turns cancels out of each ratio."""
    if len(times) != len(reference) or not times:
        raise ValueError(f"paired timings need equal, non-zero lengths, got {len(times)} and {len(reference)}")
    return statistics.median(a / b for a, b in zip(times, reference))


def time_call(fn, device, repeats: int, warmup: int) -> list[float]:
    """The ms of ``repeats`` calls of ``fn`` after ``warmup`` untimed ones."""
    return time_in_turns({"call": fn}, device, repeats, warmup)["call"]


def matmul_flops(model, n: int) -> float:
    """FLOPs of the model's matrix products for one image of ``n`` keypoints."""
    flops = 0.0
    for m in model.modules():
        if isinstance(m, torch.nn.Linear):
            flops += 2.0 * n * m.in_features * m.out_features
        elif isinstance(m, torch.nn.MultiheadAttention):
            d = m.embed_dim
            flops += 2.0 * n * d * 4 * d + 2.0 * 2 * n * n * d  # projections + QK^T and AV
    return flops


GEMM_SHAPE = (2048, 256, 1024)  # a layer-shaped product (2048 x 256 @ 256 x 1024) for the floor
GEMM_KEY = "gemm"


def gemm_call(device, dtype: str):
    """A call of the reference GEMM in ``dtype`` and its FLOPs."""
    t = torch.bfloat16 if dtype == "bf16" else torch.float32
    m, k, n = GEMM_SHAPE
    a = torch.randn(m, k, device=device, dtype=t)
    b = torch.randn(k, n, device=device, dtype=t)
    return (lambda: a @ b), 2.0 * m * k * n


def _peak_memory_mb(fn, device) -> float:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
        fn()
        torch.cuda.synchronize(device)
        return torch.cuda.max_memory_allocated(device) / 2**20
    try:  # Linux: reset the peak RSS, run once, read it back
        Path("/proc/self/clear_refs").write_text("5")
        fn()
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def run_benchmark(preset: str = "orb", blocks=BLOCKS, sizes=(500, 1000, 2000, 4000, 8000),
                  dtypes=("fp32",), repeats: int = 10, warmup: int = 3, device=None,
                  pipeline_sizes=(1000, 2000), progress: bool = True, compile: bool = False) -> dict:
    """The runtime table; ``dtypes`` from fp32, bf16, int8 and auto (the dtype an ``Enhancer`` of
    the preset's shipped weights picks here, recorded as ``auto_dtype``). For each N every
    (block, dtype) and each dtype's reference GEMM are timed in the same turns, so each row has
    ``ratio_to_aft`` (the AFT block in the same dtype) and ``ratio_to_aft_fp32`` (the AFT block in
    fp32, FeatureBooster's own precision), both paired per turn."""
    from tqdm import tqdm

    from .model.quantized import quantize_int8

    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    heap_retained = device.type == "cpu" and retain_freed_memory()  # as an Enhancer runs them
    auto_dtype = None
    if "auto" in dtypes:
        from .api import Enhancer

        auto_dtype = Enhancer(preset, device=device).dtype
    dtypes = tuple(dict.fromkeys(auto_dtype if dt == "auto" else dt for dt in dtypes))
    if compile and "int8" in dtypes:
        raise ValueError("int8 networks are not compiled: drop --compile or the int8 dtype")
    results = []
    gemm_tflops: dict = {}
    medians: dict = {}  # (block, dtype, n) -> median ms
    models = {b: load_model(preset, block=b).to(device).eval() for b in blocks}
    nets = {(b, dt): (quantize_int8(m) if dt == "int8" else compile_model(m, device) if compile else m)
            for b, m in models.items() for dt in dtypes}
    if "aft" in blocks and "fp32" not in dtypes:
        nets[("aft", "fp32")] = compile_model(models["aft"], device) if compile else models["aft"]
    float_dtypes = [dt for dt in dtypes if dt != "int8"]
    cfg = models[blocks[0]].config  # one preset: every block takes the same inputs
    inputs = {n: tuple(t.to(device) for t in generated_inputs(cfg, n, seed=n)) for n in sizes}
    for n in tqdm(sizes, desc="bench", disable=not progress):
        calls = {key: forward_call(net, key[1], device, *inputs[n]) for key, net in nets.items()}
        gemms = {dt: gemm_call(device, dt) for dt in float_dtypes}
        calls.update({(GEMM_KEY, dt): fn for dt, (fn, _) in gemms.items()})
        times = time_in_turns(calls, device, repeats, warmup)
        for dt, (_, flops) in gemms.items():
            gemm_tflops.setdefault(dt, []).append(flops / (statistics.median(times[(GEMM_KEY, dt)]) / 1e3) / 1e12)
        medians.update({(*key, n): statistics.median(times[key]) for key in nets})
        for block in blocks:
            for dtype in dtypes:
                t = times[(block, dtype)]
                ref, ref32 = times.get(("aft", dtype)), times.get(("aft", "fp32"))
                results.append({
                    "block": block, "preset": preset, "dtype": dtype, "n": n,
                    "median_ms": statistics.median(t), "min_ms": min(t),
                    "iqr_ms": float(np.subtract(*np.percentile(t, [75, 25]))),
                    "ratio_to_aft": paired_ratio(t, ref) if ref else None,
                    "ratio_to_aft_fp32": paired_ratio(t, ref32) if ref32 else None,
                    "params": sum(p.numel() for p in models[block].parameters()),
                    "matmul_gflop": matmul_flops(models[block], n) / 1e9,
                    "peak_memory_mb": _peak_memory_mb(calls[(block, dtype)], device),
                })
    tflops = {dt: statistics.median(v) for dt, v in gemm_tflops.items()}  # one figure per dtype: a steadier floor
    floors = {dt: {str(n): matmul_flops(models[blocks[0]], n) / (tflops[dt] * 1e12) * 1e3 for n in sizes}
              for dt in float_dtypes}
    out = {"device": device_description(device), "preset": preset, "repeats": repeats, "compiled": compile,
           "heap_retained": heap_retained,
           "auto_dtype": auto_dtype, "results": results, "matmul_tflops": tflops,
           "matmul_floor_ms": floors, "matmul_floor_block": blocks[0],
           "scaling": size_scaling({(b, dt): nets[b, dt] for b in blocks for dt in dtypes}, inputs, medians,
                                   device, repeats, warmup)}
    if pipeline_sizes:
        out["pipeline"] = pipeline_cost(preset, pipeline_sizes, device, "auto", repeats=max(3, repeats // 2))
    return out


def forward_call(net, dtype: str, device, d: torch.Tensor, k: torch.Tensor):
    """A zero-argument call of ``net`` on (N, D) / (N, G) inputs, in ``dtype`` (bf16: under
    autocast; pass an int8 network itself for int8), without autograd: what the bench times."""
    def fwd():
        with torch.inference_mode(), _autocast(device, dtype):
            net(d, k)
    return fwd


def size_scaling(nets: dict, inputs: dict, medians: dict, device, repeats: int, warmup: int) -> list[dict]:
    """How each (block, dtype) network in ``nets`` grows from N = 1000 (the smallest N where 1000 was
    not timed) to the largest N of ``inputs`` (n -> the inputs of that size).

    ``ratio`` divides the medians of the size table (``medians``: (block, dtype, n) -> ms), timed
    minutes apart, so a shared VM's drift in speed between them enters it whole. ``paired_ratio``
    times the two sizes of every network again, in the same turns (:func:`time_in_turns`), and takes
    the median of the per-turn ratios: drift slower than one turn cancels out."""
    lo, hi = (1000 if 1000 in inputs else min(inputs)), max(inputs)
    calls = {(key, n): forward_call(net, key[1], device, *inputs[n]) for key, net in nets.items() for n in (lo, hi)}
    times = time_in_turns(calls, device, repeats, warmup)
    return [{"block": block, "dtype": dtype, "from_n": lo, "to_n": hi,
             "ratio": medians[block, dtype, hi] / medians[block, dtype, lo],
             "paired_ratio": paired_ratio(times[(block, dtype), hi], times[(block, dtype), lo])}
            for block, dtype in nets]


def pipeline_cost(preset: str, sizes, device, dtype: str = "auto", repeats: int = 5) -> list[dict]:
    """Per-frame cost of extract + enhance + match on a 640 x 480 photo (ORB preset only), in the
    dtype an ``Enhancer`` takes by default unless ``dtype`` says otherwise."""
    if preset != "orb":
        return []
    import cv2

    from .api import Enhancer
    from .data.images import read_image, skimage_data_dir
    from .features import get_extractor
    from .matching import match

    img = cv2.resize(read_image(skimage_data_dir() / "astronaut.png"), (640, 480))
    rows = []
    for n in sizes:
        ext = get_extractor("orb", n_features=n)
        enh = Enhancer("orb", weights=None, device=device, dtype=dtype)
        feats = ext(img)
        other = enh.enhance(ext(cv2.GaussianBlur(img, (3, 3), 0)))
        t_ext = time_call(lambda: ext(img), device, repeats, 1)
        t_enh = time_call(lambda: enh.enhance(feats), device, repeats, 1)
        enhanced = enh.enhance(feats)
        t_match = time_call(lambda: match(enhanced["descriptors"], other["descriptors"]), device, repeats, 1)
        med = statistics.median
        rows.append({"n_features": n, "keypoints": len(feats["keypoints"]), "dtype": enh.dtype,
                     "extract_ms": med(t_ext), "enhance_ms": med(t_enh), "match_ms": med(t_match),
                     "total_ms": med(t_ext) + med(t_enh) + med(t_match)})
    return rows


def markdown_table(res: dict) -> str:
    sizes = sorted({r["n"] for r in res["results"]})
    auto = f"; dtype=\"auto\" picks {res['auto_dtype']}" if res.get("auto_dtype") else ""
    auto += "; freed memory kept in the heap (descpp.heap)" if res.get("heap_retained") else ""
    lines = [f"Device: {res['device']}" + (", torch.compile" if res.get("compiled") else "") + auto, "",
             "| block | dtype | params | " + " | ".join(f"N={n}" for n in sizes) + " |",
             "|---|---|---|" + "---|" * len(sizes)]
    for block in dict.fromkeys(r["block"] for r in res["results"]):
        for dtype in dict.fromkeys(r["dtype"] for r in res["results"]):
            rows = {r["n"]: r for r in res["results"] if r["block"] == block and r["dtype"] == dtype}
            if not rows:
                continue
            p = next(iter(rows.values()))["params"]
            cells = []
            for n in sizes:
                r = rows.get(n)
                ratio = "" if not r or r["ratio_to_aft"] is None else f" ({r['ratio_to_aft']:.2f}x"
                if r and dtype != "fp32" and r.get("ratio_to_aft_fp32") is not None:
                    ratio += f"; {r['ratio_to_aft_fp32']:.2f}x fp32 AFT"
                ratio += ")" if ratio else ""
                cells.append("-" if not r else f"{r['median_ms']:.1f}{ratio}")
            lines.append(f"| {block} | {dtype} | {p / 1e6:.2f} M | " + " | ".join(cells) + " |")
    for dtype, floor in res["matmul_floor_ms"].items():
        lines.append(f"| matmul floor ({res['matmul_floor_block']}) | {dtype} | "
                     f"{res['matmul_tflops'][dtype]:.2f} TFLOP/s | "
                     + " | ".join(f"{floor[str(n)]:.1f}" if str(n) in floor else "-" for n in sizes) + " |")
    if res.get("scaling") and res["scaling"][0]["to_n"] > res["scaling"][0]["from_n"]:
        lines.append("")
        for sc in res["scaling"]:
            lines.append(f"N={sc['to_n']} / N={sc['from_n']}, {sc['block']} {sc['dtype']}: {sc['paired_ratio']:.2f} "
                         f"timed in the same turns ({sc['ratio']:.2f} from the table's medians)")
    for p in res.get("pipeline", []):
        lines.append(f"\nPipeline per frame, {p['keypoints']} keypoints ({p['dtype']}): extract "
                     f"{p['extract_ms']:.1f} ms + enhance {p['enhance_ms']:.1f} ms + match "
                     f"{p['match_ms']:.1f} ms = {p['total_ms']:.1f} ms")
    return "\n".join(lines)


def plot(res: dict, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for block in dict.fromkeys(r["block"] for r in res["results"]):
        for dtype in dict.fromkeys(r["dtype"] for r in res["results"]):
            rows = sorted((r["n"], r["median_ms"]) for r in res["results"]
                          if r["block"] == block and r["dtype"] == dtype)
            if rows:
                ax.plot(*zip(*rows), marker="o", ls="-" if dtype == "fp32" else "--", label=f"{block} {dtype}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("keypoints N")
    ax.set_ylabel("forward time [ms] (median)")
    ax.set_title(res["device"][:60], fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
