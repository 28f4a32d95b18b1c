"""Install a finished training run as shipped weights and write its model card.

    python scripts/make_model_card.py orb runs/orb     (after scripts/train_shipped.sh orb runs/orb)

Copies RUN/best.safetensors (the best validation epoch; RUN/model.safetensors, the last step, for runs
without validation) to src/descpp/weights/<preset>.safetensors, evaluates raw vs enhanced
on the synthetic HPatches benchmark built from scikit-image's photos (never used in training) and
writes the results into src/descpp/weights/MODEL_CARD.md (replacing that preset's section).
"""
from __future__ import annotations

import json
import shutil
import sys

import torch
from pathlib import Path
from safetensors import safe_open

from descpp.bench import device_description
from descpp.data.hpatches import synthesize
from descpp.data.images import write_skimage_photos
from descpp.eval.hpatches import evaluate
from descpp.eval.report import markdown_table, plot_mma
from descpp.methods import parse_method

preset, run = sys.argv[1], Path(sys.argv[2])
bench = Path(sys.argv[3]) if len(sys.argv) > 3 else Path("runs/eval_skimage")
weights_dir = Path(__file__).resolve().parents[1] / "src" / "descpp" / "weights"
target = weights_dir / f"{preset}.safetensors"
source = run / "best.safetensors" if (run / "best.safetensors").is_file() else run / "model.safetensors"
shutil.copyfile(source, target)
with safe_open(str(source), framework="pt") as f:
    shipped_step = int(f.metadata()["steps"])

log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
train_records = [r for r in log if "loss" in r]
last = train_records[-1]
tail = train_records[-20:]
mean = {k: sum(r[k] for r in tail) / len(tail) for k in ("loss", "ap", "ap_orig", "boost")}
val = [r for r in log if any(k.startswith("val_") for k in r)]
n_train = len(list((run / "images" / "train").iterdir()))
n_val = len(list((run / "images" / "val").iterdir()))
wall, prev = 0.0, 0.0  # elapsed_s restarts at every resume: add up the segments
for r in train_records:
    if r["elapsed_s"] < prev:
        wall += prev
    prev = r["elapsed_s"]
wall += prev

with safe_open(str(run / "checkpoint.safetensors"), framework="pt") as f:
    cfg = json.loads(f.metadata()["config"])  # what the run trained with, flags included
precision = "bf16 autocast" if cfg.get("bf16") else "fp32"
threads = cfg.get("threads", 1)

root = bench / "synth-hpatches"
if not root.is_dir():
    synthesize(write_skimage_photos(bench / "photos")[0].parent, root, seed=0)
ext = {"orb": "orb", "sift": "sift"}[preset]
methods = [parse_method(ext), parse_method(f"{ext}+descpp:{target}")]
methods[1].name = f"{ext}+descpp (these weights)"
if preset == "orb":
    for m in methods:
        m.n_features = 3000
results = evaluate(root, methods, cache_dir=bench / "cache")
(run / "eval_skimage.json").write_text(json.dumps(results, indent=2))
plot_mma(results, run / "eval_skimage.png")
table = markdown_table(results)

card = weights_dir / "MODEL_CARD.md"
text = card.read_text() if card.is_file() else (
    "# Shipped Desc++ weights\n\nTrained with descpp's own pipeline (`scripts/train_shipped.sh`), "
    "self-supervised homography pairs, FastAP booster loss.\n")
heading = f"\n## `{preset}.safetensors`\n"
if heading in text:  # replace this preset's previous section, keep the others
    start = text.index(heading)
    end = text.find("\n## `", start + len(heading))
    text = text[:start] + (text[end:] if end >= 0 else "")
text += f"""
## `{preset}.safetensors`

- Data: {n_train} training photos from Debian's `opencv-doc` (its sample photos and the photos of its
  HTML documentation; none of the reserved images), {n_val} held-out photos for validation. Random
  512 px crops, random homographies (perspective, rotation, scale), photometric and illumination
  changes, new random views every epoch; {ext} features ({'ORB-SLAM2-style, 1000 per view' if ext == 'orb' else 'pycolmap, authors options'}).
- Command: `bash scripts/train_shipped.sh {preset} {run}` (config `configs/{preset}_cpu.yaml`).
- Steps: {last['step']} optimiser steps of {cfg['batch_size']} pairs (AdamW {cfg['lr']:g}, {cfg['warmup_steps']} warm-up steps, cosine to 1 %, {precision},
  FastAP with {cfg.get('loss_bins', 10)} bins, dropout {cfg.get('dropout') if cfg.get('dropout') is not None else 'of the preset (0.1)'}), from the identity start (`DescPP.reset_to_identity`);
  these weights are those of step {shipped_step} ({'the best validation epoch' if source.name == 'best.safetensors' else 'the last step'}).
- Machine: 2-core VM, training on {threads} thread(s), at times shared with the other preset's run;
  wall time about {wall / 60:.0f} min. Evaluated on {device_description(torch.device('cpu'))}.
- Final training terms (mean of the last 20 steps): loss {mean['loss']:.3f}, AP enhanced {mean['ap']:.3f},
  AP raw {mean['ap_orig']:.3f}, booster {mean['boost']:.3f}.
- Validation MMA@3 per epoch (synthetic HPatches from the held-out photos): """ + \
    ", ".join(f"{r['step']}: {r.get(f'val_mma3_{ext}_enh', float('nan')):.3f} (raw {r.get(f'val_mma3_{ext}', float('nan')):.3f})" for r in val) + f"""
- Evaluation on a synthetic HPatches-format benchmark built from scikit-image's bundled photos
  (never used in training; {results['n_pairs']['overall']} pairs), `python scripts/make_model_card.py {preset} {run}`:

{table}
"""
card.write_text(text)
print(table)
