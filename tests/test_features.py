import numpy as np
import pytest

from descpp.features import extract, get_extractor
from descpp.features.orbslam import distribute_quadtree, features_per_level


@pytest.fixture(scope="module")
def orb_feats(astronaut):
    return extract(astronaut, "orb", n_features=1000)


def test_levels_follow_the_scale_pyramid(orb_feats):
    target = features_per_level(1000, 8, 1.2)
    assert sum(target) == 1000 and target[0] > target[1] > target[-2]
    counts = np.bincount(orb_feats["octaves"], minlength=8)
    assert counts.sum() <= 1000 and counts.sum() > 900
    assert (counts[:7] >= 0.85 * np.array(target[:7])).all()
    assert (counts <= np.array(target) + 3).all()
    np.testing.assert_allclose(orb_feats["scales"], 1.2 ** orb_feats["octaves"], rtol=1e-5)


def test_quadtree_spreads_keypoints_more_than_fast_top_k(astronaut):
    import cv2

    gray = cv2.cvtColor(astronaut, cv2.COLOR_RGB2GRAY)
    feats = extract(astronaut, "orb", n_features=500)
    level0 = feats["keypoints"][feats["octaves"] == 0]
    fast = sorted(cv2.FastFeatureDetector_create(20).detect(gray), key=lambda k: -k.response)
    top = np.array([k.pt for k in fast[:len(level0)]])

    def occupancy(xy):
        cells = set(map(tuple, (xy // 32).astype(int)))
        return len(cells)

    assert occupancy(level0) > 1.3 * occupancy(top)


def test_quadtree_keeps_strongest_per_node():
    pts = np.array([[1, 1], [2, 2], [90, 90], [91, 91]], float)
    resp = np.array([1.0, 5.0, 3.0, 2.0])
    keep = distribute_quadtree(pts, resp, (0, 100, 0, 100), 2)
    assert sorted(keep.tolist()) == [1, 2]


def test_orientation_size_and_determinism(astronaut, orb_feats):
    assert orb_feats["descriptors"].dtype == np.uint8 and orb_feats["descriptors"].shape[1] == 32
    oris = orb_feats["oris"]
    assert oris.min() >= 0 and oris.max() < 2 * np.pi and oris.std() > 1.0
    again = extract(astronaut, "orb", n_features=1000)
    for k in ("keypoints", "descriptors", "oris", "octaves"):
        assert np.array_equal(again[k], orb_feats[k])


def test_orientation_follows_image_rotation(astronaut):
    """Rotating the image by 90 degrees shifts the intensity-centroid angle by 90 degrees."""
    import cv2

    from descpp.features.orbslam import ic_angles

    gray = cv2.cvtColor(astronaut, cv2.COLOR_RGB2GRAY)
    rot = np.ascontiguousarray(np.rot90(gray, -1))  # clockwise: (x, y) -> (H-1-y, x)
    xy = np.array([[200.0, 150.0], [300.0, 260.0]])
    xy_rot = np.stack([gray.shape[0] - 1 - xy[:, 1], xy[:, 0]], 1)
    diff = (ic_angles(rot, xy_rot) - ic_angles(gray, xy)) % 360
    np.testing.assert_allclose(diff, 90, atol=1e-6)


def test_other_extractors_share_the_output_layout(astronaut):
    for name in ("orb-opencv", "sift-opencv", "sift"):
        try:
            f = extract(astronaut, name)
        except ImportError:
            continue
        assert f["keypoints"].shape[1] == 2 and len(f["keypoints"]) > 100
        assert len(f["scales"]) == len(f["oris"]) == len(f["keypoints"]) == len(f["descriptors"])
        assert tuple(f["image_size"]) == (astronaut.shape[1], astronaut.shape[0])
        if name.startswith("sift"):
            np.testing.assert_allclose(np.linalg.norm(f["descriptors"], axis=1), 1, atol=1e-2)


@pytest.mark.parametrize("name", ["orb", "orb-opencv", "sift-opencv", "sift"])
def test_empty_and_misshapen_images_raise_clear_errors(name):
    try:
        extractor = get_extractor(name)
    except ImportError:
        pytest.skip(f"{name} needs an optional dependency")
    for shape in ((0, 0), (0, 40), (30, 0, 3)):
        with pytest.raises(ValueError, match="empty image"):
            extractor(np.zeros(shape, np.uint8))
    with pytest.raises(ValueError, match="expected a"):
        extractor(np.zeros((30, 40, 2), np.uint8))
    one_channel = extractor(np.zeros((64, 64, 1), np.uint8))  # a flat image: no keypoints, no error
    assert len(one_channel["keypoints"]) == 0


def _blobs(centres):
    yy, xx = np.mgrid[0:200, 0:240]
    img = np.full((200, 240), 30.0)
    for cx, cy in centres:
        img += 200 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 4.0 ** 2))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_sift_keypoints_are_in_the_opencv_pixel_convention():
    """Blobs centred on known OpenCV-convention pixels are found there (pycolmap's (0.5, 0.5)
    convention is converted; OpenCV's own SIFT carries a known ~0.25 px bias)."""
    centres = np.array([[60.0, 50.0], [150.0, 70.0], [100.0, 140.0]])
    for name, tol in (("sift", 0.05), ("sift-opencv", 0.35)):
        try:
            f = extract(_blobs(centres), name)
        except ImportError:
            continue
        err = np.linalg.norm(f["keypoints"][:, None] - centres[None], axis=2).min(0)
        assert (err < tol).all(), (name, err)


def test_unknown_and_unavailable_extractors():
    with pytest.raises(ValueError, match="unknown extractor"):
        get_extractor("brisk")
    with pytest.raises(ValueError, match="precomputed"):
        get_extractor("superpoint")


def test_precomputed_superpoint_features_from_hloc_h5_and_npz(tmp_path, synth_hpatches):
    h5py = pytest.importorskip("h5py")
    from descpp import Enhancer
    from descpp.features.external import PrecomputedFeatures, load_features

    rng = np.random.default_rng(0)
    kp = (rng.random((40, 2)) * np.array([320, 240])).astype(np.float32)
    desc = rng.standard_normal((40, 256)).astype(np.float32)
    with h5py.File(tmp_path / "features.h5", "w") as f:
        g = f.create_group("v_astronaut/1.ppm")
        g["keypoints"], g["descriptors"], g["scores"] = kp + 0.5, desc.T, np.ones(40, np.float32)
        g["image_size"] = np.array([320, 240])
    feats = PrecomputedFeatures(tmp_path / "features.h5", synth_hpatches)(synth_hpatches / "v_astronaut" / "1.ppm")
    np.testing.assert_allclose(feats["keypoints"], kp, atol=1e-5)
    assert feats["descriptors"].shape == (40, 256)
    out = Enhancer("superpoint", weights=None, device="cpu").enhance(feats)
    assert out["descriptors"].shape == (40, 256)
    np.savez(tmp_path / "one.npz", keypoints=kp, descriptors=desc[:, :128], scores=np.ones(40), image_size=[320, 240])
    assert load_features(tmp_path / "one.npz")["descriptors"].shape == (40, 128)
    np.savez(tmp_path / "bad.npz", keypoints=kp, descriptors=desc[:10], image_size=[320, 240])
    with pytest.raises(ValueError, match="40 keypoints"):
        load_features(tmp_path / "bad.npz")
