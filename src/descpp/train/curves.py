"""Learning curves: validation gain and training AP ratio against training pairs seen, runs side by side."""
from __future__ import annotations

import json
from pathlib import Path

from ..eval.hpatches import SPLITS


def read_run(run: str | Path) -> list[dict]:
    """The records of ``RUN/metrics.jsonl``, or of a metrics ``.jsonl`` file kept elsewhere (a
    campaign's committed copy); a resumed run may repeat steps: the last one wins."""
    path = Path(run) if str(run).endswith(".jsonl") else Path(run) / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics file {path}")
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


def chain(segments: list[tuple[dict, int]]) -> list[dict]:
    """Curves of runs that each continued the one before, on one axis of pairs since the first began.

    ``segments``: ``[(curve, start)]`` in order, ``start`` the pairs of the previous run whose weights
    the run started from (ignored for the first). A run's points after the pairs its successor started
    from are dropped: they belong to a branch the line did not take.
    """
    out, offset = [], 0
    for k, (c, start) in enumerate(segments):
        if k:
            prev = out[-1]
            end = max((p["pairs"] for pts in prev.values() for p in pts), default=offset) - offset
            if start > end:
                raise ValueError(f"run {k} starts at {start} pairs, past the {end} of the run before")
            offset += start
            out[-1] = {key: [p for p in pts if p["pairs"] <= offset] for key, pts in prev.items()}
        out.append({key: [dict(p, pairs=p["pairs"] + offset) for p in pts] for key, pts in c.items()})
    return out


def plot_curves(runs: dict[str, dict], out: str | Path, title: str = "Desc++ learning curves",
                log_x: bool = True):
    """Three panels: validation RG@5 overall, per half (i / v), and the training AP ratio (``log_x``
    False for a chained line, whose later runs start thousands of pairs in)."""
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
        if log_x:
            ax.set_xscale("log")
        ax.set_xlabel("training pairs seen (step 0 drawn at 1)" if log_x else "training pairs since the line began")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.axhline(1.0 if "ratio" in ylabel else 0.0, color="k", lw=0.8)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
