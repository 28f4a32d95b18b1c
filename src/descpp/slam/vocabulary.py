"""ORB vocabularies in DBoW2's text format (``ORBvoc.txt``), built by hierarchical k-medians.

File format, as ORB-SLAM's ``TemplatedVocabulary::loadFromTextFile`` reads it: a header line
``k L scoring weighting``, then one line per node except the root, in id order (node ids 1, 2, ...):
``parent_id is_leaf b0 ... b31 weight`` — the 32 descriptor bytes as integers. Leaves are the words;
internal nodes carry weight 0. Scoring 0 is L1 and weighting 0 TF-IDF, as in ORBvoc.txt.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..matching import hamming_distances


@dataclass
class Vocabulary:
    k: int
    L: int
    scoring: int = 0
    weighting: int = 0
    parents: list[int] = field(default_factory=lambda: [-1])          # node 0 is the root
    descriptors: list[np.ndarray] = field(default_factory=lambda: [np.zeros(32, np.uint8)])
    is_leaf: list[bool] = field(default_factory=lambda: [False])
    weights: list[float] = field(default_factory=lambda: [0.0])

    @property
    def n_words(self) -> int:
        return int(sum(self.is_leaf))

    def add_node(self, parent: int, desc: np.ndarray, leaf: bool, weight: float = 0.0) -> int:
        self.parents.append(parent)
        self.descriptors.append(np.asarray(desc, np.uint8))
        self.is_leaf.append(leaf)
        self.weights.append(weight)
        return len(self.parents) - 1

    def children(self) -> dict[int, list[int]]:
        out: dict[int, list[int]] = {}
        for node, parent in enumerate(self.parents[1:], start=1):
            out.setdefault(parent, []).append(node)
        return out

    def transform(self, desc: np.ndarray) -> np.ndarray:
        """Word (leaf node id) of each descriptor: descend to the closest child by Hamming."""
        kids = self.children()
        nodes = np.zeros(len(desc), np.int64)
        for i, d in enumerate(desc):
            node = 0
            while node in kids:
                c = kids[node]
                dist = hamming_distances(d[None], np.stack([self.descriptors[j] for j in c]))[0]
                node = c[int(np.argmin(dist))]
            nodes[i] = node
        return nodes


def _majority(desc: np.ndarray) -> np.ndarray:
    """Bitwise median (majority vote) of packed binary descriptors: the k-medians centre."""
    bits = np.unpackbits(desc, axis=1)
    return np.packbits(bits.sum(0) * 2 >= len(desc))


def _kmedians(desc: np.ndarray, k: int, rng: np.random.Generator, iters: int = 10):
    """k-medians with k-means++ seeding under Hamming distance: (centres, labels)."""
    centres = [desc[rng.integers(len(desc))]]
    for _ in range(1, k):
        d = hamming_distances(desc, np.stack(centres)).min(1).astype(np.float64) ** 2
        if d.sum() == 0:
            break
        centres.append(desc[rng.choice(len(desc), p=d / d.sum())])
    centres = np.stack(centres)
    labels = np.zeros(len(desc), np.int64)
    for it in range(iters):
        new = hamming_distances(desc, centres).argmin(1)
        if it and np.array_equal(new, labels):
            break
        labels = new
        centres = np.stack([_majority(desc[labels == c]) if (labels == c).any() else centres[c]
                            for c in range(len(centres))])
    return centres, labels


def build_vocabulary(descriptors_per_image: list[np.ndarray], k: int = 10, L: int = 6,
                     seed: int = 0) -> Vocabulary:
    """Hierarchical k-medians over all descriptors, then TF-IDF weights (idf = log(N / n_i))."""
    if not 2 <= k <= 20 or not 1 <= L <= 10:
        raise ValueError("DBoW2 needs 2 <= k <= 20 and 1 <= L <= 10")
    desc = np.concatenate([np.asarray(d, np.uint8).reshape(-1, 32) for d in descriptors_per_image])
    if len(desc) == 0:
        raise ValueError("no descriptors to build a vocabulary from")
    voc = Vocabulary(k, L)
    rng = np.random.default_rng(seed)
    stack = [(0, np.arange(len(desc)), 1)]
    while stack:
        parent, idx, level = stack.pop(0)
        if len(idx) <= k or level > L:
            centres, labels = desc[idx], np.arange(len(idx))
        else:
            centres, labels = _kmedians(desc[idx], k, rng)
        for c, centre in enumerate(centres):
            members = idx[labels == c]
            leaf = level == L or len(members) <= 1
            node = voc.add_node(parent, centre, leaf)
            if not leaf:
                stack.append((node, members, level + 1))
    # IDF over images: words seen in few images weigh more.
    n_images = len(descriptors_per_image)
    seen = np.zeros(len(voc.parents), np.int64)
    for d in descriptors_per_image:
        if len(d):
            seen[np.unique(voc.transform(np.asarray(d, np.uint8)))] += 1
    for node in range(1, len(voc.parents)):
        if voc.is_leaf[node]:
            voc.weights[node] = float(np.log(n_images / seen[node])) if seen[node] else 0.0
    return voc


def save_text(voc: Vocabulary, path: str | Path):
    lines = [f"{voc.k} {voc.L} {voc.scoring} {voc.weighting}"]
    for node in range(1, len(voc.parents)):
        d = " ".join(str(int(b)) for b in voc.descriptors[node])
        lines.append(f"{voc.parents[node]} {int(voc.is_leaf[node])} {d} {voc.weights[node]:.6f}")
    # No newline after the last node: ORB-SLAM2's loader (unpatched) reads one as an empty node.
    Path(path).write_text("\n".join(lines))


def load_text(path: str | Path) -> Vocabulary:
    """Read a DBoW2 text vocabulary, checking the constraints ORB-SLAM's loader checks."""
    with open(path) as f:
        header = f.readline().split()
        if len(header) != 4:
            raise ValueError(f"{path}: the first line must be 'k L scoring weighting'")
        k, L, scoring, weighting = (int(v) for v in header)
        if not (0 <= k <= 20 and 1 <= L <= 10 and 0 <= scoring <= 5 and 0 <= weighting <= 3):
            raise ValueError(f"{path}: header out of range (k {k}, L {L}, scoring {scoring}, weighting {weighting})")
        voc = Vocabulary(k, L, scoring, weighting)
        for n, line in enumerate(f, start=2):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 35:
                raise ValueError(f"{path}:{n}: expected parent, leaf flag, 32 bytes and a weight")
            parent = int(parts[0])
            if not 0 <= parent < len(voc.parents):
                raise ValueError(f"{path}:{n}: parent {parent} is not an earlier node")
            voc.add_node(parent, np.array([int(b) for b in parts[2:34]], np.uint8),
                         bool(int(parts[1])), float(parts[34]))
    return voc
