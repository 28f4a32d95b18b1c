"""Prototype (not in the package): the shipped ORB file under the roll ensemble K=4, alone and after a roll of the
keypoint frame to the 4-fold mean of ORB's orientations (minus a quarter of the angle of mean exp(4i*theta)).

    python upright_roll_ensemble.py val WEIGHTS OUT.json        # RG@5 on 48 held-out sequences: plain, roll4, upright4+roll4
    python upright_roll_ensemble.py textures WEIGHTS OUT.json   # the held-out textures' rotation rows: roll4, upright4+roll4

Run from the repository root with the pools of scripts/gather_pool.sh (runs/pool/val, any run's val_hpatches).
"""
import json
import sys

import numpy as np

import descpp.api as api
from descpp.eval import hpatches
from descpp.eval.invariance import Change, evaluate_invariance
from descpp.inputs import prepare_inputs, roll_geometry
from descpp.methods import parse_method

mode, weights, out = sys.argv[1:4]
plain_prepare = api.Enhancer.prepare


def upright_prepare(self, features):
    desc, geo, perm = prepare_inputs(self.config, features)
    if len(geo):
        psi = np.angle(np.exp(4j * np.asarray(features["oris"], float)).mean()) / 4
        geo = roll_geometry(geo, self.config, -psi).astype(np.float32)
    return desc, geo, perm


variants = [("roll4", plain_prepare, 4), ("upright4+roll4", upright_prepare, 4)]
if mode == "val":
    variants.insert(0, ("plain", plain_prepare, None))
res = {}
for name, prepare, k in variants:
    api.Enhancer.prepare = prepare
    if mode == "val":
        ms = [parse_method("orb", 3000), parse_method(f"orb+descpp:{weights}", 3000, "fp32", k)]
        r = hpatches.evaluate("runs/orb_inv/rz2u/val_hpatches", ms, cache_dir=f"runs/canon/h48_{name}",
                              progress=False, max_sequences=48)
        res[name] = {n: v.get("rg5") for n, v in r["methods"].items()}
    else:
        ms = [parse_method(f"orb+descpp:{weights}", 2000, "fp32", k)]
        r = evaluate_invariance("runs/pool/val", ms, [Change("rotation", v) for v in (30, 60, 90, 180)],
                                cache_dir="runs/diag/cache_art", progress=False)
        e = r["methods"][ms[0].name]
        res[name] = {"delta3": e["delta3"], "se": e["delta3_se"]}
    print(name, res[name], flush=True)
json.dump(res, open(out, "w"))
