"""Write what the C++ tests compare against: the exported ORB model and the Python Enhancer's output.

    python make_fixtures.py --out DIR [--weights default]

DIR/descpp_orb.pt           TorchScript export of the ORB preset (scan: the descpp::selective_scan op)
DIR/orb_<N>.bin             N = 0, 1, 1000, 2000, 3000: int32 N, W, H; float32 (N, 4) keypoints
                            (x, y, size, angle in degrees, cv2.KeyPoint's); uint8 (N, 32) raw ORB
                            descriptors; uint8 (N, 32) descpp.Enhancer's output (fp32)
DIR/descpp_orb_int8.pt      the same network with int8 linear layers (``descpp export --dtype int8``)
DIR/orb_int8_<N>.bin        as orb_<N>.bin, with descpp.Enhancer's output in dtype="int8"
DIR/sift.pt                 TorchScript export of the SIFT preset (the kit must refuse it: 128-d)
DIR/scan.bin                int32 Bt, L, E, S; float32 u, delta, A, B, C, D and the reference y

Keypoints come from OpenCV's ORB on a generated texture (no image files, nothing downloaded).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from descpp import Enhancer, load_model
from descpp.export import export_torchscript
from descpp.features.opencv import features_from_cv2
from descpp.model.quantized import quantize_int8
from descpp.ops.scan import scan_reference

SIZES = (0, 1, 1000, 2000, 3000)


def texture(width: int = 1280, height: int = 960, seed: int = 0) -> np.ndarray:
    """Grey image with detail at several scales (blurred noise plus random rectangles)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width), np.float32)
    for sigma, weight in ((1.0, 0.5), (3.0, 1.0), (9.0, 1.5)):
        img += weight * cv2.GaussianBlur(rng.standard_normal((height, width)).astype(np.float32), (0, 0), sigma)
    img = (img - img.min()) / (img.max() - img.min()) * 180.0
    for _ in range(300):
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        w, h = int(rng.integers(8, 80)), int(rng.integers(8, 80))
        img[y:y + h, x:x + w] += float(rng.uniform(-60, 60))
    return np.clip(img, 0, 255).astype(np.uint8)


def write_case(path: Path, keypoints, raw: np.ndarray, expected: np.ndarray, size: tuple[int, int]) -> None:
    n = len(keypoints)
    kp = np.array([(k.pt[0], k.pt[1], k.size, k.angle) for k in keypoints], np.float32).reshape(n, 4)
    with open(path, "wb") as f:
        np.array([n, size[0], size[1]], np.int32).tofile(f)
        kp.tofile(f)
        raw.reshape(n, 32).astype(np.uint8).tofile(f)
        expected.reshape(n, 32).astype(np.uint8).tofile(f)


def write_scan(path: Path, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    bt, length, e, s = 2, 333, 24, 16
    u = torch.randn(bt, length, e, generator=g)
    delta = torch.rand(bt, length, e, generator=g) * 0.5 + 0.01
    a = -torch.rand(e, s, generator=g) * 4.0 - 0.1
    b, c = torch.randn(bt, length, s, generator=g), torch.randn(bt, length, s, generator=g)
    d = torch.randn(e, generator=g)
    y = scan_reference(u, delta, a, b, c, d)
    with open(path, "wb") as f:
        np.array([bt, length, e, s], np.int32).tofile(f)
        for t in (u, delta, a, b, c, d, y):
            t.numpy().astype(np.float32).tofile(f)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--weights", default="default")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    enhancer = Enhancer("orb", args.weights, device="cpu", dtype="fp32")
    int8 = Enhancer("orb", args.weights, device="cpu", dtype="int8")
    export_torchscript(enhancer.model, out / "descpp_orb.pt", scan="op")
    export_torchscript(quantize_int8(enhancer.model), out / "descpp_orb_int8.pt", scan="op")
    export_torchscript(load_model("sift"), out / "sift.pt", scan="op")
    image = texture()
    size = (image.shape[1], image.shape[0])
    for n in SIZES:
        kps, desc = cv2.ORB_create(max(n, 2), 1.2, 8).detectAndCompute(image, None)
        kps, desc = list(kps)[:n], (np.zeros((0, 32), np.uint8) if desc is None else desc[:n])
        if len(kps) != n:
            raise RuntimeError(f"the texture gave {len(kps)} ORB keypoints, {n} wanted")
        feats = features_from_cv2(kps, desc, size)
        write_case(out / f"orb_{n}.bin", kps, desc, enhancer.enhance(feats)["descriptors"], size)
        write_case(out / f"orb_int8_{n}.bin", kps, desc, int8.enhance(feats)["descriptors"], size)
    write_scan(out / "scan.bin")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
