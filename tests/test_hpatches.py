import json

import cv2
import numpy as np
import pytest

from descpp.data.hpatches import EXCLUDED, load_sequences
from descpp.eval.hpatches import mean_matching_accuracy, pair_accuracy


def test_pair_accuracy_on_hand_made_matches():
    H = np.array([[1, 0, 10], [0, 1, 0], [0, 0, 1]], float)  # shift by 10 px in x
    kp1 = np.array([[0, 0], [5, 5], [20, 20], [30, 30]], float)
    kp2 = np.array([[10, 0], [15, 7.5], [30, 26], [0, 0]], float)
    idxs = np.array([[0, 0], [1, 1], [2, 2], [3, 3]])
    acc = pair_accuracy(kp1, kp2, idxs, H)
    # errors: 0, 2.5, 6, ~50 px
    assert acc[0] == 0.25 and acc[2] == 0.5 and acc[5] == 0.75 and acc[9] == 0.75
    assert pair_accuracy(kp1, kp2, np.zeros((0, 2), int), H).tolist() == [0.0] * 10


def test_mma_averages_pairs_per_split():
    per_pair = {"illumination": [np.ones(10), np.zeros(10)], "viewpoint": [np.full(10, 0.5)]}
    mma = mean_matching_accuracy(per_pair)
    assert mma["illumination"][0] == 0.5 and mma["viewpoint"][0] == 0.5
    assert mma["overall"][0] == pytest.approx(0.5)


def _write_sequence(root, name):
    folder = root / name
    folder.mkdir(parents=True)
    for k in range(1, 7):
        cv2.imwrite(str(folder / f"{k}.ppm"), np.zeros((8, 8, 3), np.uint8))
    for k in range(2, 7):
        np.savetxt(folder / f"H_1_{k}", np.eye(3))


def test_loader_excludes_the_eight_sequences(tmp_path):
    for name in EXCLUDED + ("i_ok", "v_ok", "notaseq"):
        _write_sequence(tmp_path, name)
    names = [s.name for s in load_sequences(tmp_path)]
    assert names == ["i_ok", "v_ok"]
    assert len(EXCLUDED) == 8


def test_synthetic_homographies_map_image_content(synth_hpatches):
    """A patch around a point of image 1 reappears at H_1_k(point) in image k."""
    seqs = [s for s in load_sequences(synth_hpatches) if s.kind == "viewpoint"]
    assert len(seqs) == 4 and all(len(s.images) == 6 for s in seqs)
    checked = 0
    for seq in seqs:
        img1 = cv2.imread(str(seq.images[0]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        for k in (2, 4):
            H = seq.homographies[k - 2]
            imgk = cv2.imread(str(seq.images[k - 1]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
            # Undo the homography on image k and compare patches at the same place.
            back = cv2.warpPerspective(imgk, np.linalg.inv(H), (img1.shape[1], img1.shape[0]))
            valid = cv2.warpPerspective(np.ones_like(imgk), np.linalg.inv(H), (img1.shape[1], img1.shape[0]))
            ys, xs = np.nonzero(cv2.erode(valid, np.ones((41, 41))) > 0.99)
            if len(xs) == 0:
                continue
            rng = np.random.default_rng(0)
            for j in rng.choice(len(xs), size=min(5, len(xs)), replace=False):
                x, y = xs[j], ys[j]
                p1 = img1[y - 12:y + 13, x - 12:x + 13]
                pk = back[y - 12:y + 13, x - 12:x + 13]
                if p1.std() < 8:
                    continue
                corr = np.corrcoef(p1.ravel(), pk.ravel())[0, 1]
                assert corr > 0.6, (seq.name, k, corr)
                checked += 1
    assert checked >= 10


def test_illumination_sequences_have_identity_geometry(synth_hpatches):
    seqs = [s for s in load_sequences(synth_hpatches) if s.kind == "illumination"]
    assert len(seqs) == 4
    for s in seqs:
        assert all(np.allclose(H, np.eye(3)) for H in s.homographies)
        a = cv2.imread(str(s.images[0])).astype(float)
        b = cv2.imread(str(s.images[5])).astype(float)
        assert np.abs(a - b).mean() > 10  # a strong photometric change


def test_cli_eval_json_schema(synth_hpatches, tmp_path, capsys):
    from descpp.cli import main

    out = tmp_path / "r.json"
    assert main(["eval", "hpatches", "--root", str(synth_hpatches), "--method", "orb-opencv",
                 "--method", "orb", "--n-features", "300", "--max-sequences", "2",
                 "--json", str(out), "--plot", str(tmp_path / "p.png"), "--no-cache"]) == 0
    res = json.loads(out.read_text())
    assert res["thresholds"] == list(range(1, 11))
    assert set(res["n_pairs"]) == {"overall", "illumination", "viewpoint"}
    for m in ("orb", "orb-opencv"):
        r = res["methods"][m]
        assert set(r["mma"]) == {"overall", "illumination", "viewpoint"}
        assert all(len(v) == 10 and all(0 <= x <= 1 for x in v) for v in r["mma"].values())
        assert np.all(np.diff(r["mma"]["overall"]) >= 0)
        assert r["n_features"] > 50 and r["n_matches"] > 0
    assert (tmp_path / "p.png").stat().st_size > 1000
    assert "| orb |" in capsys.readouterr().out


def test_cli_match_with_ground_truth(synth_hpatches, tmp_path, capsys):
    from descpp.cli import main

    seq = synth_hpatches / "v_astronaut"
    assert main(["match", str(seq / "1.ppm"), str(seq / "2.ppm"), "--method", "orb", "--H",
                 str(seq / "H_1_2"), "--viz", str(tmp_path / "m.png"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["n_matches"] > 20 and 0 < rep["n_correct"] <= rep["n_matches"]
    assert rep["precision"] > 0.3
    assert cv2.imread(str(tmp_path / "m.png")) is not None


def test_unknown_method_is_a_clear_error(synth_hpatches, capsys):
    from descpp.cli import main

    assert main(["eval", "hpatches", "--root", str(synth_hpatches), "--method", "brisk"]) == 2
    assert "unknown extractor" in capsys.readouterr().err
