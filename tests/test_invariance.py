"""Orbit warps, the one-change-at-a-time evaluation, weighted folders and the selection rule."""
import json
import math

import numpy as np
import pytest

from descpp.data.augment import in_front, orbit_homography, random_orbit_homography, warp_image, warp_points


def test_orbit_homography_roll_zoom_and_tilt():
    w = h = 201
    c = np.array([100.0, 100.0])
    H = orbit_homography(w, h, rotation_deg=90)
    assert np.allclose(warp_points(H, [c, c + [50, 0]]), [c, c + [0, 50]], atol=1e-9)  # y points down
    H = orbit_homography(w, h, zoom=2.0)
    assert np.allclose(warp_points(H, [c + [30, -10]]), [c + [60, -20]], atol=1e-9)
    H = orbit_homography(w, h, tilt_deg=60, tilt_axis_deg=0)
    on_axis = warp_points(H, [c + [-80, 0], c + [80, 0]])
    assert np.allclose(on_axis, [c + [-80, 0], c + [80, 0]], atol=1e-9)  # the tilt axis stays put
    across = warp_points(H, [c + [0, -80], c + [0, 80]]) - c
    assert abs(across[0, 1]) < 80 and abs(across[1, 1]) < 80  # foreshortened across the axis...
    assert abs(abs(across[0, 1]) - abs(across[1, 1])) > 10     # ...and unevenly: perspective, not affine
    with pytest.raises(ValueError, match="tilt"):
        orbit_homography(w, h, tilt_deg=90)


def test_points_behind_the_second_camera_are_flagged_and_blank():
    w = h = 200
    H = orbit_homography(w, h, zoom=0.5, tilt_deg=80, tilt_axis_deg=0, focal=150)
    far = np.array([[100.0, -2000.0], [100.0, 2000.0]])
    assert in_front(H, far).tolist().count(False) == 1  # one side of the plane passes the horizon
    img = np.full((h, w, 3), 200, np.uint8)
    out = warp_image(img, H)
    Hinv = np.linalg.inv(H)
    ys, xs = np.mgrid[0:h, 0:w]
    behind = (Hinv[2, 0] * xs + Hinv[2, 1] * ys + Hinv[2, 2]) <= 0
    assert behind.any() and (out[behind] == 0).all()


def test_random_orbit_ranges():
    rng = np.random.default_rng(0)
    for _ in range(20):
        H = random_orbit_homography(rng, 300, 300, max_rotation_deg=180, max_zoom=2.0, max_tilt_deg=70)
        assert np.isfinite(H).all()
        assert warp_points(H, [[149.5, 149.5]])[0] == pytest.approx([149.5, 149.5])
    weak = random_orbit_homography(np.random.default_rng(1), 300, 300, 0.0, 2.0, 70.0, strength=0.0)
    assert np.allclose(weak, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="max_zoom"):
        random_orbit_homography(rng, 300, 300, max_zoom=0.5)


def test_orbit_pairs_mark_points_behind_the_camera_invalid(photo_dir):
    from descpp.data.homography_pairs import HomographyPairs, PairOptions

    ds = HomographyPairs(photo_dir, PairOptions(crop=160, max_keypoints=128, warp="orbit", clean_reference=True))
    for i in range(4):
        pair = ds.get(i)
        wab, ok = pair.warp_ab()
        assert (in_front(pair.H, pair.feats_a["keypoints"]) | ~ok).all()
        assert ((wab[ok] >= 0) & (wab[ok] <= 159)).all()
    with pytest.raises(ValueError, match="warp"):
        PairOptions(warp="spin")


def test_orbit_fraction_mixes_the_two_warps(photo_dir):
    from descpp.data.homography_pairs import HomographyPairs, PairOptions

    def rolls(fraction):
        ds = HomographyPairs(photo_dir, PairOptions(crop=160, max_keypoints=64, orbit_fraction=fraction))
        out = []
        for i in range(24):
            H = ds.get(i).H
            if not np.allclose(H, np.eye(3)):
                d = warp_points(H, [[80.0, 80.0], [81.0, 80.0]])
                out.append(abs(np.degrees(np.arctan2(*(d[1] - d[0])[::-1]))))
        return np.array(out)

    assert rolls(0.0).max() <= 30.0 + 1e-6          # corners: roll within ±30
    assert (rolls(1.0) > 40.0).mean() > 0.4         # orbit: roll over the full circle
    rng = np.random.default_rng(0)
    share = np.mean([PairOptions(orbit_fraction=0.25).draws_orbit(rng) for _ in range(4000)])
    assert 0.22 < share < 0.28
    with pytest.raises(ValueError, match="orbit_fraction"):
        PairOptions(orbit_fraction=1.5)


def test_zoom_fraction_draws_strong_zooms_both_ways(photo_dir):
    from descpp.data.homography_pairs import HomographyPairs, PairOptions

    def zooms(**kw):
        ds = HomographyPairs(photo_dir, PairOptions(crop=160, max_keypoints=64, **kw))
        out = []
        for i in range(24):
            H = ds.get(i).H
            if not np.allclose(H, np.eye(3)):
                d = warp_points(H, [[79.5, 79.5], [80.5, 79.5], [79.5, 80.5]])  # local scale at the centre
                out.append(np.sqrt(abs(np.linalg.det(np.stack([d[1] - d[0], d[2] - d[0]])))))
        return np.array(out)

    z = zooms(zoom_fraction=1.0)
    # tilt to 15 degrees changes the local area by at most a few per cent
    assert ((z > 1.35) & (z < 2.1) | (z < 1 / 1.35) & (z > 1 / 2.1)).all(), z
    assert (z > 1).any() and (z < 1).any()
    assert (abs(np.log(zooms(orbit_fraction=1.0))) > np.log(1.6)).mean() < 0.4
    # zoom_fraction 0 draws nothing: the pairs of earlier runs are unchanged (an orbit and a corners
    # pair as the code before zoom_fraction drew them)
    ds = HomographyPairs(photo_dir, PairOptions(crop=160, max_keypoints=64, orbit_fraction=0.5))
    before = {0: [[-1.4246978298, -0.0811131233, 199.2119707695], [-0.2604816551, -0.8567807289, 168.3223595295]],
              2: [[0.9487452165, -0.081817591, 5.9249802497], [-0.0471230735, 0.9450887051, -1.0001580164]]}
    for i, rows in before.items():
        np.testing.assert_allclose(ds.get(i).H[:2], rows, atol=1e-6)
    with pytest.raises(ValueError, match="zoom_fraction"):
        PairOptions(zoom_fraction=-0.1)


def test_weighted_folders(tmp_path, photo_dir):
    import shutil

    from descpp.data.homography_pairs import HomographyPairs, PairOptions, parse_folders

    assert parse_folders("a,b@3") == [(tmp_path.__class__("a"), 0.25), (tmp_path.__class__("b"), 0.75)]
    with pytest.raises(ValueError, match="weight"):
        parse_folders("a@x")
    with pytest.raises(ValueError, match="> 0"):
        parse_folders("a@0")
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(sorted(photo_dir.glob("*.png"))[0], other / "only.png")
    ds = HomographyPairs(f"{photo_dir},{other}@3", PairOptions(crop=64))
    rng = np.random.default_rng(0)
    draws = [ds._draw_image(rng) for _ in range(2000)]
    share = np.mean([ds.paths[k].parent == other for k in draws])
    assert share == pytest.approx(0.75, abs=0.04)


def test_changes_parse_and_validate():
    from descpp.eval.invariance import DEFAULT_CHANGES, Change, parse_change

    assert parse_change("rotation:90") == Change("rotation", 90.0)
    assert [c.label for c in DEFAULT_CHANGES][:3] == ["zoom 1.4x", "zoom 1.6x", "zoom 2x"]
    with pytest.raises(ValueError, match="FAMILY:VALUE"):
        parse_change("rotation")
    with pytest.raises(ValueError, match="unknown change"):
        parse_change("shear:3")
    with pytest.raises(ValueError, match="tilt"):
        Change("tilt", 95)
    with pytest.raises(ValueError, match="crop"):
        Change("crop", 1.5)
    assert "crop" not in {c.family for c in DEFAULT_CHANGES}


def test_crop_keeps_the_pixels_of_its_rectangle_and_blacks_out_the_rest():
    from descpp.eval.invariance import Change

    image = np.random.default_rng(0).integers(1, 255, (100, 200, 3)).astype(np.uint8)
    view, H = Change("crop", 0.25).apply(image, np.random.default_rng(0))
    assert np.array_equal(H, np.eye(3))
    assert np.array_equal(view[25:75, 50:150], image[25:75, 50:150])     # half of each side: a quarter
    kept = (view != 0).any(-1)
    assert kept.sum() == 50 * 100 and not kept[:25].any() and not kept[:, :50].any()


class _PoseDependentEnhancer:
    """Flips descriptor bits by each keypoint's orientation sector: pose-dependent on purpose."""

    trained = True

    def enhance(self, feats):
        desc = feats["descriptors"].copy()
        sector = (np.asarray(feats["oris"]) // (math.pi / 2)).astype(int) % 4
        for s in range(1, 4):
            desc[sector == s, : 8 * s] ^= 0xFF
        return {**feats, "descriptors": desc}


class _Identity:
    trained = True

    def enhance(self, feats):
        return dict(feats)


def test_invariance_table_finds_a_pose_dependent_enhancer(photo_dir, tmp_path):
    from descpp.eval.invariance import Change, evaluate_invariance, markdown_table, plot_invariance, worst_delta
    from descpp.methods import Method

    changes = (Change("rotation", 90), Change("photometric", 0.5))
    methods = [Method("orb+same", "orb", enhancer=_Identity(), n_features=500),
               Method("orb+pose", "orb", enhancer=_PoseDependentEnhancer(), n_features=500)]
    res = evaluate_invariance(photo_dir, methods, changes, cache_dir=tmp_path, progress=False)
    assert list(res["methods"]) == ["orb", "orb+same", "orb+pose"]  # the raw baseline was added
    assert res["methods"]["orb+same"]["delta3"] == [0.0, 0.0]
    rot, photo = res["methods"]["orb+pose"]["delta3"]
    assert rot < -0.3          # every keypoint's sector changes under a 90 degree roll
    assert rot < photo - 0.2   # a photometric change leaves most orientations in their sector
    assert worst_delta(res, "orb+pose") == rot
    per_photo = np.array(res["methods"]["orb+pose"]["delta3_per_image"])
    assert per_photo.shape == (len(res["images"]), 2)
    np.testing.assert_allclose(per_photo.mean(axis=0), [rot, photo], atol=1e-12)  # the rows are their means
    se = res["methods"]["orb+pose"]["delta3_se"]
    np.testing.assert_allclose(se, per_photo.std(axis=0, ddof=1) / np.sqrt(len(per_photo)))
    assert res["methods"]["orb+same"]["delta3_se"] == [0.0, 0.0]
    table = markdown_table(res)
    assert "| rotation 90 deg |" in table and f"({rot:+.3f} ± {se[0]:.3f})" in table
    plot_invariance(res, tmp_path / "inv.png")
    assert (tmp_path / "inv.png").stat().st_size > 1000
    again = evaluate_invariance(photo_dir, methods[:1], changes, cache_dir=tmp_path, progress=False)
    assert again["methods"]["orb"]["mma"] == res["methods"]["orb"]["mma"]  # the cached raw features


def test_frame_dependence_is_zero_for_the_identity_and_not_for_the_shipped_orb_weights(photo_dir):
    from descpp import Enhancer
    from descpp.data.images import list_images, read_image
    from descpp.eval.invariance import frame_dependence
    from descpp.features import extract

    feats = extract(read_image(list_images(photo_dir)[0]), "orb", n_features=800)
    rng = np.random.default_rng(0)
    assert frame_dependence(Enhancer("orb", weights=None, device="cpu", dtype="fp32"), feats, rng) == 0.0
    shipped = frame_dependence(Enhancer("orb", device="cpu", dtype="fp32"), feats, rng)
    assert 0.02 < shipped < 0.5  # the shipped ORB weights read the absolute keypoint frame
    sift = extract(read_image(list_images(photo_dir)[0]), "sift-opencv")
    assert frame_dependence(Enhancer("sift", weights=None, device="cpu", dtype="fp32"), sift, rng) < 1e-6


def test_order_dependence_is_zero_for_the_identity_and_not_for_the_shipped_orb_weights(photo_dir):
    from descpp import Enhancer
    from descpp.data.images import list_images, read_image
    from descpp.eval.invariance import order_dependence
    from descpp.features import extract

    feats = extract(read_image(list_images(photo_dir)[0]), "orb", n_features=800)
    rng = np.random.default_rng(0)
    # a network that reads each row alone would give 0 here too: the identity is such a network
    assert order_dependence(Enhancer("orb", weights=None, device="cpu", dtype="fp32"), feats, rng) == 0.0
    shipped = order_dependence(Enhancer("orb", device="cpu", dtype="fp32"), feats, rng)
    assert 0.01 < shipped < 0.5  # the Mamba scan reads the keypoints before each one in the sequence
    none = {k: v[:0] if k != "image_size" else v for k, v in feats.items()}
    assert order_dependence(Enhancer("orb", device="cpu", dtype="fp32"), none, rng) == 0.0


def test_eval_invariance_command(photo_dir, tmp_path):
    from descpp.cli import main

    out = tmp_path / "r.json"
    assert main(["eval", "invariance", "--images", str(photo_dir), "--method", "orb+descpp",
                 "--change", "zoom:1.4", "--n-features", "300", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert [r["label"] for r in res["rows"]] == ["zoom 1.4x"] and "orb" in res["methods"]
    assert main(["eval", "invariance", "--images", str(photo_dir), "--method", "orb+descpp", "--roll-ensemble", "4",
                 "--change", "rotation:90", "--n-features", "300", "--dtype", "fp32", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["methods"]) == {"orb", "orb+descpp (roll x 4)"}
    assert main(["eval", "invariance", "--images", str(photo_dir), "--method", "orb", "--change", "zoom"]) == 2


def test_selection_rule():
    from descpp.train.validation import eligible, improves

    base = {"val_mma5_overall_raw": 0.5, "val_mma5_overall_enh": 0.55, "val_rg5_illumination": 5.0,
            "val_rg5_viewpoint": 1.0, "val_inv_worst3": -0.005}
    assert eligible(base) and improves(base, None)
    assert not improves(base, 0.56)                                    # an earlier kept step was better
    assert not eligible({**base, "val_rg5_viewpoint": -0.1})           # loses on one half
    assert not eligible({**base, "val_inv_worst3": -0.02})             # loses on an invariance row
    assert not eligible({**base, "val_inv_images_worst3": -0.02})      # ... of the second folder's table
    assert eligible({**base, "val_inv_images_worst3": -0.005})
    assert not improves({**base, "val_mma5_overall_enh": 0.5}, None)   # ties the identity: not shipped
    assert eligible({k: v for k, v in base.items() if k != "val_inv_worst3"})


def test_balanced_subset_covers_both_halves(synth_hpatches):
    from descpp.data.hpatches import load_sequences
    from descpp.eval.hpatches import balanced

    seqs = load_sequences(synth_hpatches)
    two = balanced(seqs, 2)
    assert sorted(s.kind for s in two) == ["illumination", "viewpoint"]
    assert balanced(seqs, None) == seqs


def test_orbit_synthetic_benchmark_is_exact(photo_dir, tmp_path):
    from descpp.data.hpatches import load_sequences, synthesize

    synthesize(photo_dir, tmp_path, seed=1, max_side=200, kinds=("v",), warp="orbit")
    seq = load_sequences(tmp_path)[0]
    strengths = []
    for H in seq.homographies:
        corners = np.array([[0, 0], [199, 0], [199, 149], [0, 149]], float)
        strengths.append(np.abs(warp_points(H, corners) - corners).mean())
    assert strengths[-1] > strengths[0]  # the change grows along the sequence
    with pytest.raises(ValueError, match="warp"):
        synthesize(photo_dir, tmp_path / "x", warp="nope")


def test_distance_samples_find_the_true_match_and_the_window_rival():
    from descpp.eval.distances import distance_samples, summarise

    rng = np.random.default_rng(0)
    kp1 = np.array([[10.0, 10.0], [50.0, 50.0], [90.0, 90.0]])
    kp2 = np.array([[11.0, 10.0], [58.0, 50.0], [51.0, 51.0], [300.0, 300.0]])  # 1's rival 8 px away
    d1 = rng.integers(0, 256, (3, 32), dtype=np.uint8)
    d2 = np.zeros((4, 32), np.uint8)
    d2[0] = d1[0]
    d2[0, 0] ^= 0b111        # 3 bits from its true match
    d2[2] = d1[1]
    d2[2, :2] ^= 0xFF        # 16 bits
    d2[1] = d1[1]
    d2[1, 5] ^= 0b1          # the rival is closer in descriptor space: 1 bit
    d2[3] = d1[2]            # identical but 297 px away: no true match for keypoint 2
    true, false = distance_samples(kp1, d1, kp2, d2, np.eye(3), radius_true=3, window=15)
    assert true.tolist() == [3, 16]
    assert false[0] == 257 and false[1] == 1  # no rival near keypoint 0; keypoint 1's rival wins
    s = summarise(true, false)
    assert s["samples"] == 2 and s["true_wins_window"] == 0.5 and s["true_under_th_low"] == 1.0
    assert s["accepted_th_high_ratio0.9"] == 0.5


def test_eval_distances_command(synth_hpatches, tmp_path):
    from descpp.cli import main

    out = tmp_path / "d.json"
    assert main(["eval", "distances", "--root", str(synth_hpatches), "--method", "orb", "--method", "orb+descpp",
                 "--n-features", "300", "--json", str(out), "--plot", str(tmp_path / "d.png")]) == 0
    res = json.loads(out.read_text())
    for m in ("orb", "orb+descpp"):
        s = res["methods"][m]["overall"]
        assert s["samples"] > 100 and 0 < s["true_median"] < s["false_median"]
    assert (tmp_path / "d.png").stat().st_size > 1000
    assert main(["eval", "distances", "--root", str(synth_hpatches), "--method", "sift"]) == 2


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_roll_ensemble_is_unchanged_by_rolls_of_its_step(preset):
    """With roll_ensemble=K the output does not move when the keypoint frame rolls by 360/K degrees
    (the K terms are permuted); a single network's does. K=1 is the plain network; float presets
    stay unit vectors; a bad K or a local-frame network is refused."""
    from descpp import Enhancer
    from descpp.inputs import roll_geometry

    from .conftest import random_features

    plain = Enhancer(preset, device="cpu", dtype="fp32")
    four = Enhancer(preset, device="cpu", dtype="fp32", roll_ensemble=4)
    desc, geo, _ = four.prepare(random_features(150, preset))
    turned = roll_geometry(geo, four.config, np.pi / 2)
    np.testing.assert_allclose(four.run(desc, turned), four.run(desc, geo), atol=1e-5)
    assert np.abs(plain.run(desc, turned) - plain.run(desc, geo)).max() > 0.05
    third = roll_geometry(geo, four.config, np.pi / 3)  # off the ensemble's grid: not exact
    assert np.abs(four.run(desc, third) - four.run(desc, geo)).max() > 1e-3
    one = Enhancer(preset, device="cpu", dtype="fp32", roll_ensemble=1)
    np.testing.assert_array_equal(one.run(desc, geo), plain.run(desc, geo))
    if preset == "sift":
        np.testing.assert_allclose(np.linalg.norm(four.run(desc, geo), axis=1), 1.0, rtol=1e-5)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="roll_ensemble must be"):
            Enhancer(preset, device="cpu", dtype="fp32", roll_ensemble=bad)
    with pytest.raises(ValueError, match="image-frame"):
        Enhancer("orb", weights=None, device="cpu", dtype="fp32", roll_ensemble=4, geometry_frame="local")
    assert four.enhance({k: v[:0] if k != "image_size" else v
                         for k, v in random_features(5, preset).items()})["descriptors"].shape[0] == 0


def test_roll_geometry_turns_positions_and_orientations_together():
    from descpp.config import get_config
    from descpp.inputs import prepare_inputs, roll_geometry

    from .conftest import random_features

    cfg = get_config("orb")
    _, geo, _ = prepare_inputs(cfg, random_features(100, "orb"))
    back = roll_geometry(roll_geometry(geo, cfg, 1.0), cfg, -1.0)
    np.testing.assert_allclose(back[:, :3], geo[:, :3], atol=1e-5)
    turn = np.mod(back[:, 3] - geo[:, 3] + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(turn, 0, atol=1e-4)
    half = roll_geometry(geo, cfg, np.pi)
    np.testing.assert_allclose(half[:, :2], -geo[:, :2], atol=1e-6)
    assert (half[:, 3] >= 0).all() and (half[:, 3] < 2 * np.pi + 1e-6).all()
    with pytest.raises(ValueError, match="image-frame"):
        roll_geometry(geo, get_config("orb").replace(geometry_frame="local"), 1.0)
