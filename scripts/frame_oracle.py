"""How much of a network's viewpoint loss comes from reading the keypoint frame?

On the viewpoint sequences of an HPatches-layout folder (a training run's ``val_hpatches``, made
from held-out photos), each target image's ORB keypoints are enhanced three ways and matched
(mutual nearest neighbour) against the enhanced reference:

- ``own``: as any user runs it: its own Z-order and positions;
- ``ref order``: its rows in the Z-order of its keypoints mapped into the reference image
  (through the ground-truth homography): the order the reference gives the same scene points;
- ``ref order + positions``: also the position inputs of the mapped keypoints (scale and
  orientation stay as detected).

The oracles need the ground truth, so they are a diagnosis, not a method: a network whose MMA
rises under them has learned something useful that the frame of each view then spoils.

On the illumination sequences (the same geometry in both views) it then moves one input column
of the target's keypoints at a time, nothing else (image, Z-order and descriptors unchanged):
positions rotated 30 degrees about the image centre or shifted by 0.2 (normalised units,
~90 px at 640 px), orientations turned 30 degrees, scales times 1.5. A gain that survives a move
does not depend on that part of the frame.

    python scripts/frame_oracle.py runs/orb_inv/g/val_hpatches --sequences 24 \
        --weights shipped=default --weights segment1=campaign/orb_invariant/segment1.safetensors
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from descpp import Enhancer
from descpp.binary import pack_bits
from descpp.data.augment import warp_points
from descpp.data.images import read_image
from descpp.eval.hpatches import THRESHOLDS, pair_accuracy
from descpp.features import extract
from descpp.inputs import normalize_keypoints, reorder_rows
from descpp.matching import match
from descpp.zorder import inverse_permutation, zorder_permutation


def to_reference(xy: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Target keypoints (N, 2) mapped into the reference image by the inverse of H (ref -> target)."""
    return warp_points(np.linalg.inv(H), xy)


def enhanced_in_reference_frame(enhancer, feats: dict, H: np.ndarray, ref_size) -> tuple[np.ndarray, np.ndarray]:
    """Packed enhanced descriptors of ``feats`` (caller's order) with the rows in the reference
    frame's Z-order: with the target's own position inputs, and with the reference frame's."""
    desc, geo, perm = enhancer.prepare(feats)
    back = to_reference(np.asarray(feats["keypoints"], np.float64), H)
    order = zorder_permutation(back - back.min(0))
    moved = geo.copy()
    moved[:, :2] = normalize_keypoints(back[perm], ref_size)
    packed = []
    for g in (geo, moved):
        out = np.empty((len(order), desc.shape[1]), np.float32)
        out[order] = enhancer.run(*reorder_rows(desc, g, perm, order))
        packed.append(pack_bits(out))
    return packed[0], packed[1]


def evaluate(enhancer, sequences: list[Path], n_features: int) -> dict[str, list[float]]:
    """Mean MMA at every threshold of raw ORB and the three ways of enhancing the targets."""
    acc: dict[str, list] = {"raw": [], "own": [], "ref order": [], "ref order + positions": []}
    for seq in sequences:
        ref = read_image(seq / "1.ppm")
        fr = extract(ref, "orb", n_features=n_features)
        er = enhancer.enhance(fr)["descriptors"]
        size = (ref.shape[1], ref.shape[0])
        for i in range(2, 7):
            H = np.loadtxt(seq / f"H_1_{i}")
            ft = extract(read_image(seq / f"{i}.ppm"), "orb", n_features=n_features)
            order_only, order_and_positions = enhanced_in_reference_frame(enhancer, ft, H, size)
            targets = {"raw": ft["descriptors"], "own": enhancer.enhance(ft)["descriptors"],
                       "ref order": order_only, "ref order + positions": order_and_positions}
            for name, d2 in targets.items():
                _, idxs = match(fr["descriptors"] if name == "raw" else er, d2)
                acc[name].append(pair_accuracy(fr["keypoints"], ft["keypoints"], idxs, H))
    return {name: np.mean(v, axis=0).tolist() for name, v in acc.items()}


INPUT_MOVES = {"positions rotated 30 deg": ("rotate", 30.0), "positions shifted 0.2": ("shift", 0.2),
               "orientations +30 deg": ("orientation", 30.0), "scales x1.5": ("scale", 1.5)}


def moved_inputs(geo: np.ndarray, move: str, value: float) -> np.ndarray:
    """ORB geometry inputs (N, 4) = (x, y, scale, orientation) with one part moved."""
    g = geo.copy()
    t = np.deg2rad(value)
    if move == "rotate":
        g[:, :2] = geo[:, :2] @ np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]], np.float32)
    elif move == "shift":
        g[:, :2] = geo[:, :2] + np.float32(value)
    elif move == "orientation":
        g[:, 3] = np.mod(geo[:, 3] + t, 2 * np.pi)
    elif move == "scale":
        g[:, 2] = geo[:, 2] * np.float32(value)
    return g


def input_sensitivity(enhancer, sequences: list[Path], n_features: int) -> dict[str, float]:
    """MMA@3 on illumination sequences of raw ORB, of the enhanced targets as they are, and with
    each of :data:`INPUT_MOVES` applied to the targets' geometry inputs."""
    i3 = THRESHOLDS.index(3)
    acc: dict[str, list] = {}
    for seq in sequences:
        fr = extract(read_image(seq / "1.ppm"), "orb", n_features=n_features)
        er = enhancer.enhance(fr)["descriptors"]
        for i in range(2, 7):
            H = np.loadtxt(seq / f"H_1_{i}")
            ft = extract(read_image(seq / f"{i}.ppm"), "orb", n_features=n_features)
            desc, geo, perm = enhancer.prepare(ft)
            back = inverse_permutation(perm)
            pairs = {"raw": (fr["descriptors"], ft["descriptors"]), "as they are": (er, enhancer.enhance(ft)["descriptors"])}
            for name, (move, value) in INPUT_MOVES.items():
                pairs[name] = (er, pack_bits(enhancer.run(desc, moved_inputs(geo, move, value))[back]))
            for name, (d1, d2) in pairs.items():
                _, idxs = match(d1, d2)
                acc.setdefault(name, []).append(pair_accuracy(fr["keypoints"], ft["keypoints"], idxs, H)[i3])
    return {name: float(np.mean(v)) for name, v in acc.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path, help="HPatches-layout folder (v_* sequences with H_1_i)")
    ap.add_argument("--weights", action="append", required=True, help="NAME=FILE ('default': the shipped ORB weights)")
    ap.add_argument("--sequences", type=int, default=24, help="the first K viewpoint sequences")
    ap.add_argument("--n-features", type=int, default=2000)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    sequences = sorted(p for p in args.root.glob("v_*") if p.is_dir())[:args.sequences]
    illumination = sorted(p for p in args.root.glob("i_*") if p.is_dir())[:args.sequences]
    if not sequences or not illumination:
        raise SystemExit(f"{args.root} needs v_* and i_* sequences")
    i3 = THRESHOLDS.index(3)
    results = {}
    print(f"{len(sequences)} viewpoint and {len(illumination)} illumination sequences of {args.root}, "
          f"ORB {args.n_features}; MMA@3 (change against raw)")
    for spec in args.weights:
        name, _, path = spec.partition("=")
        enhancer = Enhancer("orb", weights=path, dtype="fp32")
        res = evaluate(enhancer, sequences, args.n_features)
        sens = input_sensitivity(enhancer, illumination, args.n_features)
        results[name] = {"viewpoint": res, "illumination_inputs_moved": sens}
        raw = res["raw"][i3]
        print(f"{name}, viewpoint: raw {raw:.4f} | " + " | ".join(
            f"{k} {v[i3]:.4f} ({100 * (v[i3] / raw - 1):+.1f} %)" for k, v in res.items() if k != "raw"))
        print(f"{name}, illumination: raw {sens['raw']:.4f} | " + " | ".join(
            f"{k} {v:.4f} ({100 * (v / sens['raw'] - 1):+.1f} %)" for k, v in sens.items() if k != "raw"))
    if args.json:
        Path(args.json).write_text(json.dumps({"sequences": [str(s) for s in sequences], "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
