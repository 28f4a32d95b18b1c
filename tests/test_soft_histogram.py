"""The fused CPU histograms of FastAP against the torch ops they replace (values and gradients)."""
import pytest
import torch
import torch.nn.functional as F

from descpp.ops.soft_histogram import soft_histograms
from descpp.train.loss import Labels, _ap_from_histograms, descriptor_distances, pair_ap, soft_histogram


def _masks(a, m, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(a, m, generator=g) < 0.05
    neg = ~pos & (torch.rand(a, m, generator=g) < 0.9)  # the rest is the ignore band
    return pos, neg


def _torch_histograms(dist, pos, neg, max_dist, bins):
    return soft_histogram(dist, pos, max_dist, bins), soft_histogram(dist, neg, max_dist, bins)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_histograms_and_gradients_equal_the_torch_ops(dtype):
    torch.manual_seed(0)
    a, m, bins, max_dist = 37, 203, 10, 4.0
    # Distances across the whole range, some exactly on both ends and beyond them (the interior
    # bin centres are where the gradient jumps, and either side of the jump is right).
    dist = torch.rand(a, m, dtype=dtype) * 4.4 - 0.2
    dist[:, :6] = torch.tensor([0.0, 4.0, -0.1, 4.3, 0.0, 4.0], dtype=dtype)
    pos, neg = _masks(a, m)
    w_pos, w_neg = torch.randn(a, bins + 1, dtype=dtype), torch.randn(a, bins + 1, dtype=dtype)

    d_ref = dist.clone().requires_grad_()
    hp_ref, hn_ref = _torch_histograms(d_ref, pos, neg, max_dist, bins)
    ((hp_ref * w_pos).sum() + (hn_ref * w_neg).sum()).backward()

    d = dist.clone().requires_grad_()
    hp, hn, n_pos = soft_histograms(d, pos, neg, max_dist, bins)
    ((hp * w_pos).sum() + (hn * w_neg).sum()).backward()

    tol = {"atol": 1e-5, "rtol": 1e-5} if dtype == torch.float32 else {"atol": 1e-12, "rtol": 1e-12}
    torch.testing.assert_close(hp, hp_ref.detach(), **tol)
    torch.testing.assert_close(hn, hn_ref.detach(), **tol)
    torch.testing.assert_close(d.grad, d_ref.grad, **tol)
    assert n_pos.tolist() == pos.sum(1).tolist() and not n_pos.requires_grad
    assert hp.dtype == dtype and d.grad.dtype == dtype


@pytest.mark.parametrize("binary", [True, False])
def test_pair_ap_from_dot_products_equals_the_distance_matrix_path(binary):
    torch.manual_seed(1)
    n, dim, bins = 150, 64, 40
    a = torch.randn(n, dim)
    b = a + 1.5 * torch.randn(n, dim)
    a, b = (a.sign(), b.sign()) if binary else (F.normalize(a, dim=1), F.normalize(b, dim=1))
    pos = torch.eye(n, dtype=torch.bool)
    neg = ~pos & (torch.rand(n, n) < 0.95)
    lab = Labels(torch.arange(n), pos, neg)

    xa, xb = a.clone().requires_grad_(), b.clone().requires_grad_()
    ap = pair_ap(xa, xb, lab, binary, bins)
    ap.sum().backward()

    ra, rb = a.clone().requires_grad_(), b.clone().requires_grad_()
    dist, max_dist = descriptor_distances(ra, rb, binary)
    ap_ref = _ap_from_histograms(*_torch_histograms(dist, pos, neg, max_dist, bins), pos.sum(1).float())
    ap_ref.sum().backward()

    torch.testing.assert_close(ap, ap_ref.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(xa.grad, ra.grad, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(xb.grad, rb.grad, atol=1e-5, rtol=1e-4)
    assert 0.0 < ap.mean().item() < 1.0


def test_no_anchors_and_no_candidates():
    for a, m in ((0, 5), (4, 0)):
        d = torch.zeros(a, m, requires_grad=True)
        empty = torch.zeros(a, m, dtype=torch.bool)
        hp, hn, n_pos = soft_histograms(d, empty, empty, 4.0, 10)
        assert hp.shape == hn.shape == (a, 11) and n_pos.shape == (a,)
        assert hp.abs().sum() == 0 and hn.abs().sum() == 0
        (hp.sum() + hn.sum()).backward()
        assert d.grad.shape == (a, m)


def test_only_one_histogram_used_in_the_loss():
    dist = torch.tensor([[0.5, 1.5, 3.0]], requires_grad=True)
    pos, neg = torch.tensor([[True, False, False]]), torch.tensor([[False, True, True]])
    hp, _, _ = soft_histograms(dist, pos, neg, 4.0, 4)
    hp[0, 1].backward()  # the positive at 0.5 puts half of its mass on centre 1: gradient +1 / delta
    assert dist.grad.tolist() == [[1.0, 0.0, 0.0]]


def test_bad_inputs_are_refused():
    d = torch.zeros(3, 4)
    m = torch.zeros(3, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="alike"):
        soft_histograms(d, m[:2], m, 4.0, 10)
    with pytest.raises(ValueError, match="bool"):
        soft_histograms(d, m.float(), m, 4.0, 10)
    with pytest.raises(ValueError, match="float32 or float64"):
        soft_histograms(d.half(), m, m, 4.0, 10)
