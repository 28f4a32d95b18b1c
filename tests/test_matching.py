import numpy as np
import torch

from descpp.matching import hamming_distances, match


def brute_force_mnn(dm):
    fwd, back = dm.argmin(1), dm.argmin(0)
    return sorted((i, int(j)) for i, j in enumerate(fwd) if back[j] == i)


def test_float_mnn_against_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((300, 64)).astype(np.float32), rng.standard_normal((250, 64)).astype(np.float32)
    dm = np.linalg.norm(a[:, None] - b[None], axis=2)
    dists, idxs = match(a, b)
    assert sorted(map(tuple, idxs.tolist())) == brute_force_mnn(dm)
    np.testing.assert_allclose(dists[:, 0], dm[idxs[:, 0], idxs[:, 1]], rtol=1e-4)
    assert dists.shape == (len(idxs), 1) and idxs.dtype == np.int64


def test_binary_mnn_against_brute_force_with_popcount():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    b = np.concatenate([a[:200] ^ (rng.random((200, 32)) < 0.05).astype(np.uint8),
                        rng.integers(0, 256, (100, 32), dtype=np.uint8)])
    bits = lambda x: np.unpackbits(x, axis=1).astype(int)  # noqa: E731
    dm = np.abs(bits(a)[:, None] - bits(b)[None]).sum(2)
    assert np.array_equal(hamming_distances(a, b), dm)
    dists, idxs = match(a, b)
    ref = brute_force_mnn(dm + np.arange(dm.shape[1])[None] * 1e-6)  # ties -> lowest index
    assert sorted(map(tuple, idxs.tolist())) == ref
    assert np.array_equal(dists[:, 0], dm[idxs[:, 0], idxs[:, 1]])


def test_ratio_test_and_torch_io():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((50, 16)).astype(np.float32)
    b = np.concatenate([a + 0.01, a - 0.01])  # two equally near candidates: ratio test rejects
    _, idxs = match(a, b, mutual=False, ratio=0.8)
    assert len(idxs) == 0
    d, i = match(torch.from_numpy(a), torch.from_numpy(a + 0.01))
    assert isinstance(i, torch.Tensor) and len(i) == 50


def test_empty_sets():
    e = np.zeros((0, 32), np.uint8)
    d, i = match(e, np.ones((5, 32), np.uint8))
    assert i.shape == (0, 2) and d.shape == (0, 1)
    d, i = match(np.ones((5, 32), np.uint8), e)
    assert i.shape == (0, 2)
