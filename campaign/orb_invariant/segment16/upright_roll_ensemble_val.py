"""RG@5 on 48 held-out photo sequences: plain, the roll ensemble K, and an upright roll (k-fold mean of ORB orientations) before it."""
import json, sys, numpy as np
import descpp.api as api
from descpp.inputs import prepare_inputs, roll_geometry
from descpp.methods import parse_method
from descpp.eval import hpatches
weights, out = sys.argv[1], sys.argv[2]
plain_prepare = api.Enhancer.prepare
def upright_prepare(self, features):
    desc, geo, perm = prepare_inputs(self.config, features)
    if len(geo):
        psi = np.angle(np.exp(4j * np.asarray(features["oris"], float)).mean()) / 4
        geo = roll_geometry(geo, self.config, -psi).astype(np.float32)
    return desc, geo, perm
res = {}
for name, prep, k in (("plain", plain_prepare, None), ("roll4", plain_prepare, 4), ("upright4+roll4", upright_prepare, 4)):
    api.Enhancer.prepare = prep
    ms = [parse_method("orb", 3000), parse_method(f"orb+descpp:{weights}", 3000, "fp32", k)]
    r = hpatches.evaluate("runs/orb_inv/rz2u/val_hpatches", ms, cache_dir=f"runs/canon/h48_{name}", progress=False, max_sequences=48)
    res[name] = {n: v.get("rg5") for n, v in r["methods"].items()}
    print(name, res[name], flush=True)
json.dump(res, open(out, "w"))
