"""Ground-truth labels and the FastAP booster loss (SPEC section 5)."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..ops.soft_histogram import soft_histograms

POS_PX = 3.0
NEG_PX = 16.0
BINS = 10
EPS = 1e-8


@dataclass
class Labels:
    """Anchor/candidate labels of one direction of a pair.

    ``anchors`` (A,) rows of the anchor set that have at least one positive; ``pos`` / ``neg``
    (A, M) boolean masks over the candidate set (neither = ignored); ``unmatched`` (U,) rows that
    have no correspondence at all (every candidate a negative): the keypoints that can only form
    wrong mutual matches.
    """

    anchors: torch.Tensor
    pos: torch.Tensor
    neg: torch.Tensor
    unmatched: torch.Tensor | None = None

    def to(self, device) -> "Labels":
        return Labels(*(None if v is None else v.to(device) for v in (self.anchors, self.pos, self.neg, self.unmatched)))


def make_labels(warped: torch.Tensor, valid: torch.Tensor, candidates: torch.Tensor,
                pos_px: float = POS_PX, neg_px: float = NEG_PX) -> Labels:
    """Labels from anchors warped into the other view.

    Args:
        warped: (N, 2) anchor keypoints mapped into the other view (pixels).
        valid: (N,) whether the warp is defined (inside the other view, depth consistent).
        candidates: (M, 2) keypoints of the other view.
    Chebyshev distance <= ``pos_px`` is positive, >= ``neg_px`` negative; anchors without a
    positive are dropped. Invalid anchors have no positives, so they are dropped too.
    """
    if len(warped) == 0 or len(candidates) == 0:
        empty = torch.zeros(0, len(candidates), dtype=torch.bool, device=candidates.device)
        none = torch.zeros(0, dtype=torch.long, device=candidates.device)
        return Labels(none, empty, empty, none)
    dist = (warped[:, None, :] - candidates[None, :, :]).abs().amax(-1)
    pos = (dist <= pos_px) & valid[:, None]
    neg = (dist >= neg_px) | ~valid[:, None]
    keep = pos.any(1).nonzero().squeeze(1)
    return Labels(keep, pos[keep], neg[keep], neg.all(1).nonzero().squeeze(1))


def distance_map(dim: int, binary: bool) -> tuple[float, float, float]:
    """The metric as an affine map of dot products: ``(offset, scale, max)`` with distance
    ``offset + scale * a.b``.

    Binary: Hamming on ±1 vectors, (D - a.b) / 2 in [0, D]. Float: squared L2 of unit vectors,
    2 - 2 a.b in [0, 4].
    """
    return (dim * 0.5, -0.5, float(dim)) if binary else (2.0, -2.0, 4.0)


def descriptor_distances(a: torch.Tensor, b: torch.Tensor, binary: bool) -> tuple[torch.Tensor, float]:
    """(A, D) x (M, D) -> (A, M) distances (:func:`distance_map`, clamped at 0) and the metric's maximum."""
    offset, scale, max_dist = distance_map(a.shape[1], binary)
    return (offset + scale * (a @ b.t())).clamp_min(0.0), max_dist


def soft_histogram(dist: torch.Tensor, mask: torch.Tensor, max_dist: float, bins: int = BINS) -> torch.Tensor:
    """Triangular-kernel histogram over ``bins + 1`` centres ``0, delta, ..., max_dist``: (A, bins+1).

    Each distance lies between two centres and splits its unit mass linearly between them, which
    is exactly the triangular kernel of width ``delta``, without an (A, M, bins) tensor.
    """
    delta = max_dist / bins
    pos = (dist / delta).clamp(0.0, float(bins))
    lo = pos.detach().floor().clamp_max(bins - 1)
    frac = pos - lo
    w = mask.to(dist.dtype)
    lo = lo.long()
    hist = dist.new_zeros(dist.shape[0], bins + 1)
    hist = hist.scatter_add(1, lo, (1.0 - frac) * w)
    return hist.scatter_add(1, lo + 1, frac * w)


def fast_ap(dist: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, max_dist: float,
            bins: int = BINS) -> torch.Tensor:
    """FastAP (Cakir et al.) per anchor from soft histograms of positives and negatives: (A,).

    On CPU both histograms come from one fused pass (:func:`descpp.ops.soft_histogram.soft_histograms`);
    elsewhere from :func:`soft_histogram`'s torch ops.
    """
    if dist.device.type == "cpu":
        return _ap_from_histograms(*soft_histograms(dist, pos, neg, max_dist, bins))
    h_pos, h_neg = soft_histogram(dist, pos, max_dist, bins), soft_histogram(dist, neg, max_dist, bins)
    return _ap_from_histograms(h_pos, h_neg, pos.sum(1).to(dist.dtype))


def _ap_from_histograms(h_pos: torch.Tensor, h_neg: torch.Tensor, n_pos: torch.Tensor) -> torch.Tensor:
    """(A, bins+1) histograms and (A,) positives' counts -> (A,) FastAP."""
    cum_pos = h_pos.cumsum(-1)
    cum_all = (h_pos + h_neg).cumsum(-1)
    return (h_pos * cum_pos / cum_all.clamp_min(EPS)).sum(-1) / n_pos.clamp_min(1.0)


def pair_ap(desc_a: torch.Tensor, desc_b: torch.Tensor, labels: Labels, binary: bool,
            bins: int = BINS) -> torch.Tensor:
    """Per-anchor AP of anchors ``desc_a[labels.anchors]`` against all of ``desc_b``: (A,).

    On CPU the fused histograms read the dot products directly (no (A, M) distance matrix).
    """
    anchors = desc_a[labels.anchors]
    if anchors.device.type == "cpu":
        offset, scale, max_dist = distance_map(anchors.shape[1], binary)
        return _ap_from_histograms(*soft_histograms(anchors @ desc_b.t(), labels.pos, labels.neg, max_dist,
                                                    bins, offset=offset, scale=scale))
    dist, max_dist = descriptor_distances(anchors, desc_b, binary)
    return fast_ap(dist, labels.pos, labels.neg, max_dist, bins)


def similarity(a: torch.Tensor, b: torch.Tensor, binary: bool) -> torch.Tensor:
    """(A, D) x (M, D) -> (A, M) similarity in [-1, 1]: ``a.b / D`` on ±1 vectors, cosine on unit ones."""
    sim = a @ b.t()
    return sim / a.shape[1] if binary else sim


def pair_nce(desc_a: torch.Tensor, desc_b: torch.Tensor, labels: Labels, binary: bool,
             temperature: float) -> torch.Tensor:
    """Per-anchor softmax cross-entropy over the other view: (A,).

    Similarity ``s = a.b / D`` (±1 vectors) or ``a.b`` (unit vectors), logits ``s / temperature``
    over every candidate that is not ignored; the target is the set of positives:
    ``logsumexp(all) - logsumexp(positives)`` >= 0. Unlike a hinge on distances it has no trivial
    minimum: identical descriptors give every candidate the same logit, i.e. the largest loss,
    ``log(#candidates / #positives)``.
    """
    logits = similarity(desc_a[labels.anchors], desc_b, binary) / temperature
    keep = labels.pos | labels.neg
    neg_inf = torch.finfo(logits.dtype).min
    all_ = torch.where(keep, logits, neg_inf).logsumexp(1)
    pos = torch.where(labels.pos, logits, neg_inf).logsumexp(1)
    return all_ - pos


def unmatched_nce(desc_a: torch.Tensor, desc_b: torch.Tensor, labels: Labels, binary: bool,
                  temperature: float, margin: float) -> torch.Tensor:
    """Per-row loss of the keypoints without a correspondence: (U,).

    A virtual "no match" candidate of similarity ``margin`` competes with every real candidate:
    ``logsumexp([margin, s_1, ..., s_M] / temperature) - margin / temperature`` >= 0, near 0 once
    every candidate is clearly below ``margin``. It pushes such keypoints away from all of the
    other view, so that they stop forming wrong mutual matches. Its trivial solutions would need
    every cross-view similarity low, which the positives' terms forbid; collapsed descriptors
    (all similarities 1) are its largest value, not a minimum.
    """
    if labels.unmatched is None or len(labels.unmatched) == 0:
        return desc_a.new_zeros(0)
    sim = similarity(desc_a[labels.unmatched], desc_b, binary)
    logits = torch.cat([sim.new_full((len(sim), 1), margin), sim], dim=1) / temperature
    return logits.logsumexp(1) - margin / temperature


def unmatched_excess(desc_a: torch.Tensor, desc_b: torch.Tensor, raw_a: torch.Tensor, raw_b: torch.Tensor,
                     labels: Labels, binary: bool, temperature: float) -> torch.Tensor:
    """Per-row hinge of the keypoints without a correspondence against the raw descriptors: (U,).

    With ``m(a, B) = temperature * logsumexp(a.B / temperature)`` the soft maximum similarity of a
    row to the other view, ``relu(m(enhanced) - m(raw)) / temperature``: zero while the enhancement
    leaves such a keypoint no closer to the other view than the raw descriptor is. Unlike
    :func:`unmatched_nce` it asks nothing where raw already keeps the row apart, and its reference
    moves with each row. Being no closer on average does not stop a row taking a mutual match: at
    weight 1.0 it halved itself while those matches stayed (model card, segment 12);
    :func:`unmatched_mutual` hinges the matches themselves. ``raw_a`` / ``raw_b``
    are (N, D) / (M, D) raw descriptors in the rows of ``desc_a`` / ``desc_b`` (no gradient).
    """
    if labels.unmatched is None or len(labels.unmatched) == 0 or len(desc_b) == 0:
        return desc_a.new_zeros(0)
    enh = similarity(desc_a[labels.unmatched], desc_b, binary).div(temperature).logsumexp(1)
    with torch.no_grad():
        raw = similarity(raw_a[labels.unmatched], raw_b, binary).div(temperature).logsumexp(1)
    return torch.relu(enh - raw)


def unmatched_mutual(desc_a: torch.Tensor, desc_b: torch.Tensor, raw_a: torch.Tensor, raw_b: torch.Tensor,
                     labels: Labels, binary: bool, temperature: float) -> torch.Tensor:
    """Per-row hinge of the keypoints without a correspondence on their soft chance of a mutual match: (U,).

    With ``P = softmax_rows(S / T) * softmax_columns(S / T)`` for the (N, M) similarities ``S`` of the
    two views (a soft version of "j is i's nearest neighbour and i is j's"), a row's chance of a mutual
    nearest-neighbour match is ``sum_j P_ij``; the term is ``relu(chance(enhanced) - chance(raw))``.
    Such a keypoint's every mutual match is wrong, and mutual matches are what evaluation counts: the
    zoom rows' extra wrong matches come from rows of both views that had none in raw, not from a
    higher similarity of their own (:func:`unmatched_excess` lowers that below raw and leaves them).
    ``raw_a`` / ``raw_b`` are (N, D) / (M, D) raw descriptors in the rows of ``desc_a`` / ``desc_b``
    (no gradient).
    """
    if labels.unmatched is None or len(labels.unmatched) == 0 or len(desc_b) == 0:
        return desc_a.new_zeros(0)

    def chance(a, b):
        logits = similarity(a, b, binary) / temperature
        return (logits.softmax(1) * logits.softmax(0))[labels.unmatched].sum(1)

    with torch.no_grad():
        raw = chance(raw_a, raw_b)
    return torch.relu(chance(desc_a, desc_b) - raw)


def soft_output_change(out: torch.Tensor, moved: torch.Tensor, binary: bool) -> torch.Tensor:
    """How far each keypoint's output moved, (N,) in [0, 1], differentiably: ``out`` and ``moved``
    (N, D) are the network's outputs for the same keypoints under two keypoint frames. The training
    counterpart of :func:`descpp.matching.output_change` (the measured figure, without gradient).
    Binary presets (tanh values in [-1, 1]): the mean squared change over 4, which for ±1 outputs is
    that function's fraction of flipped signs; float presets (unit vectors): the squared distance
    over 4, half its 1 - cosine."""
    sq = (out - moved).pow(2)
    return sq.mean(dim=-1) / 4 if binary else sq.sum(dim=-1) / 4


def booster_terms(ap_enh: torch.Tensor, ap_orig: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-anchor ``1 - AP_enh`` and ``relu(AP_orig / AP_enh - 1)`` (the latter without gradient
    through AP_orig)."""
    ap_term = 1.0 - ap_enh
    boost = torch.relu(ap_orig.detach() / ap_enh.clamp_min(EPS) - 1.0)
    return ap_term, boost
