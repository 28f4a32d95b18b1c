"""Per-image MMA@3 deltas (enhanced - raw) for rotation rows: the sampling noise of a 12-image row."""
import json, sys, numpy as np
from descpp.methods import parse_method
from descpp.eval.invariance import evaluate_invariance, Change
from descpp.data.images import list_images
folder, weights, nf, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
m = [parse_method(f"orb+descpp:{weights}", nf, "fp32")]
ch = [Change("rotation", v) for v in (30, 60, 90, 180)]
rows = []
for p in list_images(folder):
    r = evaluate_invariance([p], m, ch, progress=False)
    rows.append(r["methods"][m[0].name]["delta3"])
d = np.array(rows)
res = {"folder": folder, "weights": weights, "labels": [c.label for c in ch], "per_image": d.tolist()}
rng = np.random.default_rng(0)
for j, c in enumerate(ch):
    boot = [d[rng.choice(len(d), 12, replace=False), j].mean() for _ in range(4000)]
    print(f"{c.label:16s} mean {d[:, j].mean():+.4f} sd {d[:, j].std(ddof=1):.4f} "
          f"12-image subsets: sd {np.std(boot):.4f}, P(<= mean-0.01) {np.mean(np.array(boot) <= d[:, j].mean() - 0.01):.2f}")
json.dump(res, open(out, "w"))
