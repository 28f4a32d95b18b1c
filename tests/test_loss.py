import numpy as np
import torch

from descpp.data.augment import warp_points
from descpp.train.loss import booster_terms, descriptor_distances, fast_ap, make_labels, pair_ap

from .conftest import random_model


def test_fast_ap_perfect_and_reversed_rankings():
    dist = torch.tensor([[0.1, 3.9, 3.8, 3.7, 3.6]])
    pos = torch.tensor([[True, False, False, False, False]])
    neg = ~pos
    assert fast_ap(dist, pos, neg, 4.0).item() == 1.0
    reversed_ = torch.tensor([[3.9, 0.1, 0.2, 0.3, 0.4]])
    assert fast_ap(reversed_, pos, neg, 4.0).item() < 0.3


def test_finer_histograms_resolve_close_negatives():
    # Positive at 0.10, negative at 0.30: the same 0.4-wide bin at 10 bins, apart at 40 (0.1 wide).
    dist = torch.tensor([[0.10, 0.30]])
    pos = torch.tensor([[True, False]])
    coarse, fine = fast_ap(dist, pos, ~pos, 4.0, bins=10).item(), fast_ap(dist, pos, ~pos, 4.0, bins=40).item()
    assert coarse < 0.8 and fine == 1.0


def test_ignored_candidates_do_not_count():
    dist = torch.tensor([[1.0, 0.1]])
    pos = torch.tensor([[True, False]])
    neg = torch.tensor([[False, False]])  # the closer candidate is in the ignore band
    assert fast_ap(dist, pos, neg, 4.0).item() == 1.0


def test_booster_terms():
    ap_e, ap_o = torch.tensor([0.5, 0.9]), torch.tensor([0.75, 0.45])
    ap_term, boost = booster_terms(ap_e, ap_o)
    torch.testing.assert_close(ap_term, torch.tensor([0.5, 0.1]))
    torch.testing.assert_close(boost, torch.tensor([0.5, 0.0]))
    _, b0 = booster_terms(torch.tensor([0.0]), torch.tensor([0.5]))
    assert torch.isfinite(b0).all()  # guarded division


def test_binary_distances_are_hamming():
    a = torch.tensor([[1.0, 1, -1, -1]])
    b = torch.tensor([[1.0, 1, -1, -1], [1.0, -1, 1, -1], [-1.0, -1, 1, 1]])
    d, m = descriptor_distances(a, b, binary=True)
    assert d.tolist() == [[0.0, 2.0, 4.0]] and m == 4.0


def test_labels_on_a_known_homography():
    H = np.array([[1, 0, 5], [0, 1, -2], [0, 0, 1]], float)
    anchors = np.array([[10, 10], [50, 50], [90, 20], [200, 200]], float)
    cands = np.array([[15, 8], [56, 52], [57, 48], [105, 18]], float)  # 0 px, 4 px, 2 px, 10 px
    warped = torch.from_numpy(warp_points(H, anchors)).float()
    valid = torch.tensor([True, True, True, False])
    lab = make_labels(warped, valid, torch.from_numpy(cands).float())
    assert lab.anchors.tolist() == [0, 1]  # anchor 2 has no candidate within 3 px, 3 is invalid
    assert lab.pos.tolist() == [[True, False, False, False], [False, False, True, False]]
    # Anchor 1: candidate 1 is 4 px away (ignored), candidates 0 and 3 are >= 16 px (negative).
    assert lab.neg.tolist()[1] == [True, False, False, True]


def test_gradient_flows_through_the_straight_through_sign():
    from descpp.model.descpp import straight_through_sign

    model = random_model("orb").train()
    d, k = torch.randn(40, 256).sign(), torch.randn(40, 4)
    e = straight_through_sign(model(d, k))
    assert set(e.unique().tolist()) <= {-1.0, 1.0}
    lab = make_labels(torch.rand(40, 2) * 10, torch.ones(40, dtype=torch.bool), torch.rand(40, 2) * 10)
    ap = pair_ap(e, e.flip(0), lab, binary=True)
    (1 - ap).mean().backward()
    assert model.final_proj.weight.grad.abs().sum() > 0
    assert model.denc.encoder[0].weight.grad.abs().sum() > 0


def test_nce_prefers_the_positive_and_cannot_collapse():
    from descpp.train.loss import Labels, pair_nce

    torch.manual_seed(0)
    b = torch.randn(50, 256).sign()
    a = b.clone()
    a[:, :40] *= -1  # each anchor is 40 bits from its own positive, ~128 from the others
    lab = Labels(torch.arange(50), torch.eye(50, dtype=torch.bool), ~torch.eye(50, dtype=torch.bool))
    good = pair_nce(a, b, lab, binary=True, temperature=0.05)
    assert (good >= 0).all() and good.mean() < 1.0
    collapsed = pair_nce(torch.ones(50, 256), torch.ones(50, 256), lab, binary=True, temperature=0.05)
    torch.testing.assert_close(collapsed, torch.full((50,), float(np.log(50))))
    assert collapsed.mean() > good.mean()  # identical descriptors are the worst case, not a minimum
    swapped = pair_nce(a, b.roll(1, 0), lab, binary=True, temperature=0.05)
    assert swapped.mean() > collapsed.mean()


def test_nce_ignores_the_ignore_band():
    from descpp.train.loss import Labels, pair_nce

    a = torch.tensor([[1.0, 0.0]])
    b = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    pos = torch.tensor([[True, False, False]])
    with_ignored = pair_nce(a, b, Labels(torch.tensor([0]), pos, torch.tensor([[False, False, True]])),
                            binary=False, temperature=0.1)
    as_negative = pair_nce(a, b, Labels(torch.tensor([0]), pos, torch.tensor([[False, True, True]])),
                           binary=False, temperature=0.1)
    assert with_ignored.item() < as_negative.item()
    assert as_negative.item() > np.log(2) - 1e-4  # a negative identical to the positive halves it


def test_unmatched_rows_are_found_and_pushed_away_without_collapse():
    from descpp.train.loss import unmatched_nce

    warped = torch.tensor([[10.0, 10.0], [100.0, 100.0], [50.0, 52.0]])
    cands = torch.tensor([[10.0, 11.0], [58.0, 52.0]])  # row 2: 8 px from a candidate, in the ignore band
    lab = make_labels(warped, torch.ones(3, dtype=torch.bool), cands)
    assert lab.anchors.tolist() == [0] and lab.unmatched.tolist() == [1]
    torch.manual_seed(0)
    b = torch.randn(2, 256).sign()
    a = torch.randn(3, 256).sign()
    far = unmatched_nce(a, b, lab, binary=True, temperature=0.05, margin=0.3)
    a_near = a.clone()
    a_near[1] = b[0]  # the unmatched keypoint copies a candidate: a sure wrong mutual match
    near = unmatched_nce(a_near, b, lab, binary=True, temperature=0.05, margin=0.3)
    collapsed = unmatched_nce(torch.ones(3, 256), torch.ones(2, 256), lab, binary=True, temperature=0.05, margin=0.3)
    assert far.shape == (1,) and 0 <= far.item() < 0.1 < near.item() <= collapsed.item()


def test_relative_unmatched_term_only_counts_what_the_enhancement_adds():
    from descpp.train.loss import unmatched_excess

    warped = torch.tensor([[10.0, 10.0], [100.0, 100.0], [50.0, 52.0]])
    cands = torch.tensor([[10.0, 11.0], [58.0, 52.0]])
    lab = make_labels(warped, torch.ones(3, dtype=torch.bool), cands)
    torch.manual_seed(0)
    raw_a, raw_b = torch.randn(3, 256).sign(), torch.randn(2, 256).sign()
    same = unmatched_excess(raw_a, raw_b, raw_a, raw_b, lab, binary=True, temperature=0.05)
    assert same.shape == (1,) and same.item() == 0.0  # an unchanged descriptor adds nothing
    enh = raw_a.clone().requires_grad_(True)
    near = raw_a.clone()
    near[1] = raw_b[0]  # the unmatched keypoint moves onto a candidate: a wrong mutual match of its own
    near.requires_grad_(True)
    raw_a_leaf = raw_a.clone().requires_grad_(True)
    excess = unmatched_excess(near, raw_b, raw_a_leaf, raw_b, lab, binary=True, temperature=0.05)
    assert excess.item() > 1.0
    excess.sum().backward()
    assert raw_a_leaf.grad is None  # raw is the reference, never trained
    assert near.grad[1].abs().sum() > 0 and near.grad[[0, 2]].abs().sum() == 0
    # Moving the row further from the other view than raw is is not rewarded: the hinge stays at zero.
    away = unmatched_excess(-(raw_b[0] + raw_b[1]).sign().expand(3, -1), raw_b, raw_a, raw_b, lab, binary=True, temperature=0.05)
    assert away.item() == 0.0
    # No unmatched keypoints, or an empty other view: no rows.
    all_matched = make_labels(torch.tensor([[10.0, 10.0]]), torch.ones(1, dtype=torch.bool), cands)
    assert unmatched_excess(enh[:1], raw_b, raw_a[:1], raw_b, all_matched, True, 0.05).shape == (0,)
    assert unmatched_excess(enh, raw_b[:0], raw_a, raw_b[:0], lab, True, 0.05).shape == (0,)


def test_mutual_unmatched_term_counts_the_wrong_mutual_matches_the_enhancement_adds():
    from descpp.train.loss import unmatched_mutual

    warped = torch.tensor([[10.0, 10.0], [100.0, 100.0], [50.0, 52.0]])
    far = torch.stack([torch.arange(30.0) * 20 + 300, torch.full((30,), 300.0)], 1)  # no anchor near them
    cands = torch.cat([torch.tensor([[10.0, 11.0], [58.0, 52.0]]), far])
    lab = make_labels(warped, torch.ones(3, dtype=torch.bool), cands)
    torch.manual_seed(0)
    raw_a, raw_b = torch.randn(3, 256).sign(), torch.randn(32, 256).sign()
    assert unmatched_mutual(raw_a, raw_b, raw_a, raw_b, lab, True, 0.05).tolist() == [0.0]
    # The unmatched row 1 becomes candidate 0's copy: each is the other's nearest neighbour, a sure
    # mutual match, where raw had a chance near 1 / (number of candidates).
    near = raw_a.clone()
    near[1] = raw_b[0]
    near.requires_grad_(True)
    raw_leaf = raw_a.clone().requires_grad_(True)
    chance = unmatched_mutual(near, raw_b, raw_leaf, raw_b, lab, True, 0.05)

    def by_hand(a, b):  # sum over j of P(j is row 1's nearest) * P(row 1 is j's nearest), at T = 0.05
        s = a @ b.T / 256 / 0.05
        return float((s.softmax(1)[1] * s.softmax(0)[1]).sum())
    assert by_hand(near.detach(), raw_b) > 0.95  # a sure mutual match
    assert chance.shape == (1,) and abs(chance.item() - (by_hand(near.detach(), raw_b) - by_hand(raw_a, raw_b))) < 1e-5
    chance.sum().backward()
    assert raw_leaf.grad is None and near.grad[1].abs().sum() > 0
    # The other rows reach the term only through the columns' softmax (they compete for candidate 0).
    assert near.grad[0].abs().sum() > 0
    all_matched = make_labels(torch.tensor([[10.0, 10.0]]), torch.ones(1, dtype=torch.bool), cands)
    assert unmatched_mutual(raw_a[:1], raw_b, raw_a[:1], raw_b, all_matched, True, 0.05).shape == (0,)
    assert unmatched_mutual(raw_a, raw_b[:0], raw_a, raw_b[:0], lab, True, 0.05).shape == (0,)
