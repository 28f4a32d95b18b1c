"""Prototype (not in the package): the shipped ORB file with its keypoint frame handled other ways at inference,
by patching ``Enhancer.prepare`` and ``RollEnsemble.forward``.

    python frame_variants.py val WEIGHTS OUT.json VARIANT...       # RG@5 on 48 held-out sequences
    python frame_variants.py textures WEIGHTS OUT.json VARIANT...  # the held-out textures' rotation rows, zoom 2x

VARIANT, one network pass unless said:
- ``turnD``: both views' frames turned by D degrees (does the gain survive a common turn?);
- ``canon1``: each view turned by minus the angle of mean exp(i theta) over ORB's orientations;
- ``canon41``: by minus the 4-fold angle (a quarter of arg mean exp(4i theta)) plus the quarter turn closest
  to the 1-fold angle;
- ``up4order``: inputs left in the image frame, rows in the Z-order of the pixel frame turned by minus the
  4-fold angle (so a roll moves the sequence order less);
- ``alphaA`` (4 passes): the roll ensemble with the unrolled term weighted 1 - A and the three quarter rolls
  A / 3 each (A = 0.75 is the plain ensemble);
- ``pick`` (4 passes): of the four quarter-roll terms, the one the network is surest of (largest mean |tanh|
  over the view's keypoints and bits); a camera quarter roll cyclically shifts the terms, so the same term
  wins in both views while the margin holds; ``up4pick``: the same after the 4-fold turn.

Run from the repository root with the pools of scripts/gather_pool.sh (runs/pool/val,
runs/orb_inv/rz2u/val_hpatches; raw ORB features are shared from runs/canon/h48_plain).
"""
import json
import math
import os
import sys

import numpy as np
import torch

import descpp.api as api
from descpp import roll_ensemble
from descpp.eval import hpatches
from descpp.eval.invariance import Change, evaluate_invariance
from descpp.inputs import prepare_inputs, reorder_rows, roll_geometry
from descpp.methods import parse_method
from descpp.zorder import zorder_permutation

PLAIN_FORWARD = roll_ensemble.RollEnsemble.forward
CHOICES = []  # pick: the winning term per view and its margin over the runner-up


def four_fold_angle(oris) -> float:
    return float(np.angle(np.exp(4j * np.asarray(oris, float)).mean()) / 4)


def frame_angle(oris, variant: str) -> float | None:
    """The angle (radians) a view's frame is turned back by, or None to leave it."""
    if variant.startswith("turn"):
        return -np.deg2rad(float(variant[4:]))
    if variant in ("canon1", "canon41"):
        psi1 = float(np.angle(np.exp(1j * np.asarray(oris, float)).mean()))
        if variant == "canon1":
            return psi1
        psi4 = four_fold_angle(oris)
        return psi4 + float(np.round((psi1 - psi4) / (np.pi / 2))) * np.pi / 2
    return four_fold_angle(oris) if variant == "up4pick" else None


def prepare_for(variant: str):
    def prepare(self, features):
        desc, geo, perm = prepare_inputs(self.config, features)
        if not len(geo):
            return desc, geo, perm
        if variant == "up4order":
            psi4 = four_fold_angle(features["oris"])
            c, s = np.cos(psi4), np.sin(psi4)
            xy = np.asarray(features["keypoints"], np.float64) @ np.array([[c, -s], [s, c]])
            order = zorder_permutation(xy - xy.min(0))
            return (*reorder_rows(desc, geo, perm, order), order)
        theta = frame_angle(features["oris"], variant)
        if theta is not None:
            geo = roll_geometry(geo, self.config, -theta).astype(np.float32)
        return desc, geo, perm
    return prepare


def terms(self, descriptors, geometry, mask):
    return torch.stack([self.net(descriptors, roll_geometry(geometry, self.config, 2 * math.pi * i / self.k), mask)
                        for i in range(self.k)])                     # (K, B?, N, D)


def weighted_forward(alpha: float):
    def forward(self, descriptors, geometry, mask=None):
        w = torch.tensor([1 - alpha] + [alpha / (self.k - 1)] * (self.k - 1))
        return (w.view(-1, *[1] * descriptors.dim()) * terms(self, descriptors, geometry, mask)).sum(0)
    return forward


def pick_forward(self, descriptors, geometry, mask=None):
    t = terms(self, descriptors, geometry, mask)
    conf = t.abs().mean(-1).mean(-1)                                 # (K, B?)
    best, top = conf.argmax(0), conf.sort(0, descending=True).values
    CHOICES.append((best.flatten().tolist(), (top[0] - top[1]).flatten().tolist()))
    return t.gather(0, best.view(1, *best.shape, 1, 1).expand(1, *t.shape[1:]))[0]


def set_up(variant: str) -> int | None:
    """Patch the Enhancer for ``variant``; the roll ensemble's K it runs with (None: the single network)."""
    api.Enhancer.prepare = prepare_for(variant)
    roll_ensemble.RollEnsemble.forward = PLAIN_FORWARD
    if variant.startswith("alpha"):
        roll_ensemble.RollEnsemble.forward = weighted_forward(float(variant[5:]))
        return 4
    if variant.endswith("pick"):
        roll_ensemble.RollEnsemble.forward = pick_forward
        return 4
    return None


def main():
    mode, weights, out, *variants = sys.argv[1:]
    res = json.load(open(out)) if os.path.exists(out) else {}
    for v in variants:
        k = set_up(v)
        CHOICES.clear()
        if mode == "val":
            cache = f"runs/canon/h48_{v}"
            os.makedirs(cache, exist_ok=True)
            if not os.path.exists(f"{cache}/orb-n3000"):
                os.symlink(os.path.abspath("runs/canon/h48_plain/orb-n3000"), f"{cache}/orb-n3000")
            ms = [parse_method("orb", 3000), parse_method(f"orb+descpp:{weights}", 3000, "fp32", k)]
            r = hpatches.evaluate("runs/orb_inv/rz2u/val_hpatches", ms, cache_dir=cache, progress=False,
                                  max_sequences=48)
            res[v] = {n: m.get("rg5") for n, m in r["methods"].items()}
        else:
            ms = [parse_method(f"orb+descpp:{weights}", 2000, "fp32", k)]
            r = evaluate_invariance("runs/pool/val", ms, [Change("rotation", a) for a in (30, 60, 90, 180)]
                                    + [Change("zoom", 2)], cache_dir=f"runs/canon/art_{v}", progress=False)
            e = r["methods"][ms[0].name]
            res[v] = {"delta3": e["delta3"], "se": e["delta3_se"]}
        if CHOICES:
            res[v + "_choices"] = CHOICES[:]
        print(v, res[v], flush=True)
        json.dump(res, open(out, "w"))


if __name__ == "__main__":
    main()
