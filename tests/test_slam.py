import cv2
import numpy as np
import pytest

from descpp.slam.datasets import load_euroc, load_kitti, read_tum, write_tum
from descpp.render import render
from descpp.slam.synth import scene_quads, synthesize_stereo, trajectory
from descpp.slam.trajectory import ate_rmse, umeyama
from descpp.slam.vocabulary import build_vocabulary, load_text, save_text


@pytest.fixture(scope="module")
def corridor(photo_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("corridor")
    return synthesize_stereo(photo_dir, out, scene="corridor", n_frames=200, size=(320, 240),
                             focal=240.0, noise=0.5)


def test_kitti_loader_reads_the_generated_sequence(corridor):
    seq = load_kitti(corridor)
    assert len(seq) == 200 and seq.gt_poses.shape == (200, 4, 4)
    assert seq.baseline == pytest.approx(0.3) and seq.K[0, 0] == pytest.approx(240.0)
    left, right = seq.frame(0)
    assert left.shape == right.shape == (240, 320)
    np.testing.assert_allclose(np.diff(seq.timestamps), 0.1)


def test_rendered_geometry_is_exact(photo_dir):
    from descpp.slam.synth import load_textures

    quads, textures = scene_quads("room"), load_textures(photo_dir)
    K = np.array([[200.0, 0, 159.5], [0, 200.0, 119.5], [0, 0, 1]])
    T = trajectory("room", 10)[3]
    img, depth = render(quads, textures, K, (320, 240), T)
    right_pose = T.copy()
    right_pose[:3, 3] += T[:3, :3] @ np.array([0.3, 0, 0])
    img_r, _ = render(quads, textures, K, (320, 240), right_pose)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(40):
        u, v = int(rng.integers(20, 300)), int(rng.integers(20, 220))
        z = depth[v, u]
        # The back-projected point lies on a quad of the scene.
        Xc = np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
        X = T[:3, :3] @ Xc + T[:3, 3]
        dist = min(abs(np.dot(X - q.origin, np.cross(q.u, q.v))) for q in quads)
        assert dist < 1e-6
        # Disparity f*b/Z: the left patch reappears in the right image shifted by it.
        d = K[0, 0] * 0.3 / z
        ur = u - d
        if ur < 8 or d > 60:
            continue
        patch_l = img[v - 5:v + 6, u - 5:u + 6]
        M = np.float32([[1, 0, ur - 5], [0, 1, v - 5]])
        patch_r = cv2.warpAffine(img_r, M, (11, 11), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        if patch_l.std() < 5:
            continue
        assert np.corrcoef(patch_l.ravel(), patch_r.ravel())[0, 1] > 0.8
        checked += 1
    assert checked >= 10


def test_vo_tracks_a_short_generated_sequence(corridor):
    from descpp.slam.vo import run_sequence

    seq = load_kitti(corridor)
    res = run_sequence(seq, max_frames=30)
    assert all(r.state != "lost" for r in res)
    est = np.stack([r.T_wc for r in res])
    gt = np.linalg.inv(seq.gt_poses[0]) @ seq.gt_poses[:30]
    assert ate_rmse(est, gt, use_evo=False) < 0.10  # metres, over ~3 m of travel
    assert np.mean([r.tmp for r in res[1:]]) > 40
    assert {"extract", "enhance", "stereo", "track", "local_ba"} <= set(res[-1].times)


def test_umeyama_recovers_a_known_transform_and_agrees_with_evo():
    rng = np.random.default_rng(0)
    n = 50
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, :3, 3] = np.cumsum(rng.normal(0, 0.3, (n, 3)), 0)
    from scipy.spatial.transform import Rotation

    A = np.eye(4)
    A[:3, :3] = Rotation.from_rotvec([0.2, -0.5, 0.3]).as_matrix()
    A[:3, 3] = [1, 2, -3]
    est = A @ gt
    est[:, :3, 3] += rng.normal(0, 0.05, (n, 3))
    R, t, _ = umeyama(est[:, :3, 3], gt[:, :3, 3])
    np.testing.assert_allclose(R, A[:3, :3].T, atol=0.02)
    ours = ate_rmse(est, gt, use_evo=False)
    assert 0.03 < ours < 0.12
    pytest.importorskip("evo")
    assert ate_rmse(est, gt, use_evo=True) == pytest.approx(ours, rel=1e-6)


def test_tum_round_trip(tmp_path):
    poses = trajectory("street", 5)
    write_tum(tmp_path / "t.txt", np.arange(5) * 0.1, poses)
    t, back = read_tum(tmp_path / "t.txt")
    np.testing.assert_allclose(back, poses, atol=1e-6)
    np.testing.assert_allclose(t, np.arange(5) * 0.1)


def test_euroc_loader_on_a_fixture(tmp_path):
    mav = tmp_path / "MH_fixture" / "mav0"
    K = [458.0, 457.0, 367.0, 248.0]
    for c, tx in (("cam0", 0.0), ("cam1", 0.11)):
        (mav / c / "data").mkdir(parents=True)
        T_BS = np.eye(4)
        T_BS[0, 3] = tx
        (mav / c / "sensor.yaml").write_text(
            "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [" +
            ", ".join(str(v) for v in T_BS.ravel()) + "]\nrate_hz: 20\nresolution: [752, 480]\n"
            f"camera_model: pinhole\nintrinsics: {K}\ndistortion_model: radial-tangential\n"
            "distortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n")
        rows = ["#timestamp [ns],filename"]
        for k in range(3):
            stamp = 1403636579763555584 + k * 50_000_000
            cv2.imwrite(str(mav / c / "data" / f"{stamp}.png"), np.full((480, 752), 100 + k, np.uint8))
            rows.append(f"{stamp},{stamp}.png")
        (mav / c / "data.csv").write_text("\n".join(rows) + "\n")
    gt_dir = mav / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    gt_rows = ["#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z"] + [
        f"{1403636579763555584 + k * 50_000_000},{0.1 * k},0,0,1,0,0,0" for k in range(3)]
    (gt_dir / "data.csv").write_text("\n".join(gt_rows) + "\n")
    seq = load_euroc(tmp_path / "MH_fixture")
    assert len(seq) == 3 and seq.baseline == pytest.approx(0.11, rel=1e-3)
    left, right = seq.frame(2)
    assert left.shape == (480, 752) and abs(int(left[240, 376]) - 102) <= 1
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], [0.0, 0.1, 0.2], atol=1e-9)


def test_vocabulary_round_trip_and_loader_checks(tmp_path):
    rng = np.random.default_rng(0)
    centres = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    images = []
    for i in range(8):
        noise = (rng.random((60, 32, 8)) < 0.03)
        base = centres[rng.integers(0, 6, 60)]
        images.append(base ^ np.packbits(noise, axis=2).reshape(60, 32))
    voc = build_vocabulary(images, k=3, L=2, seed=0)
    assert 0 < voc.n_words <= 9
    save_text(voc, tmp_path / "voc.txt")
    header = (tmp_path / "voc.txt").read_text().splitlines()[0]
    assert header == "3 2 0 0"
    back = load_text(tmp_path / "voc.txt")
    assert back.parents == voc.parents and back.is_leaf == voc.is_leaf
    assert all(np.array_equal(a, b) for a, b in zip(back.descriptors, voc.descriptors))
    np.testing.assert_allclose(back.weights, voc.weights, atol=1e-6)
    words = back.transform(images[0])
    assert all(back.is_leaf[w] for w in words)
    bad = tmp_path / "bad.txt"
    bad.write_text("30 2 0 0\n")
    with pytest.raises(ValueError, match="out of range"):
        load_text(bad)
    bad.write_text("3 2 0 0\n5 1 " + " ".join(["0"] * 32) + " 0.5\n")
    with pytest.raises(ValueError, match="parent"):
        load_text(bad)


def test_summary_table_marks_runs_that_lost_tracking():
    from descpp.slam.evaluate import summary_table

    rec = dict(ate_rmse=[0.1, 4.3], ate_mean=2.2, ate_std=2.1, tmp_mean=88.0, tmp_std=1.0, tracked_fraction=0.75,
               tracked_fraction_runs=[1.0, 0.5], failed_runs=1, reliable=False, time_per_frame_ms={})
    good = dict(rec, tracked_fraction=1.0, failed_runs=0, reliable=True)
    table = summary_table({"sequences": {"corridor": {"methods": {"orb": rec, "orb+descpp": good}}}})
    lines = [line for line in table.splitlines() if line.startswith("| corridor")]
    assert "FAILED: 1 of 2 runs" in lines[0] and "FAILED" not in lines[1]


@pytest.mark.parametrize("scene", ["room", "corridor", "street"])
def test_every_view_a_real_camera_could_see(scene):
    """Every pixel of every frame hits geometry and the camera keeps its distance from surfaces."""
    K = np.array([[47.5, 0, 31.5], [0, 47.5, 23.5], [0, 0, 1]])  # the default camera at 1/8 size
    tex = [np.full((8, 8), 100, np.float32)] * 9
    for n in (60, 150):
        for low in (False, True):
            quads = scene_quads(scene, low_texture=low)
            for T in trajectory(scene, n):
                depth = render(quads, tex, K, (64, 48), T)[1]
                assert np.isfinite(depth).all()
                assert depth.min() > 0.5


def test_vo_starts_a_new_map_when_lost_and_tracks_again(corridor):
    """Ten frames, five black ones, then the camera is 4.5 m further on (the map is out of sight):
    tracking is lost, a new map starts at the first usable frame, and the rest is tracked."""
    from descpp.slam.evaluate import segment_ate
    from descpp.slam.vo import StereoVO

    seq = load_kitti(corridor)
    vo = StereoVO(seq.K, seq.baseline)
    frames = list(range(10)) + [None] * 5 + list(range(60, 72))
    res, gt = [], []
    for j, i in enumerate(frames):
        left, right = seq.frame(9 if i is None else i)
        if i is None:
            left, right = np.zeros_like(left), np.zeros_like(right)
        res.append(vo.track(j, left, right))
        gt.append(seq.gt_poses[9 if i is None else i])
    states = [r.state for r in res]
    assert states[10:15] == ["lost"] * 5 and states[15] == "new_map"
    assert all(s == "ok" for s in states[16:]) and res[-1].segment == 1
    est = np.stack([r.T_wc for r in res])
    overall, per_segment = segment_ate(est, np.linalg.inv(seq.gt_poses[0]) @ np.stack(gt), res)
    assert len(per_segment) == 2 and overall < 0.05


def test_segment_ate_aligns_each_map_on_its_own():
    from types import SimpleNamespace

    from descpp.slam.evaluate import segment_ate

    gt = np.tile(np.eye(4), (20, 1, 1))
    gt[:, 0, 3] = np.linspace(0, 2, 20)
    est = gt.copy()
    est[10:, :3, 3] += [5.0, -1.0, 2.0]  # the second map starts somewhere else
    res = [SimpleNamespace(segment=int(i >= 10), state="lost" if i == 9 else "ok") for i in range(20)]
    overall, per_segment = segment_ate(est, gt, res)
    assert overall < 1e-9 and len(per_segment) == 2 and max(per_segment) < 1e-6
    assert ate_rmse(est, gt, use_evo=False) > 1.0  # one alignment for both would hide nothing
