"""The measurement scripts the model card cites (scripts/*.py) run and keep their books straight."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_frame_oracle_maps_back_and_changes_nothing_for_the_identity(synth_hpatches):
    """For a network that reads each keypoint alone (the identity), reordering the rows and moving
    the position inputs must change nothing: any misaligned row would show up as lost accuracy."""
    from descpp import Enhancer

    oracle = _load("frame_oracle")
    H = np.array([[1.1, 0.05, 3.0], [-0.02, 0.95, -4.0], [1e-4, -2e-4, 1.0]])
    xy = np.random.default_rng(0).uniform(0, 300, (50, 2))
    p = np.c_[xy, np.ones(50)] @ H.T
    np.testing.assert_allclose(oracle.to_reference(p[:, :2] / p[:, 2:], H), xy, atol=1e-6)

    sequences = sorted(p for p in Path(synth_hpatches).glob("v_*"))[:1]
    assert sequences
    res = oracle.evaluate(Enhancer("orb", weights=None, dtype="fp32"), sequences, n_features=300)
    assert res["raw"][2] > 0.2
    for name in ("own", "ref order", "ref order + positions"):
        assert res[name] == pytest.approx(res["raw"]), name
    illumination = sorted(p for p in Path(synth_hpatches).glob("i_*"))[:1]
    sens = oracle.input_sensitivity(Enhancer("orb", weights=None, dtype="fp32"), illumination, n_features=300)
    assert set(sens) == {"raw", "as they are", *oracle.INPUT_MOVES}
    assert all(v == pytest.approx(sens["raw"]) for v in sens.values())


def test_frame_oracle_input_moves_touch_one_part_of_the_frame():
    oracle = _load("frame_oracle")
    geo = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 4)).astype(np.float32)
    geo[:, 3] = np.mod(geo[:, 3], 2 * np.pi)
    turned = oracle.moved_inputs(geo, "rotate", 90.0)
    np.testing.assert_allclose(turned[:, :2], np.c_[-geo[:, 1], geo[:, 0]], atol=1e-6)  # a quarter turn
    np.testing.assert_array_equal(turned[:, 2:], geo[:, 2:])
    shifted = oracle.moved_inputs(geo, "shift", 0.2)
    np.testing.assert_allclose(shifted[:, :2] - geo[:, :2], 0.2, atol=1e-6)
    assert np.array_equal(oracle.moved_inputs(geo, "scale", 1.5)[:, :2], geo[:, :2])


@pytest.mark.parametrize("preset", ["orb", "sift"])
def test_zoom_oracle_changes_nothing_for_the_identity_and_maps_the_frame_back(photo_dir, preset):
    from descpp import Enhancer

    if preset == "sift":
        pytest.importorskip("pycolmap")

    oracle = _load("zoom_oracle")
    H = np.diag([2.0, 2.0, 1.0]) @ np.array([[1, 0, -100.0], [0, 1, -80.0], [0, 0, 1]])
    feats = {"keypoints": np.array([[0.0, 0.0], [200.0, 100.0]], np.float32), "scales": np.array([2.0, 4.0]),
             "image_size": np.array([400, 300])}
    moved = oracle.in_reference_frame(feats, H, 2.0, (400, 300))
    np.testing.assert_allclose(moved["keypoints"], [[100, 80], [200, 130]], atol=1e-4)
    np.testing.assert_allclose(moved["scales"], [1.0, 2.0])
    images = sorted(Path(photo_dir).iterdir())[:1]
    identity = Enhancer(preset, weights=None, dtype="fp32")
    for family, key, values in (("zoom", "zooms", [1.4, 1.6, 2.0]), ("rotation", "angles", [30, 60, 90, 180])):
        res = oracle.evaluate(identity, images, n_features=300, preset=preset, family=family)
        assert res[key] == values and min(res["raw"]) > 0.05
        # The untrained network ignores the geometry and the order, so the ways agree; for ORB it also gives
        # the raw bits back (for SIFT it gives normalize(x - mean(x)), not the raw vectors).
        for way in oracle.WAYS[family][2:]:
            assert res[way] == pytest.approx(res["own"]), (family, way)
        if preset == "orb":
            assert res["own"] == pytest.approx(res["raw"])
        if family == "zoom":
            counts = res["counts"]
    for way in ("raw", "own"):
        c = counts[way]
        assert all(0 < cc <= nc <= n and k <= n for n, k, nc, cc in
                   zip(c["matches"], c["correct"], c["covisible matches"], c["covisible correct"]))
        assert c["outside, new in the view"] <= c["outside matches"] and all(
            0 < o < n for o, n in zip(c["outside matches"], c["matches"]))
    assert max(counts["raw"]["outside, new in the view"]) == 0  # raw's own matches are never new to raw
    if preset == "orb":  # the identity's bits are the raw ones: the same matches
        assert counts["own"] == counts["raw"]


def test_outside_matches_counts_the_rows_outside_and_the_partners_raw_left_unmatched():
    oracle = _load("zoom_oracle")
    idxs = np.stack([np.arange(4)] * 2, 1)  # each row its own mutual match: 0-0, 1-1, 2-2, 3-3
    assert oracle.outside_matches(idxs, np.array([2, 3]), raw_matched=np.array([0, 1, 2])) == (2, 1)
    assert oracle.outside_matches(idxs[:0], np.array([2, 3]), raw_matched=np.array([0])) == (0, 0)


def test_covisible_context_re_enhances_exactly_the_rows_the_zoomed_view_sees(photo_dir):
    from descpp import Enhancer
    from descpp.data.images import read_image
    from descpp.features import extract

    from .conftest import random_model

    oracle = _load("zoom_oracle")
    feats = extract(read_image(sorted(Path(photo_dir).iterdir())[0]), "orb", n_features=300)
    w, h = feats["image_size"]
    enhancer = Enhancer.from_model(random_model("orb").eval(), dtype="fp32")
    e_ref = enhancer.enhance(feats)["descriptors"]
    H = np.array([[2.0, 0, -w / 2], [0, 2.0, -h / 2], [0, 0, 1]])  # a 2x zoom about the centre
    out = oracle.with_covisible_context(enhancer, feats, e_ref, H, (w, h))
    xy = feats["keypoints"]
    inside = (np.abs(xy[:, 0] - w / 2) < w / 4) & (np.abs(xy[:, 1] - h / 2) < h / 4)
    assert 0 < inside.sum() < len(xy)
    np.testing.assert_array_equal(out[~inside], e_ref[~inside])
    sub = {k: (v[inside] if k != "image_size" else v) for k, v in feats.items()}
    np.testing.assert_array_equal(out[inside], enhancer.enhance(sub)["descriptors"])
    assert not np.array_equal(out[inside], e_ref[inside])  # a random network reads its context


def test_reference_order_returns_the_callers_rows(photo_dir):
    """Rows enhanced in another order come back in the caller's order: an identity ORB network gives the
    raw bits for every row whatever the order (a misplaced row would not match its own descriptor)."""
    from descpp import Enhancer
    from descpp.features import extract
    from descpp.data.images import read_image

    oracle = _load("zoom_oracle")
    feats = extract(read_image(sorted(Path(photo_dir).iterdir())[0]), "orb", n_features=300)
    turn = np.array([[0.0, -1.0, 400.0], [1.0, 0.0, 0.0], [0, 0, 1]])  # a 90 degree roll: another Z-order
    out = oracle.in_reference_order(Enhancer("orb", weights=None, dtype="fp32"), feats, turn)
    np.testing.assert_array_equal(out, feats["descriptors"])


def test_dominant_orientation_turns_with_the_keypoints_and_the_roll_is_read_off_the_homography():
    from descpp.data.augment import orbit_homography

    probe = _load("dominant_orientation")
    rng = np.random.default_rng(0)
    oris = rng.vonmises(0.7, 2.0, 500)
    xy = rng.uniform(0, 400, (500, 2))
    c, s = np.cos(0.5), np.sin(0.5)
    turned = (xy - 200.0) @ np.array([[c, s], [-s, c]]) + 200.0  # the keypoints turned by 0.5 about the centre
    for way in probe.WAYS:
        a = probe.dominant_orientation(oris, xy, (400, 400), way)
        b = probe.dominant_orientation(oris + 0.5, turned, (400, 400), way)
        assert probe.wrapped_error(b, a, 0.5, way) == pytest.approx(0.0, abs=1e-9), way
    assert probe.dominant_orientation(oris, xy, (400, 400), "mean") == pytest.approx(0.7, abs=0.15)
    H = orbit_homography(640, 480, rotation_deg=30.0, zoom=1.0, tilt_deg=0.0, tilt_axis_deg=0.0)
    assert abs(np.degrees(probe.centre_roll(H, (640, 480)))) == pytest.approx(30.0, abs=1e-6)
    assert probe.wrapped_error(np.pi - 0.1, -np.pi + 0.1, 0.0, "mean") == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="unknown way"):
        probe.dominant_orientation(oris, xy, (400, 400), "median")
