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


def test_mixed_pairs_hand_a_seeded_share_of_the_indices_to_the_depth_pairs(scenes, photo_dir):
    from descpp.data.homography_pairs import HomographyPairs, PairOptions
    from descpp.data.megadepth import DepthPair
    from descpp.data.mixed_pairs import MixedPairs

    homography = HomographyPairs(photo_dir, PairOptions(crop=128, max_keypoints=100, extractor="orb"))
    depth = MegaDepthPairs(scenes, extractor="orb", crop=128, max_keypoints=100, pairs_per_scene=2)
    mixed = MixedPairs(homography, depth, 0.25, seed=5)
    drawn = np.array([mixed.source_of(i, 1) for i in range(400)])
    assert 0.18 < drawn.mean() < 0.32
    assert (drawn == [mixed.source_of(i, 1) for i in range(400)]).all()        # the same on a resume
    assert (drawn != [mixed.source_of(i, 2) for i in range(400)]).any()        # another draw next epoch
    i_depth, i_plane = int(np.flatnonzero(drawn)[-1]), int(np.flatnonzero(drawn == 0)[0])
    assert i_depth >= len(depth)  # indexed modulo the depth pairs of the epoch
    assert isinstance(mixed.get(i_depth, 1), DepthPair)
    assert not isinstance(mixed.get(i_plane, 1), DepthPair)
    with pytest.raises(ValueError, match=r"share of the pairs must be in \(0, 1\)"):
        MixedPairs(homography, depth, 1.0)


def test_training_mixes_depth_pairs_into_homography_pairs(scenes, photo_dir, tmp_path):
    import json

    from descpp.data.megadepth import DepthPair
    from descpp.train.config import TrainConfig
    from descpp.train.trainer import Trainer

    cfg = TrainConfig.make(preset="orb", data=f"homography:{photo_dir}", mix_data=f"megadepth:{scenes}@0.5",
                           out=str(tmp_path / "run"), batch_size=2, pairs_per_epoch=4, epochs=2, warmup_steps=1,
                           crop=128, max_keypoints=96, checkpoint_every=1, threads=1)
    trainer = Trainer(cfg)
    kinds = {isinstance(trainer.get_pair(i, 0), DepthPair) for i in range(8)}
    assert kinds == {True, False}
    trainer.fit()
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4] and all(np.isfinite(r["loss"]) for r in log)
    for bad in ("megadepth:x", "megadepth:x@1.5", "x@0.5", "megadepth:x@half"):
        with pytest.raises(ValueError, match="KIND:WHERE@SHARE"):
            TrainConfig.make(mix_data=bad)
