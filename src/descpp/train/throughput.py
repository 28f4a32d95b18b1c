"""Training-step throughput (``descpp bench --train``): pairs per second of forward + loss +
backward + optimiser step, on synthetic pairs with known correspondences (no extraction)."""
from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from ..api import load_model
from .config import TrainConfig
from .loss import make_labels
from .objective import pair_objective


def synthetic_views(config, n: int, rng: np.random.Generator, size: float = 384.0):
    """One pair of ``n`` keypoints each: view B is view A shifted by up to 2 px, a tenth of the
    descriptor bits (or a little noise) changed, rows shuffled; inputs as the objective takes them."""
    xy_a = rng.uniform(0, size, (n, 2)).astype(np.float32)
    perm = rng.permutation(n)
    xy_b = (xy_a + rng.uniform(-2, 2, (n, 2)).astype(np.float32))[perm]
    d = config.descriptor_dim
    if config.binary:
        desc_a = np.where(rng.random((n, d)) < 0.5, -1.0, 1.0).astype(np.float32)
        desc_b = (desc_a * np.where(rng.random((n, d)) < 0.1, -1.0, 1.0))[perm].astype(np.float32)
    else:
        desc_a = rng.standard_normal((n, d)).astype(np.float32)
        desc_b = (desc_a + 0.3 * rng.standard_normal((n, d)))[perm].astype(np.float32)
        desc_a /= np.linalg.norm(desc_a, axis=1, keepdims=True)
        desc_b /= np.linalg.norm(desc_b, axis=1, keepdims=True)
    g = len(config.geometry)
    geo = [np.concatenate([(xy - size / 2) / (0.7 * size), rng.uniform(0, 2, (n, g - 2))], 1).astype(np.float32)
           for xy in (xy_a, xy_b)]
    inv = np.argsort(perm)
    t = torch.from_numpy
    lab_ab = make_labels(t(xy_b[inv]), torch.ones(n, dtype=torch.bool), t(xy_b))
    lab_ba = make_labels(t(xy_a[perm]), torch.ones(n, dtype=torch.bool), t(xy_a))
    return (t(desc_a), t(geo[0])), (t(desc_b), t(geo[1])), lab_ab, lab_ba


def train_throughput(preset: str, n: int = 1024, dtype: str = "fp32", batch: int = 4, repeats: int = 3,
                     device=None) -> dict:
    """Median seconds per optimiser step of ``batch`` pairs and pairs/s."""
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    model = load_model(preset, dropout=0.0).to(device).train()
    cfg = TrainConfig(preset=preset, bf16=dtype == "bf16", loss_bins=40)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    rng = np.random.default_rng(0)
    pairs = [synthetic_views(model.config, n, rng) for _ in range(batch)]
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        opt.zero_grad()
        for views in pairs:
            loss, _ = pair_objective(model, views, cfg, device)
            loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i:  # the first step warms up (kernel compilation, allocator)
            times.append(time.perf_counter() - t0)
    step = statistics.median(times)
    return {"preset": preset, "n": n, "dtype": dtype, "batch": batch, "step_s": step, "pairs_per_s": batch / step}


def markdown(rows: list[dict]) -> str:
    lines = ["| preset | N per view | dtype | batch | s / step | pairs / s |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['preset']} | {r['n']} | {r['dtype']} | {r['batch']} | {r['step_s']:.2f} | {r['pairs_per_s']:.2f} |"
              for r in rows]
    return "\n".join(lines)
