"""MegaDepth loader on a synthetic scene in the scene_info layout, written by the test."""
import cv2
import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from descpp.data.megadepth import MegaDepthPairs, warp_depth  # noqa: E402

W, H = 640, 480
K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
PLANE_Z = 10.0


def _pose(angle_deg, tx):
    a = np.radians(angle_deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.array([tx, 0, 0])  # camera centre at (tx, 0, 0)
    return T


def _render(T, texture):
    """Exact depth and image of the plane Z = 10 textured by ``texture`` (world units -> pixels)."""
    R, t = T[:3, :3], T[:3, 3]
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)  # COLMAP pixel centres
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    centre = -R.T @ t
    dirs = R.T @ rays
    s = (PLANE_Z - centre[2]) / dirs[2]
    X = centre[:, None] + s * dirs
    depth = (R @ X + t[:, None])[2].reshape(H, W).astype(np.float32)
    th, tw = texture.shape[:2]
    mx = ((X[0] * 60 + tw / 2)).reshape(H, W).astype(np.float32)
    my = ((X[1] * 60 + th / 2)).reshape(H, W).astype(np.float32)
    img = cv2.remap(texture, mx - 0.5, my - 0.5, cv2.INTER_LINEAR)
    return img, depth


def _project(T, X):
    c = T[:3, :3] @ X + T[:3, 3]
    p = K @ c
    return p[:2] / p[2]


@pytest.fixture(scope="module")
def scene(tmp_path_factory, astronaut):
    root = tmp_path_factory.mktemp("megadepth")
    (root / "scene_info").mkdir()
    (root / "imgs").mkdir()
    texture = cv2.resize(astronaut, (1400, 1400))
    poses = [_pose(0, 0.0), _pose(-6, 1.0)]
    image_paths, depth_paths = [], []
    for k, T in enumerate(poses):
        img, depth = _render(T, texture)
        cv2.imwrite(str(root / "imgs" / f"{k}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        with h5py.File(root / "imgs" / f"{k}.h5", "w") as f:
            f["depth"] = depth
        image_paths.append(f"imgs/{k}.png")
        depth_paths.append(f"imgs/{k}.h5")
    world = [np.array([x, y, PLANE_Z]) for x in (-1.0, 0.5, 2.0) for y in (-1.0, 0.0, 1.0)]
    pts = [{i: _project(T, X) for i, X in enumerate(world)} for T in poses]
    np.savez(root / "scene_info" / "synthetic.npz", image_paths=np.array(image_paths, dtype=object),
             depth_paths=np.array(depth_paths, dtype=object), intrinsics=np.stack([K, K]),
             poses=np.stack(poses), overlap_matrix=np.array([[1.0, 0.6], [0.6, 1.0]]),
             points3D_id_to_2D=np.array(pts, dtype=object))
    return root, poses


def test_depth_warp_lands_where_the_geometry_says(scene):
    root, poses = scene
    depth = [h5py.File(root / "imgs" / f"{k}.h5")["depth"][()] for k in range(2)]
    xy = np.array([[100.0, 100.0], [320.0, 240.0], [500.0, 400.0]])  # OpenCV convention
    uv, ok = warp_depth(xy, depth[0], K, poses[0], depth[1], K, poses[1])
    for (x, y), (u, v), valid in zip(xy, uv, ok):
        ray = np.linalg.inv(K) @ np.array([x + 0.5, y + 0.5, 1.0])
        X = ray * PLANE_Z / ray[2]  # camera A is the world frame
        expected = _project(poses[1], X) - 0.5
        if valid:
            np.testing.assert_allclose([u, v], expected, atol=0.05)
    assert ok.sum() >= 2
    # A depth map that disagrees with the geometry invalidates the warp.
    _, ok_bad = warp_depth(xy, depth[0], K, poses[0], depth[1] * 1.2, K, poses[1])
    assert not ok_bad.any()


def test_pairs_from_the_scene(scene):
    root, _ = scene
    with pytest.raises(ValueError, match="trust"):
        MegaDepthPairs(root)
    ds = MegaDepthPairs(root, extractor="orb", crop=256, allow_pickle=True, pairs_per_scene=5)
    assert len(ds) == 1
    pair = ds.get(0)
    uv, ok = pair.warp_ab()
    assert ok.sum() > 30
    kb = pair.feats_b["keypoints"]
    d = np.abs(uv[ok][:, None] - kb[None]).max(-1).min(1)
    assert np.mean(d <= 3) > 0.3  # repeatable corners land on each other
