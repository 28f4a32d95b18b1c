"""Choose the weights to ship among a run's snapshots, after the fact.

Every candidate file is validated as the trainer validates (:mod:`descpp.train.validation`), on
held-out photographs that may differ from the run's own ``--val``; results are kept in
``RUN/selection/results.jsonl`` keyed by the file's digest, so a second call only validates new
snapshots. The identity is always a candidate: ``RUN/selected.safetensors`` is written only for an
eligible file that beats it.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from .config import TrainConfig
from .validation import SELECT_ON, identity_score, improves, validate_enhancer


def candidates(run: str | Path) -> list[Path]:
    """The run's snapshots (``RUN/snapshots/step_*.safetensors``), in step order."""
    return sorted((Path(run) / "snapshots").glob("step_*.safetensors"))


def _digest(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()[:16]


def select(run: str | Path, cfg: TrainConfig, files: list[Path] | None = None, every: int = 1,
           progress: bool = True) -> dict:
    """Validate ``files`` (default: every ``every``-th snapshot of ``run``) and pick the best eligible.

    Returns ``{"records": [{"file", "step", **validation record}], "selected": file or None,
    "identity": its score}``; writes ``RUN/selected.safetensors`` (a copy of the winner) when one beats
    the identity, and removes a stale one when none does.
    """
    from tqdm import tqdm

    from ..api import Enhancer

    run = Path(run)
    files = list(files) if files else candidates(run)[::every]
    if not files:
        raise ValueError(f"no candidate weights: {run / 'snapshots'} has no step_*.safetensors and no file was given")
    work = run / "selection"
    work.mkdir(parents=True, exist_ok=True)
    store = work / "results.jsonl"
    known = {}
    if store.is_file():
        for line in store.read_text().splitlines():
            r = json.loads(line)
            known[(r["digest"], r["val"], r.get("val_invariance_images"))] = r
    records = []
    for path in tqdm(files, desc="select", disable=not progress):
        key = (_digest(path), str(cfg.val), cfg.val_invariance_images and str(cfg.val_invariance_images))
        if key not in known:
            enhancer = Enhancer(cfg.preset, weights=str(path), dtype="auto")
            record = {"digest": key[0], "val": key[1], "val_invariance_images": key[2],
                      **validate_enhancer(enhancer, cfg, work, progress)}
            with open(store, "a") as f:
                f.write(json.dumps(record) + "\n")
            known[key] = record
        records.append({"file": str(path), "step": _step(path), **known[key]})
    best, winner = None, None
    for r in records:
        if improves(r, best):
            best, winner = r[SELECT_ON], r["file"]
    target = run / "selected.safetensors"
    if winner is not None:
        shutil.copyfile(winner, target)
    elif target.is_file():
        target.unlink()
    return {"records": records, "selected": winner, "identity": identity_score(records[0]), "select_on": SELECT_ON}


def _step(path: Path) -> int | None:
    stem = path.stem
    return int(stem.split("_")[-1]) if stem.startswith("step_") and stem.split("_")[-1].isdigit() else None


def table(result: dict) -> str:
    """Markdown: one row per candidate (the identity first) with both halves and the worst row."""
    lines = ["| candidate | MMA@5 all | RG@5 all / i / v | worst invariance row (MMA@3) | eligible |",
             "|---|---|---|---|---|"]
    first = result["records"][0]
    lines.append(f"| identity (raw) | {identity_score(first):.3f} | - | - | yes |")
    for r in result["records"]:
        rg = " / ".join(f"{r[f'val_rg5_{s}']:+.1f} %" for s in ("overall", "illumination", "viewpoint"))
        worst = [_worst_row(r, "val_inv"), _worst_row(r, "val_inv_images")]
        mark = " **selected**" if r["file"] == result["selected"] else ""
        lines.append(f"| {Path(r['file']).name}{mark} | {r[SELECT_ON]:.3f} | {rg} | "
                     + ("; second folder ".join(w for w in worst if w) or "-")
                     + f" | {'yes' if r['val_eligible'] else 'no'} |")
    return "\n".join(lines)


def _worst_row(record: dict, prefix: str) -> str:
    """``"-0.012 (rotation 60 deg)"``: the worst row of one invariance table of a record, or ``""``."""
    worst = record.get(f"{prefix}_worst3")
    if worst is None:
        return ""
    return f"{worst:+.3f} ({record['val_inv_labels'][record[f'{prefix}_delta3'].index(worst)]})"
