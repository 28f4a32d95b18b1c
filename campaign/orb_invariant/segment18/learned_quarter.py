"""Prototype (not in the package): a learned quarter for the keypoint frame, so that both views of a pair hand the
shipped ORB file the same frame.

Segment 17 found that uo keeps its gain in any frame both views share (turned 90°: +5.70 %) and that the 4-fold
angle of the ORB orientations (a quarter of arg mean exp(4i theta)) fixes a view's frame within a few degrees on
photos, but that no 1-fold statistic picks the quarter turn reliably (17-50 % of views miss by more than 45°). This
scores the four quarter turns of the 4-fold-turned frame with a small permutation-invariant network (a per-keypoint
MLP on position, orientation, scale and descriptor bits, mean-pooled, one score a frame), trained to put the
upright photograph's up on top. A camera roll shifts the four candidate frames cyclically, so the pick is
roll-equivariant by construction up to the 4-fold angle's error and the keypoints the extractor finds again.

    python learned_quarter.py views FOLDER[,FOLDER...] OUT.npz --per-photo 12 [--seed S]
    python learned_quarter.py train TRAIN.npz VAL.npz OUT.safetensors
    python learned_quarter.py agreement VAL.npz PER_PHOTO SCORER...     # segment18/quarter_agreement.txt

LQ_BITS=0 trains the geometry-only scorer. Segment 18 measured the pick's agreement only (model card); the scorer
never reached the ~95 % a single file would need, so it was not plugged into the network.

Run from the repository root with the pools of scripts/gather_pool.sh. Train only on the training pool's
photographs (runs/pool/photos, runs/pool/photos2); runs/pool/val_photos is the held-out check.
"""
import math
import os
import sys
import time

import numpy as np
import torch
from torch import nn

from descpp.config import get_config
from descpp.data.augment import photometric, random_orbit_homography, warp_image, warp_points
from descpp.data.images import limit_side, list_images, read_image
from descpp.features import extract
from descpp.inputs import normalize_keypoints, prepare_inputs, roll_geometry

CONFIG = get_config("orb")
QUARTERS = 4
BITS = os.environ.get("LQ_BITS", "1") == "1"  # LQ_BITS=0: the scorer reads the geometry only


def four_fold_angle(oris) -> float:
    return float(np.angle(np.exp(4j * np.asarray(oris, float)).mean()) / 4)


def candidate_frames(geo: np.ndarray, psi4: float) -> np.ndarray:
    """(4, N, G): the geometry inputs turned back by psi4 + i * 90 degrees, i = 0..3 (as frame_variants turns)."""
    return np.stack([roll_geometry(geo, CONFIG, -(psi4 + i * math.pi / 2)) for i in range(QUARTERS)])


def scorer_inputs(frames: np.ndarray, bits: np.ndarray) -> np.ndarray:
    """(4, N, 4 + 4 + D) float32: x, y, x^2 - y^2, 2xy, cos / sin of the orientation, log scale, 1, the bits."""
    x, y, size, ang = (frames[..., i] for i in range(4))
    geo = np.stack([x, y, x * x - y * y, 2 * x * y, np.cos(ang), np.sin(ang), np.log(np.maximum(size, 1e-3)),
                    np.ones_like(x)], -1)
    if not BITS:
        return geo.astype(np.float32)
    return np.concatenate([geo, np.broadcast_to(bits, frames.shape[:2] + bits.shape[-1:])], -1).astype(np.float32)


class QuarterScorer(nn.Module):
    """One score per candidate frame: (B?, 4, N, F) -> (B?, 4); a mask (B?, N) leaves out padded keypoints."""

    def __init__(self, features: int = 8 + 256, hidden: int = 64):
        super().__init__()
        self.point = nn.Sequential(nn.Linear(features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.head = nn.Linear(hidden, 1)

    def forward(self, x, mask=None):
        h = self.point(x)
        if mask is None:
            pooled = h.mean(-2)
        else:
            m = mask.unsqueeze(-2).unsqueeze(-1).to(h.dtype)              # (B, 1, N, 1)
            pooled = (h * m).sum(-2) / m.sum(-2).clamp_min(1)
        return self.head(pooled).squeeze(-1)


def view_record(feats: dict, up: np.ndarray | None):
    """Prepared inputs of one view: geometry (N, 4) and bits (N, 256) in Z-order, psi4, the target quarter."""
    desc, geo, _ = prepare_inputs(CONFIG, feats)
    psi4 = four_fold_angle(feats["oris"]) if len(geo) else 0.0
    target = -1
    if up is not None:  # up: two points (2, 2) normalised like the keypoints, centre and a step towards up
        marker = np.zeros((2, geo.shape[1]), np.float32)
        marker[:, :2] = up
        rolled = candidate_frames(marker, psi4)                              # (4, 2, G)
        v = rolled[:, 1, :2] - rolled[:, 0, :2]
        target = int(np.argmax(-v[:, 1] / np.maximum(np.linalg.norm(v, axis=1), 1e-9)))  # image y points down
    return geo, (desc > 0).astype(np.uint8), psi4, target


def make_views(folders: str, out: str, per_photo: int, seed: int):
    paths = [p for f in folders.split(",") for p in list_images(f)]
    geos, bits, psis, targets, counts = [], [], [], [], []
    t0 = time.time()
    for j, path in enumerate(paths):
        img = limit_side(read_image(path), 640)
        h, w = img.shape[:2]
        rng = np.random.default_rng([seed, j])
        for k in range(per_photo):
            H = np.eye(3) if k == 0 else random_orbit_homography(rng, w, h, 180.0, 2.0, 60.0, rng.uniform(0.3, 1))
            view = warp_image(img, H)
            if rng.uniform() < 0.5:
                view = photometric(view, rng, rng.uniform(0.3, 1.0))
            feats = extract(view, "orb", n_features=2000)
            c = np.array([[w / 2, h / 2], [w / 2, h / 2 - 20]])
            up = normalize_keypoints(warp_points(H, c), (w, h))
            geo, b, psi4, target = view_record(feats, up)
            geos.append(geo), bits.append(b), psis.append(psi4), targets.append(target), counts.append(len(geo))
        if j % 20 == 0:
            print(f"{j + 1}/{len(paths)} photos, {time.time() - t0:.0f} s", flush=True)
    np.savez_compressed(out, geo=np.concatenate(geos), bits=np.packbits(np.concatenate(bits), axis=1),
                        psi4=np.array(psis, np.float32), target=np.array(targets), counts=np.array(counts))


def load_views(path: str):
    z = np.load(path)
    offsets = np.concatenate([[0], np.cumsum(z["counts"])])
    bits = np.unpackbits(z["bits"], axis=1)[:, :256]  # 0 / 1, made +-1 per batch (all at once would not fit)
    geo = z["geo"]
    views = [(geo[a:b], bits[a:b], float(p), int(t))
             for a, b, p, t in zip(offsets[:-1], offsets[1:], z["psi4"], z["target"])]
    return [v for v in views if len(v[0]) >= 16]


def batch(views, max_points: int, rng):
    """(B, 4, M, F) inputs, (B, M) mask, (B,) targets; each view's keypoints subsampled to at most max_points."""
    xs, masks, ts = [], [], []
    for geo, bits, psi4, t in views:
        idx = rng.permutation(len(geo))[:max_points] if rng is not None else np.arange(min(len(geo), max_points))
        x = scorer_inputs(candidate_frames(geo[idx], psi4), bits[idx].astype(np.float32) * 2 - 1)
        pad = max_points - len(idx)
        xs.append(np.pad(x, ((0, 0), (0, pad), (0, 0)))), masks.append(np.arange(max_points) < len(idx)), ts.append(t)
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(masks)), torch.tensor(ts)


def accuracy(model, views) -> float:
    model.eval()
    hits = 0
    with torch.no_grad():
        for i in range(0, len(views), 16):
            x, m, t = batch(views[i:i + 16], 2000, None)
            hits += int((model(x, m).argmax(-1) == t).sum())
    model.train()
    return hits / len(views)


def train(train_npz: str, val_npz: str, out: str, epochs: int = 30):
    from safetensors.torch import save_file

    torch.manual_seed(0)
    tr, va = load_views(train_npz), load_views(val_npz)
    print(f"{len(tr)} training views, {len(va)} held-out views; target shares",
          np.bincount([v[3] for v in tr], minlength=4) / len(tr), flush=True)
    model = QuarterScorer(8 + 256 * BITS)
    opt = torch.optim.AdamW(model.parameters(), 3e-3, weight_decay=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    rng = np.random.default_rng(0)
    best = -1.0
    for epoch in range(epochs):
        order = rng.permutation(len(tr))
        total = 0.0
        for i in range(0, len(order), 16):
            x, m, t = batch([tr[k] for k in order[i:i + 16]], 512, rng)
            loss = nn.functional.cross_entropy(model(x, m), t)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(t)
        sched.step()
        acc = accuracy(model, va)
        print(f"epoch {epoch + 1}: loss {total / len(tr):.3f}, held-out accuracy {acc:.3f}", flush=True)
        if acc > best:
            best = acc
            save_file({k: v.contiguous() for k, v in model.state_dict().items()}, out,
                      {"held_out_accuracy": f"{acc:.4f}", "epoch": str(epoch + 1)})


def load_scorer(path: str) -> QuarterScorer:
    from safetensors.torch import load_file

    global BITS
    state = load_file(path)
    BITS = state["point.0.weight"].shape[1] > 8  # the inputs the file was trained on
    model = QuarterScorer(state["point.0.weight"].shape[1])
    model.load_state_dict(state)
    return model.eval()


def agreement(val_npz: str, per_photo: int, scorers: list[str]):
    """Per way, the share of warped views whose pick is the scene frame their photograph's unwarped view (the first
    of each ``per_photo``) picks, and the share that put up on top."""
    views = load_views(val_npz)

    def report(name, picks):
        rel = [(p - v[3]) % 4 for p, v in zip(picks, views)]
        same = [rel[i] == rel[i - i % per_photo] for i in range(len(views)) if i % per_photo]
        print(f"{name}: same frame as the photo's unwarped view {np.mean(same):.3f}; upright "
              f"{np.mean([r == 0 for r in rel]):.3f} ({len(views)} views)")

    report("canon41", [int(np.round((float(np.angle(np.exp(1j * g[:, 3]).mean())) - p) / (math.pi / 2))) % 4
                       for g, _, p, _ in views])
    for path in scorers:
        model, picks = load_scorer(path), []
        with torch.no_grad():
            for geo, bits, psi4, _ in views:
                x = scorer_inputs(candidate_frames(geo, psi4), bits.astype(np.float32) * 2 - 1)
                picks.append(int(model(torch.from_numpy(x)).argmax()))
        report(path, picks)


def main():
    mode, *args = sys.argv[1:]
    if mode == "views":
        folders, out, *rest = args
        per_photo = int(rest[rest.index("--per-photo") + 1]) if "--per-photo" in rest else 12
        seed = int(rest[rest.index("--seed") + 1]) if "--seed" in rest else 0
        make_views(folders, out, per_photo, seed)
    elif mode == "train":
        train(*args)
    elif mode == "agreement":
        agreement(args[0], int(args[1]), args[2:])
    else:
        raise SystemExit(f"unknown mode {mode!r}: views, train or agreement")


if __name__ == "__main__":
    main()
