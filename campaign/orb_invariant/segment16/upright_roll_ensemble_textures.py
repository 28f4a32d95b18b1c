"""Textures' rotation rows: the roll ensemble K=4, and an upright roll (4-fold mean of ORB orientations) before it."""
import json, sys, numpy as np
import descpp.api as api
from descpp.inputs import prepare_inputs, roll_geometry
from descpp.methods import parse_method
from descpp.eval.invariance import evaluate_invariance, Change
weights, out = sys.argv[1], sys.argv[2]
plain_prepare = api.Enhancer.prepare
def upright_prepare(self, features):
    desc, geo, perm = prepare_inputs(self.config, features)
    if len(geo):
        psi = np.angle(np.exp(4j * np.asarray(features["oris"], float)).mean()) / 4
        geo = roll_geometry(geo, self.config, -psi).astype(np.float32)
    return desc, geo, perm
res = {}
for name, prep in (("roll4", plain_prepare), ("upright4+roll4", upright_prepare)):
    api.Enhancer.prepare = prep
    ms = [parse_method(f"orb+descpp:{weights}", 2000, "fp32", 4)]
    r = evaluate_invariance("runs/pool/val", ms, [Change("rotation", v) for v in (30, 60, 90, 180)],
                            cache_dir="runs/diag/cache_art", progress=False)
    e = r["methods"][ms[0].name]
    res[name] = {"delta3": e["delta3"], "se": e["delta3_se"]}
    print(name, np.round(e["delta3"], 3), np.round(e["delta3_se"], 3), flush=True)
json.dump(res, open(out, "w"))
