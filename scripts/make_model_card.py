"""Install a training run as shipped weights (or just report on it) and write its model-card section.

    python scripts/make_model_card.py orb runs/orb/noboost_fastap --compare runs/orb/ste_lr0.001 ... [--no-install]

Takes RUN/best.safetensors (the best validation epoch, chosen on the validation set alone), evaluates
raw vs enhanced on the synthetic HPatches benchmark built from scikit-image's photos (never trained,
tuned or selected on), draws the learning curves of RUN and of the --compare runs, and writes the
section of src/descpp/weights/MODEL_CARD.md for the preset (replacing the previous one), with the
equal-compute comparison table of every run given. --no-install leaves the shipped file alone.
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import torch
from safetensors import safe_open

from descpp.bench import device_description
from descpp.data.hpatches import synthesize
from descpp.data.images import write_skimage_photos
from descpp.eval.hpatches import evaluate
from descpp.eval.report import markdown_table, plot_mma
from descpp.methods import parse_method
from descpp.train.curves import curve, plot_curves, read_run



def run_config(run: Path) -> dict:
    with safe_open(str(run / "checkpoint.safetensors"), framework="pt") as f:
        return json.loads(f.metadata()["config"])  # what the run trained with, flags included


def wall_minutes(records: list[dict]) -> float:
    """Training wall time; ``elapsed_s`` restarts at every resume, so the segments are added up."""
    total, prev = 0.0, 0.0
    for r in records:
        if "elapsed_s" not in r:
            continue
        if r["elapsed_s"] < prev:
            total += prev
        prev = r["elapsed_s"]
    return (total + prev) / 60


def comparison_row(name: str, run: Path, c: dict, at_pairs: int | None) -> str:
    cfg = run_config(run)
    val = [p for p in c["validation"] if p["pairs"] > 0 and (at_pairs is None or p["pairs"] <= at_pairs)]
    best = max(val, key=lambda p: p["mma5_overall_enh"], default=None)
    last = val[-1] if val else None
    ratio = [p for p in c["ap_ratio"] if at_pairs is None or p["pairs"] <= at_pairs]
    fmt = (lambda p: "-" if p is None else " / ".join(
        "-" if p[f"rg5_{s}"] is None else f"{p[f'rg5_{s}']:+.2f}" for s in ("overall", "illumination", "viewpoint")))
    opts = ", ".join(f"{k} {cfg.get(k)}" for k in ("lr", "boost_weight", "nce_weight", "binary_loss", "identity_fraction"))
    return (f"| {name} | {opts} | {last['pairs'] if last else 0} | {fmt(best)} | {fmt(last)} | "
            f"{ratio[-1]['ratio']:.3f} |" if ratio else f"| {name} | {opts} | 0 | - | - | - |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("preset", choices=("orb", "sift"))
    ap.add_argument("run", type=Path)
    ap.add_argument("--compare", type=Path, action="append", default=[])
    ap.add_argument("--bench", type=Path, default=Path("runs/eval_skimage"))
    ap.add_argument("--no-install", action="store_true")
    ap.add_argument("--command", default=None, help="the training command, for the card")
    args = ap.parse_args()
    preset, run = args.preset, args.run
    weights_dir = Path(__file__).resolve().parents[1] / "src" / "descpp" / "weights"
    source = run / "best.safetensors"
    target = weights_dir / f"{preset}.safetensors"
    if not args.no_install:
        shutil.copyfile(source, target)
    with safe_open(str(source), framework="pt") as f:
        shipped_step = int(f.metadata()["steps"])
    cfg = run_config(run)

    root = args.bench / "synth-hpatches"
    if not root.is_dir():
        synthesize(write_skimage_photos(args.bench / "photos")[0].parent, root, seed=0)
    methods = [parse_method(preset), parse_method(f"{preset}+descpp:{source}")]
    methods[1].name = f"{preset}+descpp (these weights)"
    for m in methods:
        m.n_features = 3000 if preset == "orb" else None
    results = evaluate(root, methods, cache_dir=args.bench / "cache")
    (run / "eval_skimage.json").write_text(json.dumps(results, indent=2))
    plot_mma(results, run / "eval_skimage.png")
    table = markdown_table(results)

    runs = {run.name: run, **{r.name: r for r in args.compare}}
    curves = {n: curve(read_run(r)) for n, r in runs.items()}
    curves_png = weights_dir / f"curves_{preset}.png"
    plot_curves(curves, curves_png, title=f"{preset}: validation gain and training AP ratio vs pairs seen")
    records = read_run(run)
    wall = wall_minutes(records)
    shortest = min(max((p["pairs"] for p in c["validation"]), default=0) for c in curves.values())
    rows = [comparison_row(n, runs[n], c, shortest) for n, c in curves.items()]
    val_photos = len(list(Path(cfg["val"]).iterdir())) if cfg.get("val") else 0
    train_photos = len(list(Path(cfg["data"].split(":", 1)[1]).iterdir()))

    card = weights_dir / "MODEL_CARD.md"
    text = card.read_text() if card.is_file() else "# Shipped Desc++ weights\n"
    heading = f"\n## `{preset}.safetensors`\n"
    if heading in text:
        start = text.index(heading)
        end = text.find("\n## `", start + len(heading))
        text = text[:start] + (text[end:] if end >= 0 else "")
    val_points = ", ".join(
        f"{p['pairs']}: {p['rg5_overall']:+.2f} %" for p in curves[run.name]["validation"] if p["rg5_overall"] is not None)
    text += f"""
## `{preset}.safetensors`

- Data: {train_photos} training images gathered from Debian packages (`descpp data gather`: game and
  desktop artwork, opencv-doc; reserved evaluation packages refused, de-duplicated against the
  evaluation photos), {val_photos} of them held out for validation ({2 * val_photos} synthetic HPatches sequences).
  Random {cfg['crop']} px crops, {cfg['identity_fraction']:.0%} of the pairs with photometric change only
  (as HPatches' illumination half and consecutive SLAM frames), the rest random homographies;
  {cfg['max_keypoints']} keypoints per view; new random views every epoch.
- Command: `{args.command or 'descpp train ... (see the comparison table)'}`
- Objective: FastAP with {cfg['loss_bins']} bins{', booster weight ' + str(cfg['boost_weight']) if cfg['boost_weight'] else ' without the booster term'}{' + ' + str(cfg['nce_weight']) + ' x softmax term (temperature ' + str(cfg['nce_temperature']) + ')' if cfg['nce_weight'] else ''};
  AdamW lr {cfg['lr']:g}, {cfg['warmup_steps']} warm-up steps, cosine; batch {cfg['batch_size']} pairs;
  {'bf16 autocast' if cfg['bf16'] else 'fp32'}; identity start.
- These weights: step {shipped_step} ({shipped_step * cfg['batch_size']} pairs), the best validation MMA@5 of the run
  (validation RG@5 overall by pairs seen: {val_points}).
- Machine: 2-core VM, {cfg.get('threads')} thread per run, two runs side by side; run wall time
  {wall:.0f} min. Evaluated on {device_description(torch.device('cpu'))}.
- Learning curves (`descpp curves {' '.join(str(r) for r in runs.values())} --plot curves.png`): `curves_{preset}.png`.

Equal-compute comparison (validation RG@5 all / i / v in %, best and last validation up to
{shortest} pairs, the pairs every run reached; training AP ratio of the last 25 steps):

| run | options | pairs | best RG@5 | last RG@5 | AP ratio |
|---|---|---|---|---|---|
""" + "\n".join(rows) + f"""

Benchmark: synthetic HPatches from scikit-image's bundled photos (never trained, tuned or selected
on; {results['n_pairs']['overall']} pairs), `python scripts/make_model_card.py {preset} {run}`:

{table}
"""
    card.write_text(text)
    print(table)


if __name__ == "__main__":
    main()
