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


def _scattered(n=120, seed=0):
    """ORB-like inputs: ±1 bits, positions in the normalised frame, pyramid scales 1.2^level, angles."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randint(0, 2, (n, 256), generator=g).float() * 2 - 1
    k = torch.cat([torch.rand(n, 2, generator=g) - 0.5, 1.2 ** torch.randint(0, 8, (n, 1), generator=g).float(),
                   torch.rand(n, 1, generator=g) * 6.28], 1)
    return d, k


def test_a_local_context_as_wide_as_the_image_is_the_papers_global_pooling():
    m = random_model("orb").eval()
    wide = random_model("orb", context_radius=1e4).eval()
    near = random_model("orb", context_radius=0.05).eval()
    d, k = _scattered()
    with torch.no_grad():
        torch.testing.assert_close(wide(d, k), m(d, k), atol=1e-5, rtol=1e-5)
        assert (near(d, k) - m(d, k)).abs().max() > 1e-2  # a narrow one is another network


def _neighbourhood_of(xy, scale, radius):
    """The network's own neighbourhood weights of ORB inputs with these positions and scales."""
    m = load_model("orb", context_radius=radius)
    k = torch.cat([xy, scale[..., None], torch.zeros_like(scale)[..., None]], -1)
    return m.neighbourhood(k)


def test_the_local_aft_pools_only_each_keypoints_neighbourhood_and_a_zoom_keeps_it():
    from descpp.model.context import AFTSimple

    torch.manual_seed(0)
    aft = AFTSimple(16).eval()
    xy = torch.tensor([[[0.0, 0.0], [0.01, 0.0], [0.5, 0.5]]])
    n = _neighbourhood_of(xy, scale=torch.ones(1, 3), radius=0.02)
    x = torch.randn(1, 3, 16)
    far = x.clone()
    far[0, 2] += 5.0  # the third keypoint is ~35 widths away from the first two
    with torch.no_grad():
        a, b = aft(x, None, n), aft(far, None, n)
        torch.testing.assert_close(a[0, :2], b[0, :2])
        assert (a[0, 2] - b[0, 2]).abs().max() > 0.1
        glob = aft(x)  # the global pooling mixes the far keypoint into every row
        assert (glob[0, 0] - aft(far)[0, 0]).abs().max() > 1e-3
    zoomed = _neighbourhood_of(2 * xy, scale=2 * torch.ones(1, 3), radius=0.02)
    torch.testing.assert_close(zoomed, n)


def test_a_padded_batch_with_a_local_context_gives_each_image_its_own_output():
    m = random_model("orb", context_radius=0.1).eval()
    (d1, k1), (d2, k2) = _scattered(40, 1), _scattered(25, 2)
    d, k = torch.zeros(2, 40, 256), torch.zeros(2, 40, 4)
    d[0], k[0], d[1, :25], k[1, :25] = d1, k1, d2, k2
    mask = torch.zeros(2, 40, dtype=torch.bool)
    mask[0], mask[1, :25] = True, True
    with torch.no_grad():
        out = m(d, k, mask)
        torch.testing.assert_close(out[0], m(d1, k1), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out[1, :25], m(d2, k2), atol=1e-5, rtol=1e-5)


def test_a_local_context_loads_the_papers_keys_and_refuses_what_it_cannot_be():
    state = load_model("orb").state_dict()
    load_model("orb", context_radius=0.2).load_state_dict(state)  # strict: the same keys
    for bad in (-0.1, float("inf"), True):
        with pytest.raises(ValueError, match="context_radius"):
            get_config("orb", context_radius=bad)
    with pytest.raises(ValueError, match="image-frame"):
        get_config("orb", context_radius=0.2, geometry_frame="local")
    with pytest.raises(ValueError, match="no AFT"):
        get_config("orb", context_radius=0.2, block="transformer")
    sp = random_model("superpoint", context_radius=0.1).eval()  # no scale column: a fixed width
    assert sp(torch.randn(30, 256), torch.rand(30, 3) - 0.5).shape == (30, 256)
