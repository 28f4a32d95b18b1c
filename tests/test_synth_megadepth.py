"""Synthetic MegaDepth-layout scenes: exact depth, no empty pixels, readable by MegaDepthPairs unchanged."""
import numpy as np
import pytest

from descpp.data.megadepth import MegaDepthPairs, read_depth
from descpp.data.synth_megadepth import synthesize_megadepth


@pytest.fixture(scope="module")
def scenes(photo_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_md")
    synthesize_megadepth(photo_dir, out, n_scenes=2, n_views=4, size=(200, 150), focal=140.0,
                         n_points=300, seed=3, progress=False)
    return out


def test_every_pixel_has_depth_and_views_overlap(scenes):
    for info in sorted((scenes / "scene_info").glob("*.npz")):
        z = np.load(info)  # no pickles needed
        for p in z["depth_paths"]:
            d = read_depth(scenes / str(p))
            assert d.shape == (150, 200) and (d > 0).all()
        ov = z["overlap_matrix"]
        assert np.allclose(np.diag(ov), 1) and np.allclose(ov, ov.T)
        assert (ov[np.triu_indices(4, 1)] > 0.1).any()


def test_pairs_load_and_their_depth_warps_find_correspondences(scenes):
    ds = MegaDepthPairs(scenes, extractor="orb", crop=128, max_keypoints=200, pairs_per_scene=2)
    eligible = []  # view pairs overlapping by at least 10 %, per scene: each contributes min(2, that)
    for info in sorted((scenes / "scene_info").glob("*.npz")):
        ov = np.load(info)["overlap_matrix"]
        eligible.append(int((np.triu(ov, 1) >= 0.1).sum()))
    assert len(ds) == sum(min(2, e) for e in eligible) > 0
    found = 0
    for i in range(len(ds)):
        pair = ds.get(i)
        uv, ok = pair.warp_ab()
        kb = pair.feats_b["keypoints"]
        if ok.any() and len(kb):
            d = np.abs(uv[ok][:, None] - kb[None]).max(-1).min(1)
            found += int((d <= 3).sum())
    assert found > 0  # depth + pose put keypoints onto keypoints of the other view
