"""The Mamba branch's fused kernels and their backward equal the generic path."""
import os

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from descpp.model.mamba import Mamba
from descpp.ops.scan import fused_kernels_available

from .conftest import random_model

pytestmark = pytest.mark.skipif(not fused_kernels_available(), reason="numba not installed")


def _random_mamba(dim, seed=0):
    torch.manual_seed(seed)
    m = Mamba(dim)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.05)  # move every parameter off its (special) init
    return m.eval()


def _generic(m, x):
    m.scan_backend = "reference"
    try:
        return m(x).detach()
    finally:
        m.scan_backend = "auto"


@pytest.mark.parametrize("dim,n,batch", [(40, 1, 1), (40, 2, 1), (40, 3, 2), (200, 97, 2), (256, 300, 1)])
def test_fused_mamba_equals_the_generic_path(dim, n, batch):
    """E = 80, 400, 512 inner channels: below, across and at multiples of the kernels' block."""
    m = _random_mamba(dim)
    x = torch.randn(batch, n, dim)
    with torch.no_grad():
        assert m._use_fused(x)
        fused = m(x)
    assert fused.shape == (batch, n, dim) and fused.dtype == torch.float32
    generic = _generic(m, x)
    assert generic.abs().max() > 0.1  # the branch is not trivially zero
    assert (fused - generic).abs().max() <= 1e-5 * generic.abs().max()


def test_no_grad_forward_calls_the_kernels_directly_and_equals_the_operators(monkeypatch):
    from descpp.ops import fused

    m = _random_mamba(64)
    x = torch.randn(2, 50, 64)
    calls = []
    for name in ("conv_silu_kernel", "scan_gated_kernel"):
        kernel = getattr(fused, name)
        monkeypatch.setattr(fused, name, lambda *a, k=kernel, n=name: calls.append(n) or k(*a))
    with torch.inference_mode():
        direct = m(x)
    assert calls == ["conv_silu_kernel", "scan_gated_kernel"]
    operators = m(x)  # with autograd: through the registered operators, which do not call the patched names
    assert calls == ["conv_silu_kernel", "scan_gated_kernel"] and operators.requires_grad
    assert torch.equal(direct, operators.detach())


@pytest.mark.parametrize("dim,n,batch", [(40, 1, 1), (40, 37, 2), (200, 50, 1)])
def test_fused_gradients_equal_the_reference_scans(dim, n, batch):
    m = _random_mamba(dim)
    x = torch.randn(batch, n, dim)
    gy = torch.randn(batch, n, dim)

    def grads(backend):
        m.zero_grad()
        m.scan_backend = backend
        xx = x.clone().requires_grad_()
        assert m._use_fused(xx) == (backend == "numba")
        (m(xx) * gy).sum().backward()
        return [xx.grad] + [p.grad.clone() for p in m.parameters()]

    fused, ref = grads("numba"), grads("reference")
    names = ["x"] + [name for name, _ in m.named_parameters()]
    for name, a, b in zip(names, fused, ref):
        assert (a - b).abs().max() <= 1e-5 * b.abs().max() + 1e-9, name


def test_fused_path_is_not_taken_for_other_backends():
    m = _random_mamba(40)
    x = torch.randn(1, 9, 40)
    for backend in ("torch", "reference"):
        m.scan_backend = backend
        assert not m._use_fused(x)


def test_fused_network_output_in_fp32_and_bf16():
    model = random_model("orb")
    d, k = torch.randn(2, 150, 256).sign(), torch.randn(2, 150, 4) * 0.5
    with torch.no_grad():
        fused = model(d, k)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            fused_bf16 = model(d, k)
    with torch.no_grad():
        generic = model.set_scan_backend("reference")(d, k)
    model.set_scan_backend("auto")
    torch.testing.assert_close(fused, generic, atol=2e-5, rtol=1e-4)
    assert fused_bf16.dtype == torch.float32
    assert ((fused_bf16 >= 0) == (generic >= 0)).float().mean() > 0.99


def test_vector_math_matches_torch():
    from descpp.ops import numba_math
    from numba import njit

    @njit(fastmath=True)
    def apply(x, which):
        out = x.copy()
        for i in range(x.size):
            out[i] = numba_math.softplus(x[i]) if which == 0 else numba_math.silu(x[i])
        return out

    x = torch.cat([torch.linspace(-100, 100, 20001), torch.tensor([0.0, -1e-8, 1e-8, -87.5, 88.0])])
    torch.testing.assert_close(torch.from_numpy(apply(x.numpy(), 0)), F.softplus(x), atol=1e-6, rtol=2e-6)
    torch.testing.assert_close(torch.from_numpy(apply(x.numpy(), 1)), F.silu(x), atol=1e-6, rtol=2e-6)


def test_exp2_and_exp_are_float32_accurate_for_non_positive_arguments():
    """The scans' decays: 2^y within ~2 float32 roundings over the whole range they meet, the range
    reduction's boundaries (the integers and their float32 neighbours) included, 2^0 = 1 exactly,
    exp(x) within what the change of base adds, and both clamped (not garbage) below 2^-126."""
    from descpp.ops import numba_math
    from numba import njit

    @njit(fastmath=True)
    def apply(x, base2):
        out = np.empty_like(x)
        for i in range(x.size):
            out[i] = numba_math.exp2_neg(x[i]) if base2 else numba_math.exp_neg(x[i])
        return out

    whole = np.arange(-126, 1).astype(np.float32)
    y = np.concatenate([np.linspace(-126, 0, 200_001), whole, np.nextafter(whole[:-1], np.float32(0)),
                        np.nextafter(whole[1:], np.float32(-200)), np.arange(-125, 0) + 0.5,
                        [-1e-9, -0.5]]).astype(np.float32)
    exact = np.exp2(y.astype(np.float64))
    assert np.abs(apply(y, True) / exact - 1).max() < 2.5e-7
    assert apply(np.zeros(1, dtype=np.float32), True)[0] == 1.0
    x = (y * np.float32(np.log(2))).astype(np.float32)  # exp over [-87.3, 0]
    # x log2(e) rounds once (relative 2^-24), which costs up to |x| 2^-24 relative, as rounding x itself would
    err = np.abs(apply(x, False) / np.exp(x.astype(np.float64)) - 1)
    assert np.all(err < 2.5e-7 + np.abs(x) * 2.0 ** -24)
    below = apply(np.array([-127.0, -200.0, -1e30], dtype=np.float32), True)
    assert np.all(below == np.float32(2.0 ** -126))


def test_prefetch_takes_one_index_per_axis_and_changes_nothing():
    from descpp.ops import numba_math
    from numba import njit
    from numba.core.errors import TypingError

    @njit
    def summed(a):
        total = np.float32(0.0)
        for i in range(a.shape[0]):
            numba_math.prefetch(a, (min(i + 2, a.shape[0] - 1), 0))
            for j in range(a.shape[1]):
                total += a[i, j]
        return total

    a = np.arange(12, dtype=np.float32).reshape(4, 3)
    assert summed(a) == a.sum()

    @njit
    def wrong(a):
        numba_math.prefetch(a, (0,))

    with pytest.raises(TypingError):
        wrong(a)


def _codegen_features(env: dict) -> str:
    import subprocess
    import sys

    code = ("import descpp.ops.numba_math, numba.core.registry as r;"
            "print(r.cpu_target.target_context.codegen().magic_tuple()[2])")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_numba_compiles_for_512_bit_vectors_on_avx512_unless_the_environment_says_otherwise():
    import os

    from numba.core.codegen import get_host_cpu_features

    host = get_host_cpu_features()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")}
    features = _codegen_features(env).split(",")
    if "+avx512f" in host.split(","):
        assert features[-1] == "-prefer-256-bit" and set(features[:-1]) == set(host.split(","))
    else:
        assert "-prefer-256-bit" not in features
    assert _codegen_features({**env, "NUMBA_CPU_FEATURES": host}) == host


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs 2 cores to tell 1 thread from all")
def test_kernels_run_on_torchs_thread_count_and_the_first_one_leaves_it_alone():
    # A fresh process: numba's OpenMP pool starts on the first parallel kernel and had reset the
    # process's OpenMP thread count, torch's included, to every core.
    import subprocess
    import sys

    code = ("import torch, numba, descpp; torch.set_num_threads(1); model = descpp.load_model('orb');"
            "torch.inference_mode().__enter__(); model(torch.randn(50, 256).sign(), torch.rand(50, 4));"
            "print(torch.get_num_threads(), numba.get_num_threads())")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1"]


def test_torch_threads_sets_numbas_count_from_torchs_and_restores_torchs():
    import numba

    from descpp.ops.threads import torch_threads

    before = torch.get_num_threads()
    try:
        for n in (1, min(2, numba.config.NUMBA_NUM_THREADS), numba.config.NUMBA_NUM_THREADS + 1):
            torch.set_num_threads(n)
            with torch_threads() as workers:
                assert workers == numba.get_num_threads() == min(n, numba.config.NUMBA_NUM_THREADS)
                torch.set_num_threads(max(1, n - 1))  # as numba's pool start does
            assert torch.get_num_threads() == n
    finally:
        torch.set_num_threads(before)
