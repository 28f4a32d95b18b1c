import pytest
import torch

from descpp import get_config, load_model
from descpp.config import BLOCKS
from descpp.model.descpp import straight_through_sign

from .conftest import random_model


def n_params(m):
    return sum(p.numel() for p in m.parameters())


def test_parameter_counts_match_the_paper_and_release():
    assert n_params(load_model("orb")) == 2_442_212          # "about 2.44 M"
    assert n_params(load_model("sift")) == 647_780           # the released SIFT checkpoint
    assert load_model("alike").config.num_layers == 6


@pytest.mark.parametrize("block", BLOCKS)
def test_ablation_blocks_fit_the_orb_budget(block):
    m = load_model("orb", block=block)
    assert abs(n_params(m) / 2_442_212 - 1) <= 0.10
    d = torch.randn(50, 256).sign()
    k = torch.randn(50, 4)
    assert m(d, k).shape == (50, 256)


def test_outputs_binary_and_float_and_batching():
    orb = random_model("orb")
    d, k = torch.randn(2, 30, 256).sign(), torch.randn(2, 30, 4)
    out = orb(d, k)
    assert out.shape == (2, 30, 256) and out.abs().max() < 1
    torch.testing.assert_close(orb(d[1], k[1]), out[1], atol=1e-5, rtol=1e-5)
    sp = random_model("superpoint")
    f = sp(torch.randn(40, 256), torch.randn(40, 3))
    torch.testing.assert_close(f.norm(dim=-1), torch.ones(40))


@pytest.mark.parametrize("block", BLOCKS)
def test_untrained_network_starts_at_the_raw_descriptors(block):
    torch.manual_seed(0)
    orb = load_model("orb", block=block)
    d, k = torch.randn(60, 256).sign(), torch.randn(60, 4)
    assert torch.equal(straight_through_sign(orb(d, k)), d)
    sift = load_model("sift", block=block)
    x = torch.nn.functional.normalize(torch.rand(60, 128), dim=-1)
    centred = torch.nn.functional.normalize(x - x.mean(-1, keepdim=True), dim=-1)
    torch.testing.assert_close(sift(x, torch.randn(60, 4)), centred, atol=1e-5, rtol=1e-5)


def test_straight_through_sign_forward_and_gradient():
    x = torch.tensor([-0.5, 0.0, 0.3], requires_grad=True)
    t = torch.tanh(x)
    y = straight_through_sign(t)
    assert y.tolist() == [-1.0, 1.0, 1.0]
    (y * torch.tensor([1.0, 2.0, 3.0])).sum().backward()
    expected = torch.tensor([1.0, 2.0, 3.0]) * (1 - torch.tanh(x.detach()) ** 2)
    torch.testing.assert_close(x.grad, expected)


def test_scan_backends_give_the_same_network_output():
    m = random_model("orb")
    d, k = torch.randn(77, 256).sign(), torch.randn(77, 4)
    with torch.no_grad():
        outs = [m.set_scan_backend(b)(d, k) for b in ("reference", "torch", "numba")]
    for o in outs[1:]:
        torch.testing.assert_close(o, outs[0], atol=2e-5, rtol=1e-4)


def test_unknown_options_are_errors():
    with pytest.raises(ValueError, match="unknown preset"):
        get_config("brisk")
    with pytest.raises(ValueError, match="unknown context block"):
        get_config("orb", block="lstm")
    with pytest.raises(TypeError, match="unknown model option"):
        get_config("orb", width=3)
    with pytest.raises(ValueError, match="dropout"):  # also what `descpp train --dropout` reaches
        get_config("orb", dropout=1.5)


def test_zero_keypoints_through_the_module():
    m = load_model("orb")
    out = m(torch.zeros(0, 256), torch.zeros(0, 4))
    assert out.shape == (0, 256)
    assert m(torch.zeros(2, 0, 256), torch.zeros(2, 0, 4)).shape == (2, 0, 256)
