"""Learning curves: validation gain and training AP ratio against training pairs seen, runs side by side."""
from __future__ import annotations

import json
from pathlib import Path

from ..eval.hpatches import SPLITS


def read_run(run: str | Path) -> list[dict]:
    """The records of ``RUN/metrics.jsonl`` (a resumed run may repeat steps: the last one wins)."""
    path = Path(run) / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics.jsonl in {run}")
    by_step: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            by_step.setdefault(r["step"], {}).update(r)
    return [by_step[s] for s in sorted(by_step)]


def curve(records: list[dict], window: int = 25) -> dict:
    """Validation points and windowed training AP ratios of one run.

    ``validation``: list of ``{pairs, step, rg3_<split>, rg5_<split>, mma5_overall_enh}``.
    ``ap_ratio``: list of ``{pairs, ratio}``, the ratio of summed AP (binarised output for ORB)
    to summed AP of the raw descriptors over ``window`` steps.
    """
    val = []
    for r in records:
        if "val_rg5_overall" in r:
            point = {"step": r["step"], "pairs": r.get("pairs_seen", 0)}
            for t in (3, 5):
                for s in SPLITS:
                    point[f"rg{t}_{s}"] = r.get(f"val_rg{t}_{s}")
            point["mma5_overall_enh"] = r.get("val_mma5_overall_enh")
            val.append(point)
    train = [r for r in records if "ap" in r]
    ratio = []
    for i in range(0, len(train) - window + 1, window):
        chunk = train[i:i + window]
        ap = sum(r.get("ap_sign", r["ap"]) for r in chunk)
        ap0 = sum(r["ap_orig"] for r in chunk)
        ratio.append({"pairs": chunk[-1].get("pairs_seen", chunk[-1]["step"]), "ratio": ap / ap0 if ap0 else None})
    return {"validation": val, "ap_ratio": ratio}


def plot_curves(runs: dict[str, dict], out: str | Path, title: str = "Desc++ learning curves"):
    """Three panels: validation RG@5 overall, per half (i / v), and the training AP ratio."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for k, (name, c) in enumerate(runs.items()):
        color = f"C{k}"
        v = c["validation"]
        x = [max(p["pairs"], 1) for p in v]
        axes[0].plot(x, [p["rg5_overall"] for p in v], "o-", color=color, label=name)
        axes[1].plot(x, [p["rg5_illumination"] for p in v], "o-", color=color, label=f"{name} (i)")
        axes[1].plot(x, [p["rg5_viewpoint"] for p in v], "s--", color=color, label=f"{name} (v)")
        r = c["ap_ratio"]
        axes[2].plot([p["pairs"] for p in r], [p["ratio"] for p in r], "-", color=color, label=name)
    for ax, ylabel in zip(axes, ("validation RG@5 overall (%)", "validation RG@5 per half (%)",
                                 "training AP ratio (enhanced / raw)")):
        ax.set_xscale("log")
        ax.set_xlabel("training pairs seen (step 0 drawn at 1)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.axhline(1.0 if "ratio" in ylabel else 0.0, color="k", lw=0.8)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
