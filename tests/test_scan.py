import pytest
import torch

from descpp.ops.scan import available_backends, resolve_backend, selective_scan


def _inputs(length, e=24, s=16, bt=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(bt, length, e, generator=g)
    delta = torch.nn.functional.softplus(torch.randn(bt, length, e, generator=g) - 1.0)
    A = -torch.exp(torch.randn(e, s, generator=g) * 0.5 + 0.5)
    B = torch.randn(bt, length, s, generator=g)
    C = torch.randn(bt, length, s, generator=g)
    D = torch.randn(e, generator=g)
    return [x.requires_grad_() for x in (u, delta, A, B, C, D)]


@pytest.mark.parametrize("backend", ["numba", "torch", "op"])
@pytest.mark.parametrize("length", [1, 5, 16, 37, 161])
def test_backends_match_reference_values_and_gradients(backend, length):
    if backend not in available_backends():
        pytest.skip(f"{backend} not available")
    ref_in = _inputs(length)
    y_ref = selective_scan(*ref_in, backend="reference")
    gy = torch.randn_like(y_ref)
    g_ref = torch.autograd.grad(y_ref, ref_in, gy)
    test_in = _inputs(length)
    y = selective_scan(*test_in, backend=backend)
    g = torch.autograd.grad(y, test_in, gy)
    assert y.shape == (2, length, 24)
    torch.testing.assert_close(y, y_ref, atol=2e-5, rtol=1e-4)
    for name, a, b in zip("u delta A B C D".split(), g, g_ref):
        torch.testing.assert_close(a, b, atol=5e-4, rtol=1e-3, msg=f"gradient of {name}")


def test_torch_scan_handles_large_decays_without_overflow():
    u, delta, A, B, C, D = (x.detach() for x in _inputs(100))
    delta = delta * 40  # |A| * sum(delta) over a chunk far beyond exp's float32 range
    y = selective_scan(u, delta, A, B, C, D, backend="torch")
    y_ref = selective_scan(u, delta, A, B, C, D, backend="reference")
    assert torch.isfinite(y).all()
    torch.testing.assert_close(y, y_ref, atol=1e-4, rtol=1e-4)


def test_auto_backend_and_errors():
    assert resolve_backend("auto", torch.device("cpu")) in ("numba", "torch")
    with pytest.raises(ValueError, match="unknown scan backend"):
        resolve_backend("fast", torch.device("cpu"))
    with pytest.raises(ValueError, match="mamba_ssm"):
        resolve_backend("mamba_ssm", torch.device("cpu"))
    with pytest.raises(ValueError, match="CPU kernel only"):
        resolve_backend("op", torch.device("cuda"))


@pytest.mark.parametrize("length", [1, 37, 161])
def test_registered_op_matches_reference(length):
    """descpp::selective_scan, what TorchScript exports call, equals the reference."""
    x = [t.detach() for t in _inputs(length)]
    y = torch.ops.descpp.selective_scan(*x)
    torch.testing.assert_close(y, selective_scan(*x, backend="reference"), atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(selective_scan(*x, backend="op"), y)
