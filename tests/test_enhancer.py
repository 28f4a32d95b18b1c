import cv2
import numpy as np
import pytest
import torch

from descpp import Enhancer
from descpp.binary import pack_bits, unpack_bits
from descpp.features import features_from_cv2, features_to_cv2

from .conftest import random_features, random_model


@pytest.fixture(scope="module")
def orb_enhancer():
    return Enhancer.from_model(random_model("orb"), device="cpu")


def test_packing_matches_opencv_hamming():
    rng = np.random.default_rng(0)
    packed = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    pm = unpack_bits(packed)
    assert np.array_equal(pack_bits(pm), packed)
    ours = (256 - pm @ pm.T) / 2
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    for i in range(20):
        for j in range(20):
            assert ours[i, j] == cv2.norm(packed[i], packed[j], cv2.NORM_HAMMING)
    m = bf.match(packed[:5], packed[5:])
    for x in m:
        assert x.distance == ours[x.queryIdx, 5 + x.trainIdx]


def test_enhanced_orb_keeps_format_and_matches_opencv_on_packed_output(orb_enhancer):
    feats = random_features(300)
    out = orb_enhancer.enhance(feats)
    d = out["descriptors"]
    assert d.dtype == np.uint8 and d.shape == (300, 32)
    assert out["descriptors_raw"] is feats["descriptors"]
    # Hamming on the packed output equals the distance of the network's ±1 vectors.
    desc, geo, perm = orb_enhancer.prepare(feats)
    signs = np.where(orb_enhancer.run(desc, geo) >= 0, 1.0, -1.0)
    signs = signs[np.argsort(perm)]
    assert np.array_equal(pack_bits(signs), d)
    ham = (256 - signs[:3] @ signs[3:6].T) / 2
    for i in range(3):
        for j in range(3):
            assert ham[i, j] == cv2.norm(d[i], d[3 + j], cv2.NORM_HAMMING)


def test_output_follows_the_callers_order(orb_enhancer):
    feats = random_features(200, seed=1)
    perm = np.random.default_rng(2).permutation(200)
    shuffled = {k: (v[perm] if k != "image_size" else v) for k, v in feats.items()}
    a = orb_enhancer.enhance(feats)["descriptors"]
    b = orb_enhancer.enhance(shuffled)["descriptors"]
    assert np.array_equal(a[perm], b)


def test_zero_one_and_many_keypoints(orb_enhancer):
    out = orb_enhancer.enhance(random_features(0))
    assert out["descriptors"].shape == (0, 32) and out["descriptors"].dtype == np.uint8
    assert orb_enhancer.enhance(random_features(1))["descriptors"].shape == (1, 32)
    sift = Enhancer("sift", weights=None, device="cpu")
    out = sift.enhance(random_features(0, "sift"))
    assert out["descriptors"].shape == (0, 128) and out["descriptors"].dtype == np.float32


@pytest.mark.slow
def test_twenty_thousand_keypoints(orb_enhancer):
    out = orb_enhancer.enhance(random_features(20_000, size=(4000, 3000)))
    assert out["descriptors"].shape == (20_000, 32)


def test_torch_in_torch_out(orb_enhancer):
    feats = {k: torch.as_tensor(v) for k, v in random_features(50).items()}
    out = orb_enhancer.enhance(feats)
    assert isinstance(out["descriptors"], torch.Tensor) and out["descriptors"].dtype == torch.uint8


def test_float_output_is_unit_norm_and_same_dtype():
    sift = Enhancer.from_model(random_model("sift"), device="cpu")
    out = sift.enhance(random_features(64, "sift"))
    assert out["descriptors"].dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out["descriptors"], axis=1), 1, atol=1e-5)


@pytest.mark.parametrize("change, error, message", [
    (lambda f: f.update(descriptors=f["descriptors"][:, :16]), ValueError, "32 bytes"),
    (lambda f: f.update(descriptors=f["descriptors"].astype(np.float32)), TypeError, "uint8"),
    (lambda f: f.pop("oris"), ValueError, "oris"),
    (lambda f: f.update(scales=f["scales"][:-1]), ValueError, "rows"),
    (lambda f: f["keypoints"].__setitem__((0, 0), np.nan), ValueError, "NaN"),
    (lambda f: f.update(keypoints=f["keypoints"][:, :1]), ValueError, r"\(N, 2\)"),
    (lambda f: f.update(image_size=(0, 10)), ValueError, "image_size"),
    (lambda f: f.pop("image_size"), ValueError, "image_size"),
    (lambda f: f["keypoints"].__setitem__((3, 0), float(f["image_size"][0]) + 5), ValueError,
     "1 of 10 keypoints lie outside"),
    (lambda f: f["keypoints"].__setitem__((0, 1), -3.0), ValueError, "outside"),
    (lambda f: f.update(image_size=(f["image_size"][0] / 4, f["image_size"][1] / 4)), ValueError,
     "is image_size"),
])
def test_bad_inputs_raise_clear_errors(orb_enhancer, change, error, message):
    feats = random_features(10)
    change(feats)
    with pytest.raises(error, match=message):
        orb_enhancer.enhance(feats)


def test_keypoints_on_the_border_are_accepted(orb_enhancer):
    """Both pixel conventions put a border keypoint within half a pixel of the edge: no error."""
    feats = random_features(4)
    w, h = (float(v) for v in feats["image_size"])
    feats["keypoints"] = np.array([[-0.5, -0.5], [w - 0.5, h - 0.5], [w, h], [0.0, h]], np.float32)
    assert orb_enhancer.enhance(feats)["descriptors"].shape == (4, 32)


def test_float_preset_rejects_wrong_width():
    feats = random_features(10, "sift")
    feats["descriptors"] = feats["descriptors"][:, :64]
    with pytest.raises(ValueError, match="128-d"):
        Enhancer("sift", weights=None, device="cpu").enhance(feats)


def test_cv2_keypoint_round_trip(astronaut):
    gray = cv2.cvtColor(astronaut, cv2.COLOR_RGB2GRAY)
    kps, desc = cv2.ORB_create(200).detectAndCompute(gray, None)
    feats = features_from_cv2(kps, desc, (gray.shape[1], gray.shape[0]))
    assert np.allclose(feats["scales"] * 31, [k.size for k in kps])
    back, d = features_to_cv2(feats)
    assert np.allclose([k.pt for k in back], [k.pt for k in kps])
    assert [k.angle for k in back] == pytest.approx([k.angle for k in kps], abs=1e-3)
    assert np.array_equal(d, desc)


@pytest.mark.parametrize("preset,block", [("orb", "mamba-afts"), ("sift", "mamba-afts"), ("orb", "transformer")])
def test_padded_batch_changes_no_output(preset, block):
    """Images of different N in one padded, masked forward give each image's own result."""
    enh = Enhancer.from_model(random_model(preset, block=block), "cpu", dtype="fp32")
    feats = [random_features(n, preset, seed=n) for n in (300, 120, 0, 7)]
    many = enh.enhance_many(feats, batch=True)
    for f, m in zip(feats, many):
        one = enh.enhance(f)
        if preset == "orb":
            assert np.array_equal(one["descriptors"], m["descriptors"])
        else:
            np.testing.assert_allclose(one["descriptors"], m["descriptors"], atol=1e-5)
    model = enh.model
    d = torch.randn(2, 50, model.config.descriptor_dim)
    k = torch.randn(2, 50, len(model.config.geometry))
    mask = torch.ones(2, 50, dtype=torch.bool)
    mask[1, 30:] = False
    with torch.no_grad():
        padded = model(d, k, mask)
        alone = model(d[1:, :30], k[1:, :30])
    torch.testing.assert_close(padded[1, :30], alone[0], atol=1e-5, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.skipif(__import__("descpp.model.compiled", fromlist=["x"]).cpp_compiler() is None,
                    reason="torch.compile on CPU needs a C++ compiler")
def test_compiled_enhancer_gives_the_eager_bits():
    """Enhancer(compile=True): one dynamic graph for every N >= 2 (the scan traced as the registered
    op), the eager network for smaller images; the bits equal the eager Enhancer's."""
    model = random_model("orb", seed=3)
    eager = Enhancer.from_model(model, dtype="fp32")
    compiled = Enhancer("orb", weights=None, dtype="fp32", compile=True)
    compiled.model.load_state_dict(model.state_dict())
    for n in (0, 1, 300, 517):
        feats = random_features(n, seed=n)
        a, b = eager.enhance(feats)["descriptors"], compiled.enhance(feats)["descriptors"]
        agree = 1.0 if n == 0 else float((unpack_bits(a) == unpack_bits(b)).mean())
        assert a.shape == (n, 32) and agree >= 0.999, (n, agree)


def test_local_frame_geometry_ignores_a_roll_zoom_and_shift_of_the_keypoints():
    from descpp.inputs import local_frame_geometry

    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 640, (300, 2))
    scales = 1.2 ** rng.integers(0, 8, 300).astype(float)
    oris = rng.uniform(0, 2 * np.pi, 300)
    base = local_frame_geometry(xy, scales, oris)
    theta, s = 1.1, 1.7
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    moved = local_frame_geometry(s * xy @ rot.T + [40.0, -25.0], s * scales, np.mod(oris + theta, 2 * np.pi))
    assert np.abs(base[:, :3] - moved[:, :3]).max() < 1e-4
    assert np.abs(np.angle(np.exp(1j * (base[:, 3] - moved[:, 3])))).max() < 1e-4
    assert np.abs(base[:, :2]).max() <= 0.5 and (base[:, 3] >= 0).all() and (base[:, 3] < 2 * np.pi).all()
    assert np.abs(base[:, :2]).mean() > 0.05  # not all zero: the neighbourhoods differ
    # duplicated positions (one point at two pyramid levels) and tiny sets stay finite
    dup = local_frame_geometry(np.repeat(xy[:5], 2, axis=0), np.ones(10), np.zeros(10))
    assert np.isfinite(dup).all()
    assert local_frame_geometry(xy[:1], scales[:1], oris[:1]).tolist() == [[0.0, 0.0, 1.0, 0.0]]
    assert local_frame_geometry(xy[:0], scales[:0], oris[:0]).shape == (0, 4)


def test_a_local_frame_network_barely_changes_when_the_camera_rolls_its_keypoints():
    """Same descriptors, keypoints turned 90 degrees with the image: an image-frame network's bits
    change, a local-frame one's do not (the AFT block reads no order, so the geometry is all that moves)."""
    from descpp.config import get_config

    w = 480
    feats = random_features(400, size=(w, w), seed=1)
    x, y = feats["keypoints"].T
    turned = dict(feats, keypoints=np.c_[w - 1 - y, x].astype(np.float32),
                  oris=np.mod(feats["oris"] + np.pi / 2, 2 * np.pi).astype(np.float32))
    changed = {}
    for frame in ("image", "local"):
        enh = Enhancer.from_model(random_model("orb", seed=3, block="aft", geometry_frame=frame), device="cpu")
        a, b = (unpack_bits(enh.enhance(f)["descriptors"]) for f in (feats, turned))
        changed[frame] = float(np.mean(a != b))
    assert changed["image"] > 0.002 and changed["local"] < 1e-4, changed
    with pytest.raises(ValueError, match="x, y, scale, orientation"):
        get_config("superpoint", geometry_frame="local")
