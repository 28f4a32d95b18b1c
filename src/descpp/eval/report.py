"""Markdown tables and the paper-style MMA plot of an evaluation's results."""
from __future__ import annotations

from pathlib import Path

from .hpatches import SPLITS


def markdown_table(results: dict) -> str:
    """One row per method: MMA@3/@5 per split, #features, #matches, RG@5."""
    head = ("| method | MMA@3 all | MMA@5 all | MMA@3 i | MMA@5 i | MMA@3 v | MMA@5 v "
            "| #features | #matches | RG@5 all / i / v |")
    lines = [head, "|" + "---|" * 10]
    th = results["thresholds"]
    i3, i5 = th.index(3), th.index(5)
    for name, r in results["methods"].items():
        m = r["mma"]
        cells = [f"{m[s][i]:.3f}" for s in SPLITS for i in (i3, i5)]
        rg = r.get("rg5")
        rg_txt = " / ".join("-" if rg is None or rg[s] is None else f"{rg[s]:+.1f} %" for s in SPLITS) \
            if rg else "-"
        label = name + ("" if r.get("trained", True) is not False else " (untrained)")
        lines.append(f"| {label} | " + " | ".join(cells) +
                     f" | {r['n_features']:.0f} | {r['n_matches']:.0f} | {rg_txt} |")
    return "\n".join(lines)


def plot_mma(results: dict, out: str | Path):
    """Three panels (overall, illumination, viewpoint) of MMA against the pixel threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4), sharey=True)
    th = results["thresholds"]
    for ax, split in zip(axes, SPLITS):
        for name, r in results["methods"].items():
            style = "-" if r.get("enhanced") else "--"
            ax.plot(th, r["mma"][split], style, marker="o", ms=3, label=name)
        n = results["n_pairs"][split]
        ax.set_title(f"{split.capitalize()} ({n} pairs)")
        ax.set_xlabel("threshold [px]")
        ax.set_xlim(1, th[-1])
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("MMA")
    axes[-1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
