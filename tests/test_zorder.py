import numpy as np

from descpp.zorder import inverse_permutation, morton_codes, zorder_permutation


def test_known_codes_and_bit_layout():
    xy = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 0]], np.float32)
    assert morton_codes(xy).tolist() == [0, 1, 2, 3, 4]


def test_more_than_16_bits_per_axis():
    # uint16 quantisation would wrap 70000 to 4464 and sort it before 60000.
    xy = np.array([[70000.0, 0.0], [60000.0, 0.0]])
    assert zorder_permutation(xy).tolist() == [1, 0]
    assert zorder_permutation(xy * 64, scale=1).tolist() == [1, 0]


def test_round_trip_and_stable_ties():
    rng = np.random.default_rng(0)
    xy = rng.random((500, 2)) * 300
    xy[100:110] = xy[5]  # ties keep their input order
    perm = zorder_permutation(xy)
    inv = inverse_permutation(perm)
    assert np.array_equal(xy[perm][inv], xy)
    tied = [i for i in perm if np.array_equal(xy[i], xy[5])]
    assert tied == sorted(tied)


def test_locality():
    rng = np.random.default_rng(1)
    xy = rng.random((2000, 2)) * 1000
    step_sorted = np.linalg.norm(np.diff(xy[zorder_permutation(xy)], axis=0), axis=1).mean()
    step_random = np.linalg.norm(np.diff(xy, axis=0), axis=1).mean()
    assert step_sorted < 0.15 * step_random
