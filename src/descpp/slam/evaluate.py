"""Repeated VO runs per method and sequence: ATE RMSE, TMP, tracked fraction, stage timings."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .datasets import load_sequence, write_tum
from .trajectory import umeyama
from .vo import VOConfig, run_sequence


# A run that tracks fewer frames than this measures nothing with its ATE: it is flagged, never averaged in silently.
MIN_TRACKED = 0.95


def evaluate_sequences(sequences, methods, runs: int = 5, noise: float = 2.0, n_features: int = 1000,
                       max_frames: int | None = None, tum_dir=None, progress: bool = True) -> dict:
    from tqdm import tqdm

    from ..methods import parse_method

    out: dict = {"runs": runs, "noise": noise, "sequences": {}, "_traj": {}}
    config = VOConfig(n_features=n_features)
    jobs = [(s, m, r) for s in sequences for m in methods for r in range(runs)]
    enhancers = {}
    for m in methods:
        method = parse_method(m)
        if method.preset != "orb":
            raise ValueError(f"the VO runs on ORB; {m!r} is not an ORB method")
        enhancers[m] = method.build()[1]
    loaded = {s: load_sequence(s) for s in sequences}
    for s, m, r in tqdm(jobs, desc="slam eval", disable=not progress):
        seq = loaded[s]
        if seq.gt_poses is None:
            raise ValueError(f"{s} has no ground-truth poses")
        res = run_sequence(seq, enhancers[m], config, seed=r, noise=noise, max_frames=max_frames)
        est = np.stack([f.T_wc for f in res])
        gt = seq.gt_poses[:len(res)]
        gt = np.linalg.inv(gt[0]) @ gt
        tracked = np.array([f.state != "lost" for f in res])
        entry = out["sequences"].setdefault(seq.name, {"frames": len(res), "methods": {}})
        rec = entry["methods"].setdefault(m, {"ate_rmse": [], "tmp_mean_runs": [], "tracked_fraction_runs": [],
                                               "times_ms": {}})
        ate_all, ate_seg = segment_ate(est, gt, res)
        rec["ate_rmse"].append(ate_all)
        rec.setdefault("ate_rmse_segments_runs", []).append(ate_seg)
        rec.setdefault("segments_runs", []).append(len(ate_seg))
        rec.setdefault("lost_frames_runs", []).append(int((~tracked).sum()))
        rec["tmp_mean_runs"].append(float(np.mean([f.tmp for f in res[1:]])))
        rec["tracked_fraction_runs"].append(float(tracked.mean()))
        for k in res[-1].times:
            rec["times_ms"].setdefault(k, []).append(1e3 * float(np.mean([f.times.get(k, 0.0) for f in res[1:]])))
        out["_traj"].setdefault((seq.name, m), []).append((est, gt, [f.tmp for f in res]))
        if tum_dir:
            Path(tum_dir).mkdir(parents=True, exist_ok=True)
            write_tum(Path(tum_dir) / f"{seq.name}_{m.replace(':', '_').replace('/', '_')}_run{r}.txt",
                      seq.timestamps[:len(res)], est)
    return summarise_runs(out, methods)


def summarise_runs(out: dict, methods) -> dict:
    """Fill in each (sequence, method) record's statistics over its runs, and ``out["methods"]``:
    per method, pooled over sequences. Shared by the Python VO and ORB-SLAM2 evaluations, whose
    records hold per-run lists (``ate_rmse``, ``tmp_mean_runs``, ``tracked_fraction_runs``,
    ``segments_runs``, ``times_ms``; ``lost_frames_runs`` optional). A run without any ATE
    (nothing tracked) is nan and left out of the mean."""
    for entry in out["sequences"].values():
        for rec in entry["methods"].values():
            a = np.array(rec["ate_rmse"], np.float64)
            finite = np.isfinite(a).any()
            rec.update(ate_mean=float(np.nanmean(a)) if finite else float("nan"),
                       ate_std=float(np.nanstd(a)) if finite else float("nan"),
                       tmp_mean=float(np.mean(rec["tmp_mean_runs"])), tmp_std=float(np.std(rec["tmp_mean_runs"])),
                       tracked_fraction=float(np.mean(rec["tracked_fraction_runs"])),
                       failed_runs=int(sum(f < MIN_TRACKED for f in rec["tracked_fraction_runs"])),
                       segments_mean=float(np.mean(rec["segments_runs"])),
                       reliable=bool(min(rec["tracked_fraction_runs"]) >= MIN_TRACKED),
                       time_per_frame_ms={k: float(np.median(v)) for k, v in rec["times_ms"].items()})
            if "lost_frames_runs" in rec:
                rec["lost_frames_mean"] = float(np.mean(rec["lost_frames_runs"]))
    out["methods"] = {}
    for m in methods:
        recs = [e["methods"][m] for e in out["sequences"].values() if m in e["methods"]]
        out["methods"][m] = {"ate_rmse": [x for r in recs for x in r["ate_rmse"]],
                             "tmp_mean": float(np.mean([r["tmp_mean"] for r in recs])),
                             "tracked_fraction": float(np.mean([r["tracked_fraction"] for r in recs]))}
    return out


def segment_ate(est: np.ndarray, gt: np.ndarray, results) -> tuple[float, list[float]]:
    """ATE over all tracked frames and per map segment.

    Each segment (the frames of one map, lost frames excluded) is aligned to the ground truth on
    its own, as a multi-map system's maps are; the overall figure is the RMSE of every tracked
    frame's error after its segment's alignment. Lost frames are not in it: they are counted apart.
    Segments of fewer than 3 tracked frames cannot be aligned and add no error. The alignment is
    :func:`~descpp.slam.trajectory.umeyama` (SE(3)), which agrees with evo's (tested).
    """
    return segment_ate_arrays(est, gt, np.array([f.segment for f in results]),
                              np.array([f.state != "lost" for f in results]))


def segment_ate_arrays(est: np.ndarray, gt: np.ndarray, seg: np.ndarray, ok: np.ndarray) -> tuple[float, list[float]]:
    """:func:`segment_ate` on arrays: (N, 4, 4) poses, (N,) map index and (N,) tracked flags."""
    errors, per_segment = [], []
    for k in np.unique(seg):
        sel = (seg == k) & ok
        if sel.sum() < 3:
            continue
        p, q = est[sel, :3, 3], gt[sel, :3, 3]
        R, t, _ = umeyama(p, q)  # our own: evo refuses segments along a straight line
        errors.append(((p @ R.T + t - q) ** 2).sum(1))
        per_segment.append(float(np.sqrt(errors[-1].mean())))
    overall = float(np.sqrt(np.concatenate(errors).mean())) if errors else float("nan")
    return overall, per_segment


def summary_table(res: dict) -> str:
    lines = [f"Runs tracking under {MIN_TRACKED:.0%} of the frames are marked FAILED: their ATE measures nothing.\n",
             "| sequence | method | ATE RMSE [m] mean ± std | TMP mean ± std | tracked | ms/frame ({}) |",
             "|---|---|---|---|---|---|"]
    keys = None
    for name, entry in res["sequences"].items():
        for m, r in entry["methods"].items():
            t = r["time_per_frame_ms"]
            keys = keys or [k for k in ("extract", "enhance", "stereo", "track", "local_ba") if k in t]
            times = " / ".join(f"{t.get(k, 0):.0f}" for k in keys)
            lines.append(f"| {name} | {m} | {r['ate_mean']:.4f} ± {r['ate_std']:.4f} | "
                         f"{r['tmp_mean']:.1f} ± {r['tmp_std']:.1f} | {100 * r['tracked_fraction']:.0f} %"
                         + ("" if r.get("reliable", True) else f" (FAILED: {r['failed_runs']} of {len(r['ate_rmse'])} runs)")
                         + (f", {r['segments_mean']:.1f} maps" if r.get("segments_mean", 1) > 1 else "")
                         + f" | {times} |")
    lines[1] = lines[1].format(" / ".join(k.replace("local_ba", "BA") for k in keys or ()))
    return "\n".join(lines)


def plot_runs(res: dict, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(res["sequences"])
    fig, axes = plt.subplots(2, len(names), figsize=(5 * len(names), 8), squeeze=False)
    for col, name in enumerate(names):
        ax_t, ax_m = axes[0, col], axes[1, col]
        gt_drawn = False
        for (seq, m), runs in res["_traj"].items():
            if seq != name:
                continue
            est, gt, tmp = runs[0]
            if not gt_drawn:
                ax_t.plot(gt[:, 0, 3], gt[:, 2, 3], "k--", label="ground truth")
                gt_drawn = True
            ax_t.plot(est[:, 0, 3], est[:, 2, 3], label=m)
            ax_m.plot(tmp, label=m)
        ax_t.set_title(f"{name}: trajectory (x-z, run 0)")
        ax_t.axis("equal")
        ax_t.legend(fontsize=7)
        ax_m.set_title("tracked map points (TMP)")
        ax_m.set_xlabel("frame")
        ax_m.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
