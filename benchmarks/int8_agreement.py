"""How closely ``dtype="int8"`` (the CPU default where oneDNN's int8 GEMM is faster) follows fp32.

    python benchmarks/int8_agreement.py [--preset orb --preset sift] [--weights default]
                                        [--n-features 2000] [--json OUT]

For each preset it enhances the same features twice, once with an fp32 and once with an int8
``Enhancer``, on scikit-image's astronaut (the preset's own extractor) and on generated keypoints
(uniform positions on a 640 x 480 image, random descriptors, pyramid scales, any orientation).
Reported: ORB the share of output bits the two agree on, SIFT the mean cosine of the two outputs.
Run it whenever the shipped weights change: the README quotes its numbers.
"""
from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import skimage.data
import torch

from descpp import Enhancer
from descpp.binary import unpack_bits
from descpp.features import extract
from descpp.matching import output_change


def generated_features(preset: str, n: int, seed: int = 0) -> dict:
    """``n`` keypoints on a 640 x 480 image with the preset's descriptors and geometry:
    keypoints (n, 2), descriptors uint8 (n, 32) for ORB or unit float32 (n, 128) for SIFT,
    scales (n,), oris (n,) in radians."""
    rng = np.random.default_rng(seed)
    width, height = 640, 480
    if preset == "orb":
        descriptors = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    else:
        descriptors = rng.random((n, 128), dtype=np.float32)
        descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True)
    return {"keypoints": rng.uniform([0, 0], [width - 1, height - 1], (n, 2)).astype(np.float32),
            "descriptors": descriptors,
            "scales": (1.2 ** rng.integers(0, 8, n)).astype(np.float32),
            "oris": rng.uniform(0, 2 * np.pi, n).astype(np.float32),
            "image_size": np.array([width, height])}


def agreement(preset: str, fp32: np.ndarray, int8: np.ndarray) -> float:
    """ORB: share of equal bits of two packed (N, 32) arrays; SIFT: mean cosine of unit (N, 128) rows."""
    if preset == "orb":
        return 1.0 - output_change(unpack_bits(fp32), unpack_bits(int8), binary=True)
    return 1.0 - output_change(fp32, int8, binary=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", action="append", choices=["orb", "sift"])
    parser.add_argument("--weights", default="default")
    parser.add_argument("--n-features", type=int, default=2000)
    parser.add_argument("--json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    gray = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)
    results = []
    for preset in args.preset or ["orb", "sift"]:
        fp32 = Enhancer(preset, weights=args.weights, dtype="fp32")
        int8 = Enhancer(preset, weights=args.weights, dtype="int8")
        limit = {"n_features" if preset == "orb" else "max_features": args.n_features}
        inputs = {"astronaut": extract(gray, preset, **limit),
                  "generated": generated_features(preset, args.n_features)}
        for name, features in inputs.items():
            value = agreement(preset, fp32.enhance(features)["descriptors"],
                              int8.enhance(features)["descriptors"])
            measure = "bits equal" if preset == "orb" else "mean cosine"
            shown = f"{100 * value:.2f} %" if preset == "orb" else f"{value:.5f}"
            print(f"{preset:4s} {name:9s} {len(features['keypoints']):5d} keypoints  {measure} {shown}")
            results.append({"preset": preset, "input": name, "keypoints": len(features["keypoints"]),
                            "measure": measure, "value": value})
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"weights": args.weights, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
